"""The Grasp value type and its batched container GraspArray.

A grasp is a pose h ∈ SE(3) of the grasp frame in the world, a quality score
and an opening width (metres). The grasp frame is the gripper's (see
s4g_drake/world/gripper.py and docs/grasp_frame.md):

* origin at the finger base, on the approach axis;
* x (first column of R) is the approach direction, palm → fingertips;
* y (second column) is the closing direction, left finger at +y;
* z = x × y is the hand-thickness direction.

The gripper is symmetric under a 180° turn about x, so h and h · diag(1, −1, −1, 1)
are the same physical grasp (:meth:`Grasp.symmetric`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from s4g_drake.world.geometry import as_rigid_transforms, symmetric_poses
from s4g_drake.world.gripper import GRIPPER, GripperGeometry


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Grasp:
    """One grasp: pose (4, 4) of the grasp frame in the world, score, width (m)."""

    pose: np.ndarray
    score: float
    width: float

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=float)
        if pose.shape != (4, 4):
            raise ValueError(f"grasp pose must have shape (4, 4), got {pose.shape}")
        pose = as_rigid_transforms(pose[None], "grasp pose")[0].copy()
        if not (math.isfinite(self.score) and math.isfinite(self.width) and self.width >= 0):
            raise ValueError(f"grasp score must be finite and width finite and >= 0, got {self.score}, {self.width}")
        object.__setattr__(self, "pose", _frozen(pose))
        object.__setattr__(self, "score", float(self.score))
        object.__setattr__(self, "width", float(self.width))

    @property
    def rotation(self) -> np.ndarray:
        return self.pose[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.pose[:3, 3]

    @property
    def approach(self) -> np.ndarray:
        """The x axis: from the palm towards the fingertips."""
        return self.pose[:3, 0]

    @property
    def closing(self) -> np.ndarray:
        """The y axis: the direction the fingers close along."""
        return self.pose[:3, 1]

    def as_matrix(self) -> np.ndarray:
        """A writable copy of the 4 × 4 pose."""
        return self.pose.copy()

    @classmethod
    def from_matrix(cls, matrix: Any, score: float = 0.0, width: float = GRIPPER.max_opening) -> Grasp:
        return cls(np.asarray(matrix, dtype=float), score, width)

    def symmetric(self) -> Grasp:
        """The same physical grasp, turned 180° about the approach axis (R · diag(1, −1, −1))."""
        return Grasp(symmetric_poses(self.pose[None])[0], self.score, self.width)

    def to_json(self) -> dict[str, Any]:
        """Plain lists and floats, for `json.dump`; loads without this package."""
        return {"pose": self.pose.tolist(), "score": self.score, "width": self.width}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Grasp:
        return cls(np.array(data["pose"], dtype=float), data["score"], data["width"])


@dataclass(frozen=True, eq=False)
class GraspArray:
    """N grasps as arrays: poses (N, 4, 4), scores (N,), widths (N,).

    `GraspArray(**np.load(path))` reads what `np.savez(path, **grasps.as_arrays())` wrote.
    """

    poses: np.ndarray
    scores: np.ndarray
    widths: np.ndarray

    def __post_init__(self) -> None:
        poses = as_rigid_transforms(self.poses, "grasp poses").copy()
        scores = np.array(self.scores, dtype=float).reshape(-1)
        widths = np.array(self.widths, dtype=float).reshape(-1)
        if not len(poses) == len(scores) == len(widths):
            raise ValueError(f"GraspArray: {len(poses)} poses, {len(scores)} scores and {len(widths)} widths")
        if not (np.isfinite(scores).all() and np.isfinite(widths).all() and (widths >= 0).all()):
            raise ValueError("GraspArray: scores must be finite and widths finite and >= 0")
        for name, value in (("poses", poses), ("scores", scores), ("widths", widths)):
            object.__setattr__(self, name, _frozen(value))

    def __len__(self) -> int:
        return len(self.scores)

    def __getitem__(self, index: Any) -> Grasp | GraspArray:
        """An integer gives a Grasp; a slice, mask or index array gives a GraspArray."""
        if isinstance(index, (int, np.integer)):
            return Grasp(self.poses[index], self.scores[index], self.widths[index])
        return GraspArray(self.poses[index], self.scores[index], self.widths[index])

    def to_grasps(self) -> list[Grasp]:
        return [self[k] for k in range(len(self))]

    @classmethod
    def from_grasps(cls, grasps: Sequence[Grasp]) -> GraspArray:
        if not grasps:
            return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))
        return cls(np.stack([g.pose for g in grasps]), [g.score for g in grasps], [g.width for g in grasps])

    @classmethod
    def concatenate(cls, parts: Sequence[GraspArray]) -> GraspArray:
        """The grasps of `parts`, one after another (at least one part)."""
        return cls(*(np.concatenate([getattr(part, name) for part in parts]) for name in ("poses", "scores", "widths")))

    def as_arrays(self) -> dict[str, np.ndarray]:
        """The arrays by field name, for `np.savez`."""
        return {"poses": self.poses, "scores": self.scores, "widths": self.widths}


def read_grasps_json(path: Path, gripper: GripperGeometry = GRIPPER) -> GraspArray:
    """The grasps of a grasp file (`s4g-drake detect --out`: {"grasps": [{"pose", "score", "width"}, ...]}),
    refused with one message naming the file and the first bad entry, a width outside the hand's range
    included."""
    path = Path(path)
    try:
        entries = json.loads(path.read_text())["grasps"]
        grasps = GraspArray.from_grasps([Grasp.from_json(e) for e in entries])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: not a grasp file ({type(error).__name__}: {error}); expected "
                         '{"grasps": [{"pose": 4x4, "score": s, "width": w}, ...]}') from None
    gripper.check_widths(grasps.widths, str(path))
    return grasps
