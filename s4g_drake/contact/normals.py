"""Surface normals for the contact model (PCA and the paper's smoothing rule), and the
cloud checks and chunked ball queries that the contact modules share.

The paper smooths the normal at p_i over a ball of radius r = 23 mm (the finger
width) but drops neighbours farther than 3 mm from p_i's tangent plane (the pad's
allowed deformation), so edges and corners keep the normals of their faces.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import open3d
from scipy import sparse
from scipy.spatial import cKDTree

from s4g_drake.world.gripper import GRIPPER

PAIR_BUDGET = 500_000
PLANE_TOLERANCE = 1e-6
_SAMPLE = 64


def check_cloud(
    points: np.ndarray, normals: np.ndarray | None = None, ids: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Float (N, 3) points, unit (N, 3) normals and integer (N,) ids, or a ValueError naming the problem."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if len(points) == 0:
        raise ValueError("the point cloud is empty")
    if not np.isfinite(points).all():
        raise ValueError("points contain NaN or inf")
    if normals is not None:
        normals = np.asarray(normals, dtype=float)
        if normals.shape != points.shape:
            raise ValueError(f"normals must have the points' shape {points.shape}, got {normals.shape}")
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        if not (np.isfinite(length).all() and (length > 0).all()):
            raise ValueError("normals contain NaN, inf or zero vectors")
        normals = normals / length
    if ids is not None:
        ids = np.asarray(ids)
        if ids.shape != points.shape[:1] or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"ids must be integers of shape ({len(points)},), got {ids.dtype} {ids.shape}")
    return points, normals, ids


def ball_pairs(
    tree: cKDTree, centres: np.ndarray, radius: float, budget: int = PAIR_BUDGET
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield (centre index, tree-point index) for every tree point within `radius` of a centre.

    Centres go a chunk at a time, sized from a sample's neighbour count so each
    chunk holds about `budget` pairs: memory stays bounded on dense clouds.
    """
    n = len(centres)
    if n == 0:
        return
    sample = centres[np.linspace(0, n - 1, min(n, _SAMPLE)).astype(int)]
    mean = tree.query_ball_point(sample, radius, return_length=True).mean()
    step = int(np.clip(budget / max(mean, 1.0), 1, n))
    for start in range(0, n, step):
        found = cKDTree(centres[start:start + step]).sparse_distance_matrix(tree, radius, output_type="ndarray")
        yield found["i"] + start, found["j"]


def segment_sum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Row sums of (M, k) `values` grouped by `index` into n groups, as one sparse product."""
    m = len(index)
    return sparse.csr_matrix((np.ones(m), (index, np.arange(m))), shape=(n, m)) @ values


def _neighbour_moments(
    points: np.ndarray, radius: float, keep: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """Per point (n, 13): neighbour count, Σd and Σddᵀ over the offsets d = p_k − p_i within `radius`
    that `keep(i, d)` accepts."""
    sums = np.zeros((len(points), 13))
    tree = cKDTree(points)
    for i, k in ball_pairs(tree, points, radius):
        d = points[k] - points[i]
        if keep is not None:
            mask = keep(i, d)
            i, d = i[mask], d[mask]
        features = np.concatenate([np.ones((len(d), 1)), d, (d[:, :, None] * d[:, None, :]).reshape(-1, 9)], axis=1)
        sums += segment_sum(i, features, len(points))
    return sums


def _pca_normals(sums: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """`_least_variance` of the neighbourhoods whose moments are `sums` (see `_neighbour_moments`)."""
    count = np.maximum(sums[:, :1], 1.0)
    mean = sums[:, 1:4] / count
    covariance = sums[:, 4:].reshape(-1, 3, 3) / count[:, :, None] - mean[:, :, None] * mean[:, None, :]
    return _least_variance(covariance, sums[:, 0] >= 3, toward)


def _plain_pca_normals(points: np.ndarray, radius: float, toward: np.ndarray) -> np.ndarray:
    """`_least_variance` of the plain radius neighbourhoods, their covariances from open3d (on an 8k-point
    view about 3× faster than the moment sums, and equal to them within rounding)."""
    cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(points))
    cloud.estimate_covariances(open3d.geometry.KDTreeSearchParamRadius(radius))
    third = cKDTree(points).query(points, k=3, distance_upper_bound=np.nextafter(radius, np.inf))[0][:, -1]
    return _least_variance(np.asarray(cloud.covariances), np.isfinite(third), toward)


def _least_variance(covariance: np.ndarray, enough: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Least-variance direction of each (N, 3, 3) neighbourhood covariance, signed to agree with `toward`.

    A neighbourhood without a usable plane keeps `toward`, where rounding would otherwise pick the answer:
    fewer than 3 points (`enough` false); collinear points (middle eigenvalue ≤ PLANE_TOLERANCE × the
    largest), whose least-variance direction is any direction across the line; a plane holding `toward`
    (|n·toward| ≤ PLANE_TOLERANCE, such as a camera's scan line seen edge-on), which has no sign.
    """
    values, vectors = np.linalg.eigh(covariance)
    normals = vectors[:, :, 0]
    along = (normals * toward).sum(axis=1)
    normals *= np.where(along < 0, -1.0, 1.0)[:, None]
    planar = enough & (values[:, 1] > PLANE_TOLERANCE * values[:, 2]) & (np.abs(along) > PLANE_TOLERANCE)
    return np.where(planar[:, None], normals, toward)


def estimate_normals(
    points: np.ndarray, radius: float, viewpoint: np.ndarray | None = None, reference: np.ndarray | None = None
) -> np.ndarray:
    """Unit PCA normals (N, 3) from the neighbours within `radius`; a point whose neighbours span no
    plane (fewer than 3, or collinear) takes the orientation's direction.

    Give exactly one orientation: `viewpoint` (3,) — normals face it, as for a
    camera's cloud — or `reference` (N, 3) normals to agree with.
    """
    points, reference, _ = check_cloud(points, reference)
    if radius <= 0:
        raise ValueError(f"normal radius must be > 0, got {radius}")
    if (viewpoint is None) == (reference is None):
        raise ValueError("give exactly one of viewpoint and reference to orient the normals")
    if reference is None:
        viewpoint = np.asarray(viewpoint, dtype=float)
        if viewpoint.shape != (3,) or not np.isfinite(viewpoint).all():
            raise ValueError(f"viewpoint must be a finite (3,) point, got {viewpoint}")
        towards_view = viewpoint - points
        reference = towards_view / np.maximum(np.linalg.norm(towards_view, axis=1, keepdims=True), 1e-12)
    return _plain_pca_normals(points, radius, reference)


def smooth_normals(
    points: np.ndarray,
    normals: np.ndarray,
    radius: float = GRIPPER.finger_width,
    max_offset: float = GRIPPER.pad_thickness,
) -> np.ndarray:
    """The paper's smoothed normals (N, 3), keeping each input normal's orientation.

    The normal at p_i is re-fitted to its neighbours within `radius` (the finger
    width, 23 mm), leaving out every neighbour p_k with |(p_k − p_i)·n_i| >
    `max_offset` (the pad's 3 mm deformation).
    """
    points, normals, _ = check_cloud(points, normals)
    if radius <= 0 or max_offset < 0:
        raise ValueError(f"need radius > 0 and max_offset >= 0, got {radius} and {max_offset}")

    def near_tangent_plane(i: np.ndarray, d: np.ndarray) -> np.ndarray:
        return np.abs((d * normals[i]).sum(axis=1)) <= max_offset

    return _pca_normals(_neighbour_moments(points, radius, near_tangent_plane), normals)
