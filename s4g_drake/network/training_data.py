"""Training samples from a generated dataset: one labelled view per item.

Each item draws `n_points` points of one view: a `positive_fraction` (the
paper's 1/8) from points with a viable grasp, the rest from the others, with
replacement when a view has too few. Augmentation is a small rigid jitter — a
turn about the vertical and a shift — applied to the points and their grasp
labels alike. With `targets` K > 1 each point's labels are its target set
(s4g_drake.dataset.targets): rotation (N, K, 3, 3), translation (N, K, 3) and
target_mask (N, K), padded with copies of the stored label. Points are returned in the world frame; the model wants them
centred on the cloud's mean, which `network.model.centre_batch` does. `WithNeighbourhoods` adds each
item's network neighbourhoods, so DataLoader workers search them while the training step runs.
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

from s4g_drake.contact.labels import object_grasps
from s4g_drake.dataset.generate import load_objects
from s4g_drake.dataset.store import DatasetError, DatasetStore
from s4g_drake.dataset.targets import SceneTargets, label_indices, point_targets, scene_targets
from s4g_drake.network.config import NetworkConfig
from s4g_drake.network.model import centre_batch
from s4g_drake.network.neighbourhoods import find_neighbourhoods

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

    def __init__(self, root: Path, scenes: Sequence[int], n_points: int, *, augment: bool, seed: int = 0, targets: int = 1):
        if targets < 1:
            raise DatasetError(f"targets must be >= 1, got {targets}")
        self.root, self.n_points, self.augment, self.seed, self.targets = Path(root), n_points, augment, seed, targets
        params = DatasetStore(self.root).params()
        self.items = [(i, v) for i in scenes for v in range(params["views"])]
        self.epoch = 0
        self._objects = params["objects"]
        self._library: dict | None = None
        self._scenes: dict[int, SceneTargets] = {}

    def has_widths(self) -> bool:
        """Whether the views carry per-point width labels (datasets made before labels carried widths do not)."""
        if not self.items:
            return False
        scene, view = self.items[0]
        with np.load(self.root / "scenes" / f"scene_{scene:06d}" / f"view_{view}.npz") as data:
            return "width" in data.files

    def set_epoch(self, epoch: int) -> None:
        """New draws and jitter each epoch, reproducible from the seed."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        scene, view = self.items[k]
        rng = np.random.default_rng([self.seed, self.epoch if self.augment else 0, k])
        path = self.root / "scenes" / f"scene_{scene:06d}" / f"view_{view}.npz"
        item = {}
        with np.load(path) as data:
            pick = self._draw(data["score_class"], rng)
            points, rotation, translation = data["points"][pick], data["rotation"][pick], data["translation"][pick]
            score_class, ids = data["score_class"][pick], data["ids"][pick]
            if "width" in data:
                item["width"] = data["width"][pick].astype(np.float32)
        if self.targets > 1:
            rotation, translation, item["target_mask"] = self._target_sets(scene, points, ids, rotation, translation, score_class)
        if self.augment:
            points, rotation, translation = _jitter(points, rotation, translation, rng)
        return {
            "points": torch.from_numpy(points.astype(np.float32)),
            "score_class": torch.from_numpy(score_class.astype(np.int64)),
            "rotation": torch.from_numpy(rotation.astype(np.float32)),
            "translation": torch.from_numpy(translation.astype(np.float32)),
            **{name: torch.from_numpy(value) for name, value in item.items()},
        }

    def _target_sets(self, scene: int, points, ids, rotation, translation, score_class):
        """(N, K, 3, 3) rotations, (N, K, 3) translations and the (N, K) mask of the points' target sets."""
        targets = self._scene_targets(scene)
        best = label_indices(targets.poses, rotation, translation, score_class)
        index = point_targets(points, ids, best, targets, self.targets)
        alternative = index >= 0
        alternative[:, 0] = False  # column 0 is the stored label itself (or a negative's unused one)
        rotations = np.repeat(rotation[:, None], self.targets, axis=1)
        translations = np.repeat(translation[:, None], self.targets, axis=1)
        rotations[alternative] = targets.poses[index[alternative], :3, :3]
        translations[alternative] = targets.poses[index[alternative], :3, 3]
        mask = alternative
        mask[:, 0] = True
        return rotations, translations, mask

    def _scene_targets(self, scene: int) -> SceneTargets:
        """The scene's viable grasps with their contacts, recovered once per scene."""
        if scene not in self._scenes:
            folder = self.root / "scenes" / f"scene_{scene:06d}"
            if self._library is None:
                self._library = {o.name: o for o in load_objects(self._objects)}
            names = json.loads((folder / "scene.json").read_text())["object_names"]
            missing = [n for n in names if n not in self._library]
            if missing:
                raise DatasetError(f"{folder}: objects {missing} are not in the dataset's object set {self._objects!r}")
            with np.load(folder / "scene.npz") as data:
                self._scenes[scene] = scene_targets(data["object_poses"], [object_grasps(self._library[n]) for n in names],
                                                    data["grasp_poses"], data["grasp_scores"], data["grasp_owner"], str(folder))
        return self._scenes[scene]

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


class WithNeighbourhoods(Dataset):
    """ViewSamples' items with the neighbourhoods (s4g_drake.network.neighbourhoods) of their centred cloud
    under "neighbourhoods": where a DataLoader worker makes the items, the search leaves the training step.

    The cloud is centred by `centre_batch` as the step centres the batch, so the step's network sees
    the points the neighbourhoods were searched on, bit for bit.
    """

    def __init__(self, samples: ViewSamples, config: NetworkConfig):
        self.samples, self.config = samples, config

    def set_epoch(self, epoch: int) -> None:
        self.samples.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, k: int) -> dict:
        item = self.samples[k]
        centred, _ = centre_batch(item["points"][None])
        return {**item, "neighbourhoods": find_neighbourhoods(centred, self.config).map(lambda t: t[0])}


def _jitter(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray, rng: np.random.Generator):
    """Turn about the vertical through the cloud's mean and shift: the same rigid motion for points and labels."""
    J = Rotation.from_euler("z", rng.uniform(-JITTER_DEGREES, JITTER_DEGREES), degrees=True).as_matrix()
    centre = points.mean(axis=0)
    shift = rng.uniform(-JITTER_SHIFT, JITTER_SHIFT, 3)
    return (points - centre) @ J.T + centre + shift, J @ rotation, (translation - centre) @ J.T + centre + shift


def card_hash(root: Path) -> str:
    """A short hash of the dataset card, stored in checkpoints."""
    card = Path(root) / "card.json"
    if not card.is_file():
        raise DatasetError(f"{root} has no card.json: finish `s4g-drake generate` first")
    return hashlib.sha256(json.dumps(json.loads(card.read_text()), sort_keys=True).encode()).hexdigest()[:16]
