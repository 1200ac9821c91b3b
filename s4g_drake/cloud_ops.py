"""Point-cloud preprocessing shared by labelling and detection: workspace crop and voxel grid."""

from __future__ import annotations

import numpy as np

from s4g_drake.config import BinConfig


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
    """Indices of one point per occupied voxel of edge `size` (the first in each, in input order)."""
    if size <= 0:
        raise ValueError(f"voxel size must be > 0, got {size}")
    keys = np.floor(points / size).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)
