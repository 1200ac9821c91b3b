"""The single-view depth camera: Drake render cameras, the paper's depth noise, depth → cloud.

Depth noise (S4G, Sec. 4): the distance along each camera ray is scaled by
(1 + N(0, σ²)). Scaling the ray length scales the point, so the same factor
applies to the z-depth image; pixels without a return (0 or +inf) stay as they are.

Pixel convention: Drake's renderer samples pixel (u, v) through its centre,
image coordinates (u + ½, v + ½), and `depth_to_points` does the same (checked
against ray–plane intersections in tests/test_camera.py). Drake's
DepthImageToPointCloud back-projects through (u, v), so `cloud_camera_info`
shifts its principal point by −½ px to agree with the renderer.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    RenderCameraCore,
)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo

from s4g_drake.world.config import CameraConfig, CameraIntrinsics

RENDERER_NAME = "vtk"


def camera_info(intrinsics: CameraIntrinsics) -> CameraInfo:
    """Drake's CameraInfo for these intrinsics."""
    k = intrinsics
    return CameraInfo(width=k.width, height=k.height, focal_x=k.fx, focal_y=k.fy, center_x=k.cx, center_y=k.cy)


def cloud_camera_info(intrinsics: CameraIntrinsics) -> CameraInfo:
    """CameraInfo for DepthImageToPointCloud that matches the renderer's pixel centres."""
    k = intrinsics
    return CameraInfo(width=k.width, height=k.height, focal_x=k.fx, focal_y=k.fy, center_x=k.cx - 0.5, center_y=k.cy - 0.5)


def depth_camera(camera: CameraConfig) -> DepthRenderCamera:
    """A DepthRenderCamera whose body frame is its optical frame (X_BS = identity)."""
    near, far = camera.depth_range
    core = RenderCameraCore(RENDERER_NAME, camera_info(camera.intrinsics), ClippingRange(0.9 * near, 1.1 * far), RigidTransform())
    return DepthRenderCamera(core, DepthRange(near, far))


def color_camera(camera: CameraConfig) -> ColorRenderCamera:
    """The matching colour camera, used for the label image and for looking at scenes."""
    return ColorRenderCamera(depth_camera(camera).core(), False)


def apply_depth_noise(depth: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """D̃ = (1 + N(0, σ²)) · D on every valid pixel; σ = 0 returns an identical copy.

    Every pixel has its own draw, taken whether or not it sees anything, so the noise on the clutter does
    not depend on what else the camera sees (one draw per valid pixel in raster order would let the
    drop-off bin's size change the clutter's noise, and Table 1 with it)."""
    if sigma < 0:
        raise ValueError(f"depth noise sigma must be >= 0, got {sigma}")
    noisy = np.array(depth, dtype=np.float32, copy=True)
    if sigma == 0:
        return noisy
    valid = np.isfinite(noisy) & (noisy > 0)
    draws = rng.standard_normal(noisy.shape)
    noisy[valid] *= (1.0 + sigma * draws[valid]).astype(np.float32)
    return noisy


def depth_to_points(depth: np.ndarray, intrinsics: CameraIntrinsics, X_WC: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a z-depth image to world points.

    Returns the (N, 3) points of the valid pixels (finite, > 0) and their flat
    pixel indices into the image, so per-pixel labels can follow the points.
    """
    depth = np.asarray(depth, dtype=np.float64).reshape(intrinsics.height, intrinsics.width)
    flat = depth.ravel()
    index = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    v, u = np.divmod(index, intrinsics.width)
    z = flat[index]
    x = (u + 0.5 - intrinsics.cx) * z / intrinsics.fx
    y = (v + 0.5 - intrinsics.cy) * z / intrinsics.fy
    points_c = np.column_stack([x, y, z])
    return X_WC.multiply(points_c.T).T, index
