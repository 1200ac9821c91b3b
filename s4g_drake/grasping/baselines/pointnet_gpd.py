"""PointNetGPD (Liang et al., 2019): Darboux candidates classified from the points in the closing region.

**Input** (`point_sets`): the cloud points inside a candidate's closing region, in the grasp frame
(x approach, y closing, z thickness), minus the closing region's centre (finger length/2, 0, 0) and
divided by half the finger length, so x lies in [−1, 1], y in [−0.76, 0.76] and z in [−0.27, 0.27]
for the default gripper. Each set is resampled to `points` points: a random order of its points,
repeated cyclically when it holds fewer; an empty region gives zeros. Shape (N, points, 3), float32.
The draw is seeded, so equal candidates give equal sets. PointNetGPD takes 750 points of its denser
clouds; on our 5 mm grid a closing region holds about 60 points and rarely more than 200, so 256 keeps
nearly every one, and repeats, which the max-pool ignores, would only triple the cost.

**Network** (`PointNetGPDNet`): a shared MLP 64-128-1024 (1 × 1 convolutions, batch norm, ReLU) over
the points, max-pooling over them, then fc 512-256 (batch norm, ReLU, dropout 0.3 before the last
layer) and fc 2.
"""

from __future__ import annotations

from functools import partial
from itertools import pairwise
from pathlib import Path

import numpy as np
import torch
from torch import nn

from s4g_drake.grasping.baselines.darboux import ClassifierSpec, ClosingPoints, DarbouxGrasper, Featurize, closing_points
from s4g_drake.world.gripper import GRIPPER, GripperGeometry

POINTS = 256
_SEED = 0


def point_sets(points: ClosingPoints, n: int = POINTS, seed: int = _SEED, gripper: GripperGeometry = GRIPPER) -> np.ndarray:
    """The (N, n, 3) float32 normalised point sets of the candidates (module docstring)."""
    if len(points.grasp) == 0:
        return np.zeros((points.count, n, 3), np.float32)
    centre, _ = gripper.closing_region()
    order = np.lexsort((np.random.default_rng(seed).random(len(points.grasp)), points.grasp))
    scaled = ((points.q - centre) / (gripper.finger_length / 2))[order]
    bounds = points.bounds()
    counts = np.diff(bounds)
    rows = bounds[:-1, None] + np.arange(n)[None, :] % np.maximum(counts, 1)[:, None]
    sets = scaled[np.minimum(rows, len(scaled) - 1)]
    sets[counts == 0] = 0.0
    return sets.astype(np.float32)


def pointnet_features(cloud: np.ndarray, normals: np.ndarray, poses: np.ndarray, *, points: int) -> np.ndarray:
    """The point sets of candidate `poses` on a cloud (the normals only locate the points)."""
    return point_sets(closing_points(cloud, normals, poses), points)


class PointNetGPDNet(nn.Module):
    """PointNet classifier: two logits (negative, positive) from point sets (B, n, 3)."""

    def __init__(self) -> None:
        super().__init__()
        self.shared = nn.Sequential(*_layers(nn.Conv1d, nn.BatchNorm1d, (3, 64, 128, 1024), kernel_size=1))
        self.head = nn.Sequential(*_layers(nn.Linear, nn.BatchNorm1d, (1024, 512, 256)), nn.Dropout(0.3), nn.Linear(256, 2))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.head(self.shared(points.transpose(1, 2)).max(dim=2).values)


def _layers(layer: type, norm: type, widths: tuple[int, ...], **kwargs) -> list[nn.Module]:
    """layer → batch norm → ReLU for each consecutive pair of widths."""
    modules: list[nn.Module] = []
    for a, b in pairwise(widths):
        modules += [layer(a, b, **kwargs), norm(b), nn.ReLU()]
    return modules


def _network(settings: dict) -> PointNetGPDNet:
    return PointNetGPDNet()


def _featurizer(settings: dict) -> Featurize:
    return partial(pointnet_features, points=int(settings["points"]))


POINTNET_SPEC = ClassifierSpec("pointnet", {"points": POINTS}, _network, _featurizer)


class PointNetGPDGrasper(DarbouxGrasper):
    """PointNetGPD: `propose` ranks the Darboux candidates by the PointNet's positive probability."""

    def __init__(self, checkpoint: Path, seed: int = 0, min_quality: float = 0.0):
        super().__init__(checkpoint, POINTNET_SPEC, seed, min_quality)
