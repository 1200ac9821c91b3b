"""Scenario configuration: dataclasses loaded from YAML (sims/*.yaml).

Every length is in metres, every angle in radians unless a name says `_deg`.
The defaults describe the reference workcell; `load_workcell_config` reads a
YAML file over them and validates the result once, at the boundary.
"""


import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from s4g_drake import SIMS_DIR

WORKCELL_YAML = SIMS_DIR / "workcell.yaml"
TABLE_TOP_Z = 0.0  # the table's top face: the world's z = 0 plane (TableConfig)
MIN_FOOTPRINT = 0.004  # m²: the floor a small household object rests on (a 63 mm square), for bin capacities


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range."""


@dataclass
class CameraIntrinsics:
    """Pinhole intrinsics in pixels. Defaults: a Kinect v2 depth camera (512×424, 70.6°×60°)."""

    width: int = 512
    height: int = 424
    fx: float = 365.5
    fy: float = 365.5
    cx: float = 255.5
    cy: float = 211.5

    def matrix(self) -> np.ndarray:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class CameraConfig:
    """A fixed, head-like depth camera looking from `position` at `target` (world frame)."""

    position: list[float] = field(default_factory=lambda: [-0.15, 0.0, 0.85])
    target: list[float] = field(default_factory=lambda: [0.5, 0.0, 0.05])
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    depth_range: list[float] = field(default_factory=lambda: [0.5, 4.5])
    noise_sigma: float = 0.003


@dataclass
class TableConfig:
    """The table; its top face is the world's z = 0 plane."""

    center_xy: list[float] = field(default_factory=lambda: [0.3, 0.0])
    size: list[float] = field(default_factory=lambda: [1.4, 1.2, 0.04])


@dataclass
class BinConfig:
    """An open box standing on the table: `inner_size` is the floor's free area (x, y).

    The default clutter bin has a Euro tote's 0.60 × 0.40 m floor, its long side across the arm, so that
    ten household objects cover 28 % of it and its far corners stay within the reach of a hand pointing
    down; its walls are low enough for side grasps. With `wall_height` and `floor_thickness` 0 it is no box at
    all but an area of the open table (the paper's protocol, sims/workcell_table.yaml).
    """

    center_xy: list[float] = field(default_factory=lambda: [0.5, 0.0])
    inner_size: list[float] = field(default_factory=lambda: [0.40, 0.60])
    wall_height: float = 0.06
    wall_thickness: float = 0.01
    floor_thickness: float = 0.01
    capacity: int = 15

    @property
    def floor_z(self) -> float:
        """Height of the bin's inner floor surface."""
        return self.floor_thickness

    @property
    def contents_top_z(self) -> float:
        """Height below which an object's origin counts as resting in the bin: 5 cm over its rim, and over
        0.10 m at least, so that a tall object standing in a low bin or on an open area counts."""
        return self.floor_z + max(self.wall_height, 0.10) + 0.05


@dataclass
class SettleConfig:
    """Drop-and-settle simulation of the clutter (see s4g_drake.world.scenes). Objects are dropped with their
    bounding box at least `drop_margin` inside the bin's walls, as a tote emptied over a bin's middle; they
    may still roll or slide against a wall."""

    time_step: float = 0.006
    velocity_threshold: float = 0.03
    max_time: float = 6.0
    check_interval: float = 0.05
    drop_gap: float = 0.01
    drop_margin: float = 0.03
    placement_attempts: int = 20


@dataclass
class WorkcellConfig:
    """The whole workcell: table, clutter bin, drop-off bin, arm base, camera, settling."""

    table: TableConfig = field(default_factory=TableConfig)
    bin: BinConfig = field(default_factory=BinConfig)
    # The drop-off bin is as large as the clutter bin: in a 0.26 × 0.22 m one, plates and bowls (up to 0.20 m
    # across) released over its centre landed on its rim or the pile and bounced out (docs/benchmarks.md).
    dropoff_bin: BinConfig = field(
        default_factory=lambda: BinConfig(
            center_xy=[-0.04, -0.41], inner_size=[0.56, 0.34], wall_height=0.10, capacity=30
        )
    )
    arm_base_xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    camera: CameraConfig = field(default_factory=CameraConfig)
    settle: SettleConfig = field(default_factory=SettleConfig)


def load_yaml_config(schema: type, path: Path):
    """Read a YAML file over `schema`'s defaults; a missing file or an unknown or mistyped field is a ConfigError."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config {path} does not exist")
    try:
        return yaml_load_typed(schema=schema, filename=str(path))
    except RuntimeError as error:
        raise ConfigError(f"{path}: {error}") from None


def load_workcell_config(path: Path = WORKCELL_YAML) -> WorkcellConfig:
    """Read a workcell YAML over the defaults and validate it."""
    config = load_yaml_config(WorkcellConfig, path)
    validate_workcell_config(config, source=str(path))
    return config


def validate_workcell_config(config: WorkcellConfig, source: str = "config") -> None:
    """Raise ConfigError naming the first value that is out of range."""
    checks = [
        (len(config.camera.position) == 3, "camera.position needs 3 numbers"),
        (len(config.camera.target) == 3, "camera.target needs 3 numbers"),
        (config.camera.noise_sigma >= 0, "camera.noise_sigma must be >= 0"),
        (0 < config.camera.depth_range[0] < config.camera.depth_range[1], "camera.depth_range must be 0 < near < far"),
        (config.camera.intrinsics.width > 0 and config.camera.intrinsics.height > 0, "camera image size must be > 0"),
        (len(config.arm_base_xyz) == 3, "arm_base_xyz needs 3 numbers"),
        (config.settle.time_step > 0, "settle.time_step must be > 0"),
        (config.settle.max_time > 0, "settle.max_time must be > 0"),
        (config.settle.velocity_threshold > 0, "settle.velocity_threshold must be > 0"),
        (config.settle.drop_margin >= 0, "settle.drop_margin must be >= 0"),
    ]
    for bin_name, b in (("bin", config.bin), ("dropoff_bin", config.dropoff_bin)):
        checks.append((len(b.inner_size) == 2 and min(b.inner_size) > 0, f"{bin_name}.inner_size needs 2 positive numbers"))
        checks.append((b.wall_height >= 0 and b.floor_thickness >= 0, f"{bin_name}.wall_height and floor_thickness must be >= 0"))
        checks.append((b.wall_thickness > 0, f"{bin_name}.wall_thickness must be > 0"))
        checks.append((b.capacity >= 1, f"{bin_name}.capacity must be >= 1"))
        if len(b.inner_size) == 2 and min(b.inner_size) > 0:
            room = int(b.inner_size[0] * b.inner_size[1] / MIN_FOOTPRINT)
            checks.append((b.capacity <= room, f"{bin_name}.capacity {b.capacity}: that many objects cannot fit on its "
                                               f"{b.inner_size[0]:.2f} x {b.inner_size[1]:.2f} m floor (at most {room}, "
                                               f"{MIN_FOOTPRINT} m² each)"))
    for ok, message in checks:
        if not ok:
            raise ConfigError(f"{source}: {message}")


def config_as_dict(config: WorkcellConfig) -> dict:
    """Plain-dict view of a config, for JSON records."""
    return dataclasses.asdict(config)
