"""Point-cloud preprocessing: workspace crop and voxel grid (labelling and detection), radius outlier removal (detection)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from s4g_drake.world.config import BinConfig

VOXEL = 0.005  # m: the grid of the network's input clouds, in the training views and at detection alike


def workspace_box(b: BinConfig, margin: float = 0.03, height: float = 0.35) -> tuple[np.ndarray, np.ndarray]:
    """The box (lo, hi) over the bin that holds every graspable point: inner area plus walls and a margin."""
    half = 0.5 * np.asarray(b.inner_size) + b.wall_thickness + margin
    centre = np.asarray(b.center_xy)
    return np.array([*(centre - half), b.floor_z - 0.005]), np.array([*(centre + half), b.floor_z + height])


def bin_interior(b: BinConfig, margin: float = 0.01, height: float = 0.35) -> tuple[np.ndarray, np.ndarray]:
    """The box (lo, hi) inside the bin's walls, `margin` in from them and from the floor: where the
    centre of a grasp on an object lies (a grasp centred outside it pinches a wall)."""
    half = 0.5 * np.asarray(b.inner_size) - margin
    centre = np.asarray(b.center_xy)
    return np.array([*(centre - half), b.floor_z + margin / 2]), np.array([*(centre + half), b.floor_z + height])


def crop(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the points inside the axis-aligned box [lo, hi]."""
    return np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))


def voxel_indices(points: np.ndarray, size: float) -> np.ndarray:
    """Indices of one point per occupied voxel of edge `size` (the first in each, in input order).

    The voxel's three integer coordinates are packed into one int64 key, so the grouping is a 1-D
    `np.unique` (about 7× faster than the row-wise one on a 17k-point view).
    """
    if size <= 0:
        raise ValueError(f"voxel size must be > 0, got {size}")
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    _, first = np.unique(packed_keys(np.floor(points / size).astype(np.int64)), return_index=True)
    return np.sort(first)


def packed_keys(rows: np.ndarray) -> np.ndarray:
    """One int64 per row of an (N, k) integer array, ordered as the rows are lexicographically, so a 1-D
    `np.unique` of the keys groups and orders the rows exactly as the row-wise one does, several times
    faster (voxel and cell grids, the contact model's point groups). Rows too spread out to pack (a
    point thrown kilometres away) get their rank among the distinct rows instead, the row-wise way."""
    rows = np.asarray(rows)
    if rows.ndim != 2 or not np.issubdtype(rows.dtype, np.integer):
        raise ValueError(f"rows must be an (N, k) integer array, got {rows.dtype} {rows.shape}")
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    rows = rows.astype(np.int64) - rows.min(axis=0)
    span = rows.max(axis=0) + 1
    if np.prod(span.astype(float)) >= 2.0**62:
        return np.unique(rows, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)
    key = rows[:, 0].copy()
    for column, size in zip(rows.T[1:], span[1:]):
        key = key * size + column
    return key


def dense_points(points: np.ndarray, radius: float, neighbours: int) -> np.ndarray:
    """Mask of the points with more than `neighbours` others within `radius` (radius outlier removal).

    The test is on the distance to the `neighbours`-th nearest other point, one k-NN query, rather
    than a count of every point in each ball (about 2× faster on a camera view).
    """
    if len(points) <= neighbours:
        return np.zeros(len(points), dtype=bool)
    distance = cKDTree(points).query(points, k=neighbours + 1, distance_upper_bound=radius)[0]
    return np.isfinite(distance[:, neighbours])
