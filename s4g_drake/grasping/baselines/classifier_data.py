"""Training data and training of the GPD and PointNetGPD classifiers on an `s4g-drake generate` dataset.

**Examples.** On every view of a scene (the dataset's cloud: workspace crop, 5 mm grid; the camera at
the view's `camera_pose`) the Darboux candidates (`DarbouxSampler`) at `samples_per_view` random
points are labelled against the scene's complete cloud by the contact model: positive iff the robust
score `complete_scene_judge(complete_points, complete_normals, complete_ids).evaluate_robust(poses).score`
is > 0, the rule of S4G's own labels (`labels.analyse_scene`; s > 0 already needs the closing region
to hold one object alone). Each scene keeps at most `max_positives` positives and `max_negatives`
negatives, drawn at random: a few hundred candidates per scene (the paper drew until it had 300
collision-free ones) give a few thousand examples from ~100 scenes. The draws are seeded by the
dataset's seed, scene and view, so every kind and training seed shares the same candidates.

**Cache.** Under `<out's folder>/darboux_examples/<key>/`, the key hashing the dataset card, the
sampler and the extraction settings: `scene_NNNNNN.npz` (the kept candidates: poses, view, label,
score) and `scene_NNNNNN.<kind>-<input hash>.npz` (their features), each written atomically. A rerun,
or another kind, reuses them.

**Training.** Adam on the cross-entropy of balanced batches (half positives, half negatives, drawn
afresh each epoch: the minority class is repeated, the majority subsampled; an epoch has as many
examples as the training set). After every epoch: accuracy on the held-out split (`split_scenes`,
every 10th scene), then an atomic save of the checkpoint (`ClassifierCheckpoint`: weights, kind, input
and sampler settings, data card hash, data seed, epoch, metrics, code version) and of the training
state (`<out>.state.pt`) that `resume=True` continues from. `scenes` limits the training split to its
first N scenes and the validation split to its first ⌈N/9⌉, the split's own 9 : 1 ratio.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from s4g_drake.contact import complete_scene_judge
from s4g_drake.dataset.generate import code_version
from s4g_drake.dataset.store import DatasetError, DatasetStore, scene_name
from s4g_drake.grasping.baselines.darboux import ClassifierCheckpoint, ClassifierSpec, DarbouxSampler, Featurize
from s4g_drake.grasping.baselines.gpd import gpd_spec
from s4g_drake.grasping.baselines.pointnet_gpd import POINTNET_SPEC
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.network.train import state_path
from s4g_drake.network.training_data import VALIDATION_EVERY, card_hash, split_scenes
from s4g_drake.outputs import write_atomic

SPECS = {"gpd3": gpd_spec(3), "gpd12": gpd_spec(12), "pointnet": POINTNET_SPEC}
CACHE_DIR = "darboux_examples"


@dataclass(frozen=True)
class ExtractionSettings:
    """How many candidates a scene gives: sample points per view, and the positives and negatives kept."""

    samples_per_view: int = 100
    max_positives: int = 40
    max_negatives: int = 40


@dataclass(frozen=True, eq=False)
class SceneCandidates:
    """Kept candidates of one scene, ordered by view: poses (M, 4, 4), view (M,), label (M,), robust score (M,)."""

    poses: np.ndarray
    view: np.ndarray
    label: np.ndarray
    score: np.ndarray

    def __getitem__(self, index) -> SceneCandidates:
        return SceneCandidates(*(getattr(self, f.name)[index] for f in fields(self)))

    @classmethod
    def concatenate(cls, parts: list[SceneCandidates]) -> SceneCandidates:
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


@dataclass(frozen=True, eq=False)
class Examples:
    """Classifier inputs (M, ...) and their labels (M,) bool."""

    features: np.ndarray
    labels: np.ndarray

    @classmethod
    def concatenate(cls, parts: list[Examples]) -> Examples:
        return cls(np.concatenate([p.features for p in parts]), np.concatenate([p.labels for p in parts]))


def view_cloud(root: Path, index: int, view: int) -> tuple[np.ndarray, np.ndarray]:
    """A view's points (M, 3) and its camera position (3,)."""
    with np.load(Path(root) / "scenes" / scene_name(index) / f"view_{view}.npz") as data:
        return data["points"].astype(np.float64), data["camera_pose"][:3, 3].astype(np.float64)


