"""Candidate grasp poses from antipodal contact pairs.

Each pair fixes the closing axis y (from p_i to p_j). The approach axis x is
swept around y at `n_approaches` evenly spaced angles over 360° (default 12,
every 30°), and the gripper is set at a few depths along x: the pair's midpoint
sits at x = depth in the grasp frame, so the origin is midpoint − depth·x. The
default depths put the midpoint 2, 4, 6 and 8 cm from the finger base of the
9 cm fingers (the S4G release's local search, as fractions of the finger
length). The deepest one is the fingertip grasp: the only one whose fingers stay
off the floor under an object lying low in the bin (a 43 mm cylinder on its side
has its contacts 21 mm up; with the midpoint at 3/4 of the finger length the
tips reach 22 mm below them).

Pairs are unordered (i < j), so sweeping x over the full circle with y fixed
yields no duplicates: the 180° symmetry maps (x, y) to (x, −y), which is the
same pair read the other way round and is not generated again.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from s4g_drake.contact.normals import check_cloud
from s4g_drake.contact.pairs import ContactPairs
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GripperGeometry

DEFAULT_APPROACHES = 12
DEFAULT_DEPTH_FRACTIONS = (2 / 9, 4 / 9, 6 / 9, 8 / 9)


@dataclass(frozen=True, eq=False)
class Candidates:
    """Candidate grasps (score 0, width = the pair's distance) and the pair index of each."""

    grasps: GraspArray
    pair: np.ndarray


def _perpendicular_basis(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (M, 3) completing each unit y to a right-handed orthonormal frame."""
    helper = np.eye(3)[np.argmin(np.abs(y), axis=1)]
    e1 = np.cross(y, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(y, e1)


def grasp_candidates(
    points: np.ndarray,
    pairs: ContactPairs,
    gripper: GripperGeometry = GRIPPER,
    n_approaches: int = DEFAULT_APPROACHES,
    depths: Sequence[float] | None = None,
) -> Candidates:
    """Poses (pairs × n_approaches × depths, pair-major) for every pair that fits the opening."""
    points = check_cloud(points)[0]
    depths = np.asarray(
        [f * gripper.finger_length for f in DEFAULT_DEPTH_FRACTIONS] if depths is None else depths, dtype=float
    )
    if n_approaches < 1 or depths.ndim != 1 or len(depths) == 0:
        raise ValueError("need n_approaches >= 1 and a non-empty 1-D list of depths")
    if ((depths < 0) | (depths > gripper.finger_length)).any():
        raise ValueError(f"depths must lie within the finger length [0, {gripper.finger_length}] m")
    if len(pairs) and max(pairs.i.max(), pairs.j.max()) >= len(points):
        raise ValueError("pair indices exceed the number of points")
    offset = points[pairs.j] - points[pairs.i]
    width = np.linalg.norm(offset, axis=1)
    pair = np.flatnonzero((width > 0) & (width <= gripper.max_opening))
    y = offset[pair] / width[pair, None]
    e1, e2 = _perpendicular_basis(y)
    angle = 2 * np.pi * np.arange(n_approaches) / n_approaches
    x = np.cos(angle)[None, :, None] * e1[:, None] + np.sin(angle)[None, :, None] * e2[:, None]
    y = np.broadcast_to(y[:, None], x.shape)
    poses = np.zeros((len(pair), n_approaches, len(depths), 4, 4))
    poses[..., :3, :3] = np.stack([x, y, np.cross(x, y)], axis=-1)[:, :, None]
    middle = (points[pairs.i[pair]] + points[pairs.j[pair]]) / 2
    poses[..., :3, 3] = middle[:, None, None] - depths[None, None, :, None] * x[:, :, None]
    poses[..., 3, 3] = 1.0
    repeat = n_approaches * len(depths)
    grasps = GraspArray(poses.reshape(-1, 4, 4), np.zeros(len(pair) * repeat), np.repeat(width[pair], repeat))
    return Candidates(grasps, np.repeat(pair, repeat))
