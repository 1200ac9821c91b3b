"""SceneRecord: one rendered clutter scene, saved as `scene.npz` + `scene.json`.

The files open without this package: `numpy.load("scene.npz")` gives the
arrays and `json.load` the metadata. Point ids: an object's index in the
scene (0..n-1), or TABLE_ID / BIN_ID / OTHER_ID for the workcell and anything
else (robot, camera mount, no label). Both files are written to temporary
names and renamed into place, so a crash never leaves a half-written scene.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from s4g_drake.world.config import CameraIntrinsics

TABLE_ID = -1
BIN_ID = -2
OTHER_ID = -3
NPZ_NAME = "scene.npz"
JSON_NAME = "scene.json"
ARRAY_FIELDS = (
    "object_poses",
    "complete_points",
    "complete_normals",
    "complete_ids",
    "viewed_points",
    "viewed_ids",
    "depth",
    "noisy_depth",
    "camera_pose",
)


class SceneFileError(ValueError):
    """A scene folder is missing files or holds malformed data."""


@dataclass
class SceneRecord:
    """Everything later stages need from one scene: objects, clouds, image and camera."""

    seed: int
    density: str
    object_names: list[str]
    object_families: list[str]
    object_poses: np.ndarray
    complete_points: np.ndarray
    complete_normals: np.ndarray
    complete_ids: np.ndarray
    viewed_points: np.ndarray
    viewed_ids: np.ndarray
    depth: np.ndarray
    noisy_depth: np.ndarray
    camera_pose: np.ndarray
    intrinsics: CameraIntrinsics
    noise_sigma: float
    settle_report: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One line for the CLI."""
        dropped = len(self.settle_report.get("dropped", []))
        return (
            f"scene seed={self.seed}: {len(self.object_names)} objects ({self.density}), "
            f"{len(self.viewed_points)} viewed points, {len(self.complete_points)} complete-cloud points, "
            f"{dropped} dropped, settled in {self.settle_report.get('sim_time', 0.0):.2f} s sim"
        )

    def save(self, folder: Path) -> None:
        """Write scene.npz and scene.json into `folder` atomically (temp file, then rename)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name) for name in ARRAY_FIELDS}
        meta = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ARRAY_FIELDS}
        meta["intrinsics"] = dataclasses.asdict(self.intrinsics)
        meta["id_codes"] = {"table": TABLE_ID, "bin": BIN_ID, "other": OTHER_ID}
        _atomic_write(folder / NPZ_NAME, lambda f: np.savez_compressed(f, **arrays))
        _atomic_write(folder / JSON_NAME, lambda f: f.write(json.dumps(meta, indent=2).encode()))

    @classmethod
    def load(cls, folder: Path) -> SceneRecord:
        """Read a scene folder written by `save`."""
        folder = Path(folder)
        for name in (NPZ_NAME, JSON_NAME):
            if not (folder / name).is_file():
                raise SceneFileError(f"{folder} is not a scene folder: {name} is missing")
        try:
            meta = json.loads((folder / JSON_NAME).read_text())
            with np.load(folder / NPZ_NAME) as data:
                arrays = {name: data[name] for name in ARRAY_FIELDS}
        except (OSError, ValueError, KeyError) as error:
            raise SceneFileError(f"{folder}: cannot read the scene ({error})") from None
        meta.pop("id_codes", None)
        meta["intrinsics"] = CameraIntrinsics(**meta["intrinsics"])
        return cls(**meta, **arrays)


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
