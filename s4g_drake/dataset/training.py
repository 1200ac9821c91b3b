"""Training samples from a generated dataset: one labelled view per item.

Each item draws `n_points` points of one view: a `positive_fraction` (the
paper's 1/8) from points with a viable grasp, the rest from the others, with
replacement when a view has too few. Augmentation is a small rigid jitter — a
turn about the vertical and a shift — applied to the points and their grasp
labels alike. Points are returned in the world frame; the model wants them
centred on the cloud's mean (see s4g_drake.network.model), which
`centre_batch` does.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import Dataset

from s4g_drake.dataset.store import DatasetError, DatasetStore

POSITIVE_FRACTION = 1 / 8
JITTER_DEGREES = 5.0
JITTER_SHIFT = 0.01
VALIDATION_EVERY = 10


def split_scenes(root: Path) -> tuple[list[int], list[int]]:
    """Finished scene indices split into training and held-out validation (every 10th scene)."""
    indices = sorted(DatasetStore(root).finished())
    if not indices:
        raise DatasetError(f"{root} holds no finished scene")
    val = [i for i in indices if i % VALIDATION_EVERY == 0]
    return [i for i in indices if i % VALIDATION_EVERY != 0], val


class ViewSamples(Dataset):
    """(scene, view) items of a dataset folder, sampled and jittered as the module docstring says."""

    def __init__(self, root: Path, scenes: Sequence[int], n_points: int, *, augment: bool, seed: int = 0):
        self.root, self.n_points, self.augment, self.seed = Path(root), n_points, augment, seed
        params = DatasetStore(self.root).params()
        self.items = [(i, v) for i in scenes for v in range(params["views"])]
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """New draws and jitter each epoch, reproducible from the seed."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        scene, view = self.items[k]
        rng = np.random.default_rng([self.seed, self.epoch if self.augment else 0, k])
        path = self.root / "scenes" / f"scene_{scene:06d}" / f"view_{view}.npz"
        with np.load(path) as data:
            pick = self._draw(data["score_class"], rng)
            points, rotation, translation = data["points"][pick], data["rotation"][pick], data["translation"][pick]
            score_class = data["score_class"][pick]
        if self.augment:
            points, rotation, translation = _jitter(points, rotation, translation, rng)
        return {
            "points": torch.from_numpy(points.astype(np.float32)),
            "score_class": torch.from_numpy(score_class.astype(np.int64)),
            "rotation": torch.from_numpy(rotation.astype(np.float32)),
            "translation": torch.from_numpy(translation.astype(np.float32)),
        }

    def _draw(self, score_class: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        positive, negative = np.flatnonzero(score_class > 0), np.flatnonzero(score_class == 0)
        n_positive = min(int(round(POSITIVE_FRACTION * self.n_points)), self.n_points) if len(positive) else 0
        if not len(negative):
            n_positive = self.n_points
        parts = [rng.choice(positive, n_positive, replace=len(positive) < n_positive)] if n_positive else []
        n_negative = self.n_points - n_positive
        if n_negative:
            parts.append(rng.choice(negative, n_negative, replace=len(negative) < n_negative))
        return rng.permutation(np.concatenate(parts))


def _jitter(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray, rng: np.random.Generator):
    """Turn about the vertical through the cloud's mean and shift: the same rigid motion for points and labels."""
    J = Rotation.from_euler("z", rng.uniform(-JITTER_DEGREES, JITTER_DEGREES), degrees=True).as_matrix()
    centre = points.mean(axis=0)
    shift = rng.uniform(-JITTER_SHIFT, JITTER_SHIFT, 3)
    return (points - centre) @ J.T + centre + shift, J @ rotation, (translation - centre) @ J.T + centre + shift


def centre_batch(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Points minus each cloud's mean (B, N, 3), and the means (B, 1, 3) to add back."""
    mean = points.mean(dim=1, keepdim=True)
    return points - mean, mean


def card_hash(root: Path) -> str:
    """A short hash of the dataset card, stored in checkpoints."""
    card = Path(root) / "card.json"
    if not card.is_file():
        raise DatasetError(f"{root} has no card.json: finish `s4g-drake generate` first")
    return hashlib.sha256(json.dumps(json.loads(card.read_text()), sort_keys=True).encode()).hexdigest()[:16]