def label_scene(root: Path, index: int, views: int, sampler: DarbouxSampler, settings: ExtractionSettings, seed: int) -> SceneCandidates:
    """Candidates on every view of scene `index`, labelled against its complete cloud, then the kept subset."""
    with np.load(Path(root) / "scenes" / scene_name(index) / "scene.npz") as scene:
        judge = complete_scene_judge(scene["complete_points"], scene["complete_normals"], scene["complete_ids"])
    parts = []
    for view in range(views):
        cloud, camera = view_cloud(root, index, view)
        found = sampler.candidates(cloud, sampler.normals(cloud, camera), np.random.default_rng([seed, index, view]), settings.samples_per_view)
        score = judge.evaluate_robust(found.poses).score if len(found) else np.zeros(0)
        parts.append(SceneCandidates(found.poses, np.full(len(found), view), score > 0, score))
    labelled = SceneCandidates.concatenate(parts)
    rng = np.random.default_rng([seed, index])
    keep = [_draw(np.flatnonzero(labelled.label == flag), cap, rng) for flag, cap in ((True, settings.max_positives), (False, settings.max_negatives))]
    return labelled[np.sort(np.concatenate(keep))]


def _draw(indices: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    return rng.choice(indices, cap, replace=False) if len(indices) > cap else indices


def scene_features(root: Path, index: int, candidates: SceneCandidates, views: int, sampler: DarbouxSampler, featurize: Featurize) -> np.ndarray:
    """The classifier inputs of a scene's kept candidates, view by view (their order)."""
    parts = []
    for view in range(views):
        cloud, camera = view_cloud(root, index, view)
        parts.append(featurize(cloud, sampler.normals(cloud, camera), candidates.poses[candidates.view == view]))
    return np.concatenate(parts)


class ExampleCache:
    """Per-scene candidates and features of one dataset, sampler and extraction setting, on disk (module docstring)."""

    def __init__(self, folder: Path, data: Path, sampler: DarbouxSampler, settings: ExtractionSettings):
        params = DatasetStore(data).params()
        self.data, self.sampler, self.settings = Path(data), sampler, settings
        self.views, self.seed = int(params["views"]), int(params["seed"])
        key = {"card": card_hash(data), "sampler": sampler.settings(), "extraction": asdict(settings)}
        self.folder = Path(folder) / _digest(key)

    def candidates(self, index: int) -> SceneCandidates:
        path = self.folder / f"{scene_name(index)}.npz"
        if path.is_file():
            with np.load(path) as stored:
                return SceneCandidates(*(stored[f.name] for f in fields(SceneCandidates)))
        found = label_scene(self.data, index, self.views, self.sampler, self.settings, self.seed)
        _savez_atomic(path, {f.name: getattr(found, f.name) for f in fields(SceneCandidates)})
        return found

    def examples(self, spec: ClassifierSpec, index: int) -> Examples:
        path = self.folder / f"{scene_name(index)}.{spec.kind}-{_digest(spec.input)}.npz"
        if path.is_file():
            with np.load(path) as stored:
                return Examples(stored["features"], stored["labels"])
        found = self.candidates(index)
        features = scene_features(self.data, index, found, self.views, self.sampler, spec.featurizer(spec.input))
        _savez_atomic(path, {"features": features, "labels": found.label})
        return Examples(features, found.label)

    def gather(self, spec: ClassifierSpec, scenes: list[int], desc: str) -> Examples:
        return Examples.concatenate([self.examples(spec, i) for i in tqdm(scenes, desc=desc, leave=False)])


def _digest(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:12]


def _savez_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _save_atomic(path: Path, payload: dict) -> None:
    write_atomic(path, lambda tmp: torch.save(payload, tmp))


def balanced_batches(labels: np.ndarray, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One epoch of index batches, each half positives and half negatives (module docstring)."""
    positive, negative = np.flatnonzero(labels), np.flatnonzero(~labels)
    if not len(positive) or not len(negative):
        raise DatasetError(f"the training scenes gave {len(positive)} positive and {len(negative)} negative examples; "
                           "both are needed: use more scenes")
    batches = max(1, len(labels) // batch_size)
    half = batch_size // 2
    draws = [rng.choice(pool, batches * size, replace=len(pool) < batches * size)
             for pool, size in ((positive, half), (negative, batch_size - half))]
    return [rng.permutation(np.concatenate(pair)) for pair in zip(*(np.split(d, batches) for d in draws))]


def train_split(data: Path, scenes: int | None) -> tuple[list[int], list[int]]:
    """Training and validation scene indices, the first `scenes` and ⌈scenes/9⌉ of each split when limited."""
    train, val = split_scenes(data)
    if scenes is None:
        return train, val
    return train[:scenes], val[:math.ceil(scenes / (VALIDATION_EVERY - 1))]


def train_classifier(
    kind: str,
    data_dir: Path,
    out: Path,
    epochs: int = 10,
    seed: int = 0,
    *,
    scenes: int | None = None,
    batch_size: int = 64,
    lr: float = 1e-3,
    resume: bool = False,
    threads: int = 1,
    settings: ExtractionSettings | None = None,
    sampler: DarbouxSampler | None = None,
) -> dict:
    """Train (or resume) the `kind` classifier to `epochs`; returns the last epoch's metrics.

    `settings` and `sampler` default to ExtractionSettings() and DarbouxSampler().
    """
    if kind not in SPECS:
        raise DetectorError(f"unknown classifier kind {kind!r}; choose from {', '.join(SPECS)}")
    if epochs < 1 or batch_size < 2 or (scenes is not None and scenes < 1):
        raise DatasetError("need epochs >= 1, batch_size >= 2 and scenes >= 1")
    spec, data_dir, out = SPECS[kind], Path(data_dir), Path(out)
    settings, sampler = settings or ExtractionSettings(), sampler or DarbouxSampler()
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    train_scenes, val_scenes = train_split(data_dir, scenes)
    meta = ClassifierCheckpoint(kind, {}, spec.input, sampler.settings(), DatasetStore(data_dir).params()["seed"], card_hash(data_dir))
    model = spec.network(spec.input)
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    start, metrics = _resume(out, meta, model, optimiser) if resume else (0, {})
    cache = ExampleCache(out.parent / CACHE_DIR, data_dir, sampler, settings)
    training, held_out = cache.gather(spec, train_scenes, "training scenes"), cache.gather(spec, val_scenes, "validation scenes")
    for epoch in range(start, epochs):
        batches = balanced_batches(training.labels, batch_size, np.random.default_rng([seed, epoch]))
        metrics = {**_train_epoch(model, optimiser, training, batches), **validate(model, held_out),
                   "train/examples": len(training.labels), "train/positives": int(training.labels.sum())}
        record = {"epoch": epoch + 1, "metrics": metrics}
        _save_atomic(out, replace(meta, model=half_weights(model)).payload(**record, code_version=code_version()))
        _save_atomic(state_path(out), {"kind": kind, "card_hash": meta.card_hash, "sampler": meta.sampler, "model": model.state_dict(),
                                       "optimiser": optimiser.state_dict(), "torch_rng": torch.get_rng_state(), **record})
    return metrics


def half_weights(model: torch.nn.Module) -> dict:
    """The model's weights in float16, for the checkpoint: half the size (the GPD CNN's 14.5 MB become 7.3 MB,
    small enough to ship) and loaded back into float32 layers by `load_state_dict`; `.state.pt` keeps float32."""
    return {name: value.half() if value.is_floating_point() else value for name, value in model.state_dict().items()}


def _resume(out: Path, meta: ClassifierCheckpoint, model: torch.nn.Module, optimiser: torch.optim.Optimizer) -> tuple[int, dict]:
    """Load `<out>.state.pt` into the model and optimiser; (0, {}) when there is none."""
    path = state_path(out)
    if not path.is_file():
        return 0, {}
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state.get("kind") != meta.kind:
        raise DetectorError(f"{path} is the state of a {state.get('kind')!r} classifier, not {meta.kind!r}")
    if state.get("card_hash") != meta.card_hash or state.get("sampler") != meta.sampler:
        raise DatasetError(f"{path} was trained on another dataset or sampler; use another --out")
    model.load_state_dict(state["model"])
    optimiser.load_state_dict(state["optimiser"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["epoch"]), dict(state["metrics"])


def _train_epoch(model: torch.nn.Module, optimiser: torch.optim.Optimizer, training: Examples, batches: list[np.ndarray]) -> dict:
    model.train()
    loss_sum = correct = seen = 0.0
    for batch in batches:
        logits = model(torch.from_numpy(training.features[batch]))
        target = torch.from_numpy(training.labels[batch].astype(np.int64))
        loss = torch.nn.functional.cross_entropy(logits, target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        loss_sum += loss.item() * len(batch)
        correct += (logits.argmax(dim=1) == target).sum().item()
        seen += len(batch)
    return {"train/loss": loss_sum / seen, "train/accuracy": correct / seen}


@torch.no_grad()
def validate(model: torch.nn.Module, held_out: Examples, batch_size: int = 256) -> dict:
    """Accuracy, and recall of each class, on the held-out examples (NaN where there are none)."""
    model.eval()
    predicted = np.concatenate([model(torch.from_numpy(held_out.features[s:s + batch_size])).argmax(dim=1).numpy()
                                for s in range(0, len(held_out.labels), batch_size)] or [np.zeros(0, int)]).astype(bool)
    labels = held_out.labels

    def rate(mask: np.ndarray) -> float:
        return float((predicted[mask] == labels[mask]).mean()) if mask.any() else float("nan")

    return {"val/accuracy": rate(np.ones(len(labels), bool)), "val/positive_recall": rate(labels), "val/negative_recall": rate(~labels),
            "val/examples": len(labels), "val/positives": int(labels.sum())}
