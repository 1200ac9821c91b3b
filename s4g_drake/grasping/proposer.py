"""What every grasp method shares: the `Proposer` protocol, its timing record, its error and its input checks.

S4G's detector, the baselines (s4g_drake.grasping.baselines) and the label oracle are proposers: the evaluation,
the clearing diagram and the CLI take any of them (s4g_drake.grasping.methods names them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from s4g_drake.world.grasp import GraspArray


class DetectorError(ValueError):
    """A checkpoint or a cloud a grasp method cannot use."""


@dataclass
class DetectionTiming:
    """Milliseconds per stage of one detection."""

    preprocessing: float = 0.0
    forward: float = 0.0
    nms: float = 0.0


class Proposer(Protocol):
    """What a grasp method offers the harness: per-point (or per-candidate) grasps with qualities."""

    min_quality: float
    timing: DetectionTiming

    def propose(self, points_world: np.ndarray, camera_position: np.ndarray, workspace) -> tuple[GraspArray, np.ndarray]: ...


def check_cloud(points, name: str = "the cloud") -> np.ndarray:
    """`points` as a float (N, 3) array, or a DetectorError naming `name`: not numeric (N, 3), or not finite."""
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3 or not np.issubdtype(array.dtype, np.number):
        raise DetectorError(f"{name} must be a numeric (N, 3) array, got {array.dtype} {array.shape}")
    if not np.isfinite(array).all():
        raise DetectorError(f"{name} holds NaN or inf values; drop invalid points first")
    return array.astype(np.float64)


def check_position(position) -> np.ndarray:
    """A camera position as 3 finite floats, or a DetectorError."""
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise DetectorError(f"camera_position must be 3 finite numbers, got {position!r}")
    return p
