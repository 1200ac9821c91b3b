"""Hand-made clouds of boxes in the default bin, for the push, segmentation and selection tests."""

import numpy as np

from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.gripper import GRIPPER

BIN = WorkcellConfig().bin
FLOOR = BIN.floor_z
WALL_Y = BIN.center_xy[1] - BIN.inner_size[1] / 2  # the -y wall's inner face
CENTRE_X = BIN.center_xy[0]


def box_surface(lo: np.ndarray, hi: np.ndarray, step: float = 0.005) -> np.ndarray:
    """Points on the top and side faces of the box [lo, hi] (no bottom: it rests on the floor)."""
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_face = (np.isclose(grid, lo).any(axis=1) & ~np.isclose(grid[:, 2], lo[2])) | np.isclose(grid, hi).any(axis=1)
    return grid[on_face]


def box_at(y_face: float, depth: float = 0.038, length: float = 0.12, height: float = 0.066, x: float = CENTRE_X) -> np.ndarray:
    """A box lying along x, its -y face at `y_face`."""
    return box_surface(np.array([x - length / 2, y_face, FLOOR]), np.array([x + length / 2, y_face + depth, FLOOR + height]))


def floor() -> np.ndarray:
    """The bin floor's points on a 5 mm grid, about its middle."""
    g = np.arange(-0.19, 0.19, 0.005)
    xy = np.stack(np.meshgrid(g + CENTRE_X, g[np.abs(g) < 0.14] + BIN.center_xy[1], indexing="ij"), axis=-1).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), FLOOR)])


def top_down(xyz: np.ndarray) -> np.ndarray:
    """A hand pointing down, closing along y, its closing region centred on `xyz`."""
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
    pose[:3, 3] = np.asarray(xyz) + [0.0, 0.0, GRIPPER.finger_length / 2]  # closing region centred on xyz
    return pose
