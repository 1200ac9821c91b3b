"""Network and loss hyper-parameters: dataclasses loaded from YAML (sims/network_*.yaml).

The defaults are the paper's network (the S4G release config): "paper" names
sims/network_paper.yaml, "cpu" a smaller one sized for training on a 2-core CPU.
No `from __future__ import annotations` here: pydrake's YAML loader reads the
real type annotations.
"""

from dataclasses import asdict, dataclass, field
from pathlib import Path

from s4g_drake import SIMS_DIR
from s4g_drake.contact.labels import N_CLASSES
from s4g_drake.world.config import ConfigError, load_yaml_config

NAMED_CONFIGS = {"paper": SIMS_DIR / "network_paper.yaml", "cpu": SIMS_DIR / "network_cpu.yaml"}


@dataclass
class LossConfig:
    """Weights of the S4G loss: λ_rot, λ_t, λ_s, the width term's (metres, like λ_t's) and the per-class
    cross-entropy weights."""

    rotation_weight: float = 5.0
    translation_weight: float = 20.0
    score_weight: float = 1.0
    width_weight: float = 20.0
    class_weights: list[float] = field(default_factory=lambda: [0.5] + [1.0] * (N_CLASSES - 1))


@dataclass
class NetworkConfig:
    """The PointNet++ grasp network: 3 set-abstraction and 3 feature-propagation layers, 3 per-point heads.

    `num_points` is the cloud size the data pipeline resamples every view to;
    the network itself accepts any cloud of at least `sa_centroids[0]` points.
    Radii are in metres. `fp_mlps[0]` is the coarsest FP layer (from the last
    SA level up), `fp_mlps[-1]` the one that returns to the input points.

    `translation_anchor` says which point of the grasp the translation head predicts: the point on
    the approach axis this fraction of the finger length ahead of the finger base. 0 is the grasp
    frame's origin, the finger base (the paper's frame, and checkpoints made before the field
    existed). 0.5 is the middle of the closing region, which stays put when the approach turns about
    the closing axis, so it is the same target for every approach a contact pair admits.

    `width_head` adds a fourth head: each point's grasp width, which the hand opens to before it
    closes (GripperGeometry.pregrasp_opening). Checkpoints made before it have none, and their grasps
    open the hand fully.
    """

    num_points: int = 25600
    sa_centroids: list[int] = field(default_factory=lambda: [5120, 1024, 256])
    sa_radii: list[float] = field(default_factory=lambda: [0.02, 0.08, 0.32])
    sa_neighbours: list[int] = field(default_factory=lambda: [64, 64, 64])
    sa_mlps: list[list[int]] = field(default_factory=lambda: [[128, 128, 256], [256, 256, 512], [512, 512, 1024]])
    fp_mlps: list[list[int]] = field(default_factory=lambda: [[1024, 1024], [512, 512], [256, 256, 256]])
    head_mlp: list[int] = field(default_factory=lambda: [512, 256, 256, 128])
    score_dropout: float = 0.5
    n_classes: int = N_CLASSES
    translation_anchor: float = 0.0
    width_head: bool = False
    loss: LossConfig = field(default_factory=LossConfig)

    def weights_config(self) -> dict:
        """The fields that shape the weights: two configs equal here can share a state dict."""
        return {k: v for k, v in asdict(self).items() if k not in ("translation_anchor", "loss", "score_dropout")}


def config_from_dict(stored: dict) -> NetworkConfig:
    """The NetworkConfig a checkpoint stored (`dataclasses.asdict`); fields it predates keep their defaults."""
    return NetworkConfig(**{**stored, "loss": LossConfig(**stored["loss"])})


def load_network_config(name_or_path: str | Path) -> NetworkConfig:
    """The config named "paper" or "cpu", or the one in a YAML file, read over the defaults and validated."""
    path = NAMED_CONFIGS.get(str(name_or_path), Path(name_or_path))
    if not path.is_file():
        raise ConfigError(f"network config {name_or_path!r} is neither {sorted(NAMED_CONFIGS)} nor an existing file")
    config = load_yaml_config(NetworkConfig, path)
    validate_network_config(config, source=str(path))
    return config


def validate_network_config(config: NetworkConfig, source: str = "network config") -> None:
    """Raise ConfigError naming the first inconsistent or out-of-range value."""
    layers = len(config.sa_centroids)
    centroids = config.sa_centroids
    checks = [
        (layers >= 1, "sa_centroids needs at least one layer"),
        (len(config.sa_radii) == layers, "sa_radii needs one radius per SA layer"),
        (len(config.sa_neighbours) == layers, "sa_neighbours needs one count per SA layer"),
        (len(config.sa_mlps) == layers, "sa_mlps needs one MLP per SA layer"),
        (len(config.fp_mlps) == layers, "fp_mlps needs one MLP per SA layer"),
        (
            all(a > b for a, b in zip([config.num_points] + centroids, centroids)),
            "sa_centroids must decrease from num_points",
        ),
        (min(centroids, default=0) >= 1, "sa_centroids must be >= 1"),
        (all(r > 0 for r in config.sa_radii), "sa_radii must be > 0"),
        (all(k >= 1 for k in config.sa_neighbours), "sa_neighbours must be >= 1"),
        (all(m and min(m) >= 1 for m in config.sa_mlps + config.fp_mlps), "every SA/FP MLP needs widths >= 1"),
        (bool(config.head_mlp) and min(config.head_mlp, default=0) >= 1, "head_mlp needs widths >= 1"),
        (0.0 <= config.score_dropout < 1.0, "score_dropout must be in [0, 1)"),
        (config.n_classes >= 2, "n_classes must be >= 2"),
        (0.0 <= config.translation_anchor <= 1.0, "translation_anchor must be in [0, 1] (a fraction of the finger length)"),
        (len(config.loss.class_weights) == config.n_classes, "loss.class_weights needs one weight per class"),
        (min(config.loss.class_weights, default=0) > 0, "loss.class_weights must be > 0"),
        (
            min(config.loss.rotation_weight, config.loss.translation_weight, config.loss.score_weight,
                config.loss.width_weight) >= 0,
            "loss weights must be >= 0",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(f"{source}: {message}")
