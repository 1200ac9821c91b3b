"""The observed objects of a cloud, as a robot's depth camera allows: no object model, only geometry.

The points above the bin floor and inside its walls can be objects (`object_points`); they are joined
into segments where they lie within SEGMENT_RADIUS of each other (`segment`: the connected components of
that radius graph, i.e. DBSCAN with a one-point core, then segments of fewer than MIN_SEGMENT_POINTS
dropped as noise). Objects that touch fall into one segment. The pushes (s4g_drake.motion.push) and the
selection's memory of failed repairs (s4g_drake.grasping.selection.on_failed_segments) both read them.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from s4g_drake.world.config import BinConfig

FLOOR_CLEARANCE = 0.01  # m: object points lie this far above the bin floor
WALL_MARGIN = 0.005  # m: points this near a wall's inner face are the wall's
SEGMENT_RADIUS = 0.01  # m: points this near each other belong to one segment (the methods' clouds lie on a 5 mm voxel grid)
MIN_SEGMENT_POINTS = 15


def interior(b: BinConfig, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The bin's inner area (lo, hi, both (2,)), `margin` in from its walls."""
    half = 0.5 * np.asarray(b.inner_size) - margin
    centre = np.asarray(b.center_xy, float)
    return centre - half, centre + half


def object_points(cloud: np.ndarray, b: BinConfig) -> np.ndarray:
    """The points (M, 3) of `cloud` that can be objects: FLOOR_CLEARANCE above the bin floor and WALL_MARGIN
    inside its walls."""
    lo, hi = interior(b, WALL_MARGIN)
    keep = np.all((cloud[:, :2] >= lo) & (cloud[:, :2] <= hi), axis=1) & (cloud[:, 2] >= b.floor_z + FLOOR_CLEARANCE)
    return cloud[keep]


def segment(points: np.ndarray, radius: float = SEGMENT_RADIUS, min_points: int = MIN_SEGMENT_POINTS) -> np.ndarray:
    """Segment labels (M,) of `points`, 0, 1, ... by decreasing size; -1 for points of segments smaller than
    `min_points`. Two points within `radius` share a segment (Euclidean clustering)."""
    if len(points) == 0:
        return np.zeros(0, int)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray").reshape(-1, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    _, components = connected_components(graph, directed=False)
    sizes = np.bincount(components)
    order = [c for c in np.argsort(-sizes, kind="stable") if sizes[c] >= min_points]
    labels = np.full(len(points), -1)
    for label, component in enumerate(order):
        labels[components == component] = label
    return labels
