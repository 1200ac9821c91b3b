"""GPD (ten Pas et al., 2017): Darboux candidates classified from projection images of the closing region.

**Images** (`grasp_images`), as GPD's `ImageStrategy` builds them. The cloud points inside a candidate's
closing region (x ∈ [0, finger length], |y| ≤ max opening/2, |z| ≤ half thickness, our grasp frame)
are scaled to the unit cube u ∈ [0, 1]³ and projected along each hand axis onto a size × size grid
(60 × 60, GPD's). Pixel row and column come from two unit coordinates, the depth from the third:

| projection | along | rows | columns | depth |
|---|---|---|---|---|
| 0 | z (thickness): the closing plane | u_x (approach) | u_y (closing) | u_z |
| 1 | x (approach) | u_z | u_y | u_x |
| 2 | y (closing) | u_z | u_x | u_y |

Per projection:

* normals (3 channels): the mean of |n_x|, |n_y|, |n_z| over the pixel's points, n the point's
  camera-facing PCA normal in the grasp frame. A pixel holds non-zero normals exactly when it holds
  points, so these channels carry the occupancy too (GPD has no separate occupancy channel in these
  two images);
* depth (1 channel): 1 − the mean depth coordinate over the pixel's points, 0 where there are none.

Each block (the 3 normal channels together, and each depth channel) is dilated by a 3 × 3 maximum,
min–max normalised to [0, 1] and quantised to uint8, as GPD's OpenCV code does.

* 3 channels (`channels=3`, GPD's `Image3ChannelsStrategy`): the normals of projection 0. Shape
  (N, 3, 60, 60).
* 12 channels (`channels=12`, `Image12ChannelsStrategy`): [normals, depth] of projections 0, 1, 2
  in that order, channels 4k … 4k + 2 the normals and 4k + 3 the depth of projection k. Shape
  (N, 12, 60, 60).

**Network** (`GPDNet`, GPD's LeNet): conv(20, 5×5) → max-pool 2 → conv(50, 5×5) → max-pool 2 →
fc(500) → ReLU → fc(2); input the uint8 images scaled to [0, 1].
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import maximum_filter
from torch import nn

from s4g_drake.grasping.baselines.darboux import ClassifierSpec, ClosingPoints, DarbouxGrasper, Featurize, closing_points
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.world.gripper import GRIPPER, GripperGeometry

IMAGE_SIZE = 60
CHANNELS = (3, 12)
PLANES = ((0, 1, 2), (2, 1, 0), (2, 0, 1))  # (row, column, depth) unit axes of projections 0, 1, 2
_CHUNK = 256


def grasp_images(points: ClosingPoints, channels: int, size: int = IMAGE_SIZE, gripper: GripperGeometry = GRIPPER) -> np.ndarray:
    """The (N, channels, size, size) uint8 images of the candidates' closing regions (module docstring)."""
    if channels not in CHANNELS:
        raise ValueError(f"GPD images have 3 or 12 channels, got {channels}")
    centre, half = gripper.closing_region()
    unit = np.clip((points.q - (centre - half)) / (2 * half), 0.0, 1.0)
    bounds = points.bounds()
    images = np.zeros((points.count, channels, size, size), np.uint8)
    for start in range(0, points.count, _CHUNK):
        stop = min(start + _CHUNK, points.count)
        rows = slice(bounds[start], bounds[stop])
        images[start:stop] = _images(points.grasp[rows] - start, unit[rows], np.abs(points.normals[rows]), stop - start, channels, size)
    return images


def _images(grasp: np.ndarray, unit: np.ndarray, normals: np.ndarray, n: int, channels: int, size: int) -> np.ndarray:
    """Images of n grasps from their points' unit coordinates and |normals|, as uint8."""
    cells = np.minimum((unit * size).astype(np.intp), size - 1)
    blocks = []
    for row, column, depth in PLANES[:1 if channels == 3 else 3]:
        flat = (grasp * size + cells[:, row]) * size + cells[:, column]
        count = np.bincount(flat, minlength=n * size * size)
        seen = np.maximum(count, 1)
        mean_normals = np.stack([np.bincount(flat, normals[:, j], n * size * size) / seen for j in range(3)])
        blocks.append(_finish(mean_normals.reshape(3, n, size, size).transpose(1, 0, 2, 3)))
        if channels == 12:
            height = np.where(count > 0, 1.0 - np.bincount(flat, unit[:, depth], n * size * size) / seen, 0.0)
            blocks.append(_finish(height.reshape(n, 1, size, size)))
    return np.concatenate(blocks, axis=1)


def _finish(block: np.ndarray) -> np.ndarray:
    """GPD's post-processing of an (n, c, size, size) block: 3 × 3 dilation, per-image min–max to [0, 1], uint8."""
    block = maximum_filter(block, size=(1, 1, 3, 3), mode="constant", cval=0.0)
    low = block.min(axis=(1, 2, 3), keepdims=True)
    span = block.max(axis=(1, 2, 3), keepdims=True) - low
    scaled = np.where(span > 0, (block - low) / np.where(span > 0, span, 1.0), 0.0)
    return np.rint(255 * scaled).astype(np.uint8)


def gpd_features(cloud: np.ndarray, normals: np.ndarray, poses: np.ndarray, *, channels: int, size: int) -> np.ndarray:
    """The images of candidate `poses` on a cloud with normals."""
    return grasp_images(closing_points(cloud, normals, poses), channels, size)


class GPDNet(nn.Module):
    """GPD's LeNet-like classifier: two logits (negative, positive) from uint8 images (B, C, S, S)."""

    def __init__(self, channels: int, size: int = IMAGE_SIZE):
        super().__init__()
        side = ((size - 4) // 2 - 4) // 2
        self.conv1 = nn.Conv2d(channels, 20, 5)
        self.conv2 = nn.Conv2d(20, 50, 5)
        self.fc1 = nn.Linear(50 * side * side, 500)
        self.fc2 = nn.Linear(500, 2)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = nn.functional.max_pool2d(self.conv1(images.float() / 255.0), 2)
        x = nn.functional.max_pool2d(self.conv2(x), 2)
        return self.fc2(torch.relu(self.fc1(x.flatten(1))))


def _network(settings: dict) -> GPDNet:
    return GPDNet(int(settings["channels"]), int(settings["size"]))


def _featurizer(settings: dict) -> Featurize:
    return partial(gpd_features, channels=int(settings["channels"]), size=int(settings["size"]))


def gpd_spec(channels: int) -> ClassifierSpec:
    """The classifier kind `gpd3` or `gpd12`."""
    if channels not in CHANNELS:
        raise DetectorError(f"GPD takes 3 or 12 image channels, got {channels}")
    return ClassifierSpec(f"gpd{channels}", {"channels": channels, "size": IMAGE_SIZE}, _network, _featurizer)


class GPDGrasper(DarbouxGrasper):
    """GPD with 3- or 12-channel images: `propose` ranks the Darboux candidates by the CNN's positive probability."""

    def __init__(self, checkpoint: Path, channels: int = 3, seed: int = 0, min_quality: float = 0.0):
        super().__init__(checkpoint, gpd_spec(channels), seed, min_quality)
