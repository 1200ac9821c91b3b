"""A user's cloud made fit for the detector (`s4g-drake detect`): its support plane, its workspace, and
warnings where it is implausible for a tabletop view.

The network was trained on a bin's contents seen from about a metre, cropped to the bin (s4g_drake.world.cloud_ops.
workspace_box). A raw cloud of a real scene holds much more: the table, the room behind it, a robot.
`prepare_cloud` removes the dominant plane (Open3D's RANSAC; a plane holding under PLANE_MIN_SHARE of the
points is no support) and, without a given workspace, crops to the region above that plane over its extent,
WORKSPACE_HEIGHT high. It warns (CloudWarning) where the cloud cannot be a tabletop view in metres: wider
than MILLIMETRE_EXTENT (millimetres), wider than TABLETOP_EXTENT, a median range from the camera over
TABLETOP_RANGE, a support plane tilted more than MAX_TILT_DEG from horizontal (not a z-up frame), or fewer
than MIN_POINTS points in the workspace. The CLI's `--strict` turns these warnings into errors.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import open3d

from s4g_drake.world.cloud_ops import crop

PLANE_DISTANCE = 0.005  # m, RANSAC inlier distance: the detector's voxel
PLANE_MIN_SHARE = 0.2
PLANE_ITERATIONS = 1000
REFITS = 3
WORKSPACE_HEIGHT = 0.35  # m above the plane, as cloud_ops.workspace_box
MILLIMETRE_EXTENT = 30.0  # m
TABLETOP_EXTENT = 3.0  # m
TABLETOP_RANGE = 2.0  # m
MAX_TILT_DEG = 20.0
MIN_POINTS = 100

Workspace = tuple[np.ndarray, np.ndarray]


class CloudWarning(UserWarning):
    """A cloud implausible for a tabletop view (an error under `detect --strict`)."""


@dataclass(frozen=True)
class Plane:
    """A plane n·x + d = 0 (n a unit normal) and the mask of the cloud's points within PLANE_DISTANCE of it."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray

    @property
    def tilt_deg(self) -> float:
        """Angle between the plane and the horizontal."""
        return float(np.degrees(np.arccos(min(abs(self.normal[2]), 1.0))))


def support_plane(points: np.ndarray, seed: int = 0) -> Plane | None:
    """The plane holding the most points, or None when it holds under PLANE_MIN_SHARE of them.

    RANSAC runs seeded and on one thread, so a cloud always gets the same plane. Its best draw is only near
    the plane: it is refitted REFITS times by least squares to the points within half its distance (a
    parallel surface within its distance, a bin's floor 10 mm over the table, would tilt a fit to all).
    """
    if len(points) < 3:
        return None
    cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(points))
    threads = open3d.utility.get_max_threads()
    open3d.utility.set_max_threads(1)
    try:
        open3d.utility.random.seed(seed)
        model, indices = cloud.segment_plane(PLANE_DISTANCE, 3, PLANE_ITERATIONS)
    finally:
        open3d.utility.set_max_threads(threads)
    if len(indices) < PLANE_MIN_SHARE * len(points):
        return None
    near = np.zeros(len(points), bool)
    near[np.asarray(indices)] = True
    for _ in range(REFITS):
        normal, offset = _fit_plane(points[near])
        near = np.abs(points @ normal + offset) <= PLANE_DISTANCE / 2
    return Plane(normal, offset, np.abs(points @ normal + offset) <= PLANE_DISTANCE)


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The least-squares plane (unit normal, offset) through `points`."""
    centre = points.mean(axis=0)
    normal = np.linalg.svd(points - centre, full_matrices=False)[2][-1]
    return normal, float(-normal @ centre)


def prepare_cloud(points: np.ndarray, camera: np.ndarray, workspace: Workspace | None = None,
                  keep_plane: bool = False) -> tuple[np.ndarray, Workspace | None]:
    """The cloud without its support plane (unless `keep_plane`) and the workspace to crop it to: the one
    given, else the region above the plane (None when there is no horizontal one). Warns as the module says."""
    _check_scale(points, np.asarray(camera, float))
    plane = support_plane(points)
    if plane is not None and plane.tilt_deg > MAX_TILT_DEG:
        warnings.warn(f"the cloud's dominant plane is tilted {plane.tilt_deg:.0f} deg from horizontal: the detector "
                      f"expects a world frame with z up", CloudWarning, stacklevel=2)
    if workspace is None and plane is not None and plane.tilt_deg <= MAX_TILT_DEG:
        workspace = _above(points[plane.inliers], keep_plane)
    if plane is not None and not keep_plane:
        points = points[~plane.inliers]
    inside = len(points) if workspace is None else len(crop(points, *workspace))
    if inside < MIN_POINTS:
        where = "the cloud" if workspace is None else "the workspace " + " to ".join(str(np.round(v, 3).tolist()) for v in workspace)
        warnings.warn(f"only {inside} points lie in {where}: check the cloud's frame and units", CloudWarning, stacklevel=2)
    return points, workspace


def _above(plane_points: np.ndarray, keep_plane: bool) -> Workspace:
    """The box over the plane's extent from its height (less PLANE_DISTANCE with `keep_plane`) up WORKSPACE_HEIGHT."""
    height = float(np.median(plane_points[:, 2]))
    bottom = height - PLANE_DISTANCE if keep_plane else height
    lo, hi = plane_points.min(axis=0), plane_points.max(axis=0)
    return np.array([lo[0], lo[1], bottom]), np.array([hi[0], hi[1], height + WORKSPACE_HEIGHT])


def _check_scale(points: np.ndarray, camera: np.ndarray) -> None:
    """Warn when the cloud is too wide, or too far from the camera, to be a tabletop view in metres."""
    if not len(points):
        return
    extent = float(np.ptp(points, axis=0).max())
    distance = float(np.median(np.linalg.norm(points - camera, axis=1)))
    if extent > MILLIMETRE_EXTENT:
        warnings.warn(f"the cloud spans {extent:.3g} m: it looks like millimetres (scale it by 0.001)", CloudWarning, stacklevel=3)
    elif extent > TABLETOP_EXTENT:
        warnings.warn(f"the cloud spans {extent:.3g} m, more than a tabletop ({TABLETOP_EXTENT:g} m): crop it or give "
                      f"--workspace", CloudWarning, stacklevel=3)
    elif distance > TABLETOP_RANGE:
        warnings.warn(f"the cloud lies a median {distance:.2f} m from the camera at {np.round(camera, 3).tolist()}, farther "
                      f"than a tabletop view ({TABLETOP_RANGE:g} m): check its frame and --camera-position",
                      CloudWarning, stacklevel=3)
