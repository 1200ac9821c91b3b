"""`s4g-drake generate`: labelled scenes in parallel worker processes, resumable, atomic per scene.

Ctrl-C reaches the workers too (one process group), but only the parent acts on it: it cancels the queued
scenes, stops the workers (their unfinished scenes are discarded) and says how to resume. A worker that dies
(killed, out of memory) stops the run the same way, with a GenerationError.

On Ray (`generate --executor ray`) the scenes are tasks instead (`scene_files`), whose files this process
writes into the dataset; a scene whose worker died twice is named in the card and the error, and the
other scenes go on.

Each scene's manifest entry records the code that made it (`code_version`). One commit's code remakes its
scenes byte for byte from the seed, but another commit's may label a few differently (the contact model's
rounding at a finger's boundary), so a resumed run whose folder holds scenes of other code warns and names
them (`other_code`).
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import multiprocessing
import resource
import signal
import subprocess
import tempfile
import threading
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from s4g_drake import REPO_ROOT, __version__
from s4g_drake.contact import complete_scene_judge
from s4g_drake.contact.labels import APPROACH_RULES, N_CLASSES, analyse_scene, associate, class_thresholds, object_grasps
from s4g_drake.dataset.store import DatasetError, DatasetStore, write_json_atomic
from s4g_drake.executors import ExecutorSpec, Failure, Work, open_executor
from s4g_drake.world.cloud_ops import VOXEL, crop, voxel_indices, workspace_box
from s4g_drake.world.config import TABLE_TOP_Z, WorkcellConfig, config_as_dict
from s4g_drake.world.objects import default_library, load_object_folder
from s4g_drake.world.objects.library import family_split
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_cloud import COMPLETE_SPACING, sample_complete_cloud
from s4g_drake.world.scenes import scene_seed, synthesize_scene, validate_request
from s4g_drake.world.station import render_view
from s4g_drake.world.workcell import look_at

CARD_NAME = "card.json"
PR_SET_PDEATHSIG = 1
ATTEMPTS = 3


class GenerationError(RuntimeError):
    """A run stopped by a worker process that died; its finished scenes are kept."""


@dataclass(frozen=True)
class GenerationParams:
    """Everything that decides a dataset's content; a resumed run must match it (except `scenes`)."""

    seed: int
    views: int = 4
    noise_sigma: float = 0.003
    objects: str = "default"
    min_objects: int = 1
    max_objects: int = 15
    view_jitter: float = 0.05
    thresholds: tuple[float, ...] = ()
    approach_rule: str = "best"

    def as_dict(self) -> dict:
        """JSON-ready fields. `approach_rule` came later: left out at its default, so datasets made before
        it still match their params.json when resumed."""
        fields = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}
        if fields["approach_rule"] == "best":
            del fields["approach_rule"]
        return fields


def load_objects(objects: str) -> list[ObjectModel]:
    """A dataset's object set: "default", the default library's trained families (the held-out ones are never
    in training data), or a folder of the user's objects."""
    return family_split(default_library(), "trained") if objects == "default" else load_object_folder(Path(objects))


def view_poses(config: WorkcellConfig, views: int, jitter: float, rng: np.random.Generator) -> list[np.ndarray]:
    """The head camera, then views whose position and target are jittered around it."""
    position, target = np.asarray(config.camera.position), np.asarray(config.camera.target)
    poses = [look_at(position, target)]
    for _ in range(views - 1):
        poses.append(look_at(position + rng.uniform(-jitter, jitter, 3), target + rng.uniform(-jitter, jitter, 3) * 0.6))
    return poses


class SceneMaker:
    """Builds one labelled scene; one per worker process (library and caches loaded once). Each scene's entry
    records `code`, the generating process's `code_version()`: a Ray worker need not see the repository."""

    def __init__(self, params: GenerationParams, config: WorkcellConfig, code: str):
        self.params, self.config, self.code = params, config, code
        self.library = load_objects(params.objects)
        self.caches = {o.name: object_grasps(o) for o in self.library}
        self.thresholds = np.asarray(params.thresholds)

    def write(self, index: int, folder: Path) -> dict:
        """Scene `index`, re-drawn from the next seed if a draw fails, so one bad draw never stalls a run."""
        errors = []
        for attempt in range(ATTEMPTS):
            try:
                return {**self._write(scene_seed(self.params.seed, index, attempt), folder), "attempt": attempt, "errors": errors,
                        "code_version": self.code}
            except (RuntimeError, ValueError, IndexError) as error:
                errors.append(f"{type(error).__name__}: {error}")
                for child in folder.iterdir():
                    child.unlink()
        raise RuntimeError(f"scene {index} failed {ATTEMPTS} draws: {errors}")

    def _write(self, seed: int, folder: Path) -> dict:
        """Synthesise, label and write the scene of `seed` into `folder`; returns its manifest summary."""
        p, config = self.params, self.config
        clock = _Clock()
        rng = np.random.default_rng(seed)
        n_objects = int(rng.integers(p.min_objects, p.max_objects + 1))
        scene = synthesize_scene(self.library, n_objects, seed, config, noise_sigma=p.noise_sigma)
        cloud = sample_complete_cloud(scene.objects, scene.poses, config, rng, spacing=COMPLETE_SPACING)
        clock.lap("synthesis")
        caches = [self.caches[o.name] for o in scene.objects]
        clock.lap("cache_lookup")
        grasps = analyse_scene(scene.poses, caches, complete_scene_judge(cloud.points, cloud.normals, cloud.ids), ground_z=TABLE_TOP_Z)
        clock.lap("scene_analysis")
        np.savez_compressed(
            folder / "scene.npz", object_poses=scene.poses, complete_points=cloud.points, complete_normals=cloud.normals,
            complete_ids=cloud.ids, grasp_poses=grasps.grasps.poses.astype(np.float32),
            grasp_scores=grasps.grasps.scores.astype(np.float32), grasp_widths=grasps.grasps.widths.astype(np.float32),
            grasp_owner=grasps.owner.astype(np.int16),
        )
        histogram = np.zeros(N_CLASSES, int)
        lo, hi = workspace_box(config.bin)
        for v, X_WC in enumerate(view_poses(config, p.views, p.view_jitter, rng)):
            view = render_view(scene.station, scene.context, config.camera, X_WC, rng)
            clock.lap("rendering")
            keep = crop(view.points, lo, hi)
            keep = keep[voxel_indices(view.points[keep], VOXEL)]
            camera = np.asarray(view.X_WC)[:3, 3] if p.approach_rule == "view" else None
            labels = associate(view.points[keep], view.ids[keep], grasps, self.thresholds, camera=camera)
            histogram += np.bincount(labels.score_class, minlength=N_CLASSES)
            np.savez_compressed(
                folder / f"view_{v}.npz", points=view.points[keep], ids=view.ids[keep].astype(np.int16),
                score=labels.score.astype(np.float32), score_class=labels.score_class,
                rotation=labels.rotation.astype(np.float32), translation=labels.translation.astype(np.float32),
                width=labels.width.astype(np.float32), camera_pose=view.X_WC,
            )
            clock.lap("association")
        meta = {
            "seed": seed, "density": scene.density, "object_names": [o.name for o in scene.objects],
            "object_families": [o.family for o in scene.objects], "views": p.views,
            "intrinsics": dataclasses.asdict(config.camera.intrinsics), "settle_report": dataclasses.asdict(scene.report),
        }
        (folder / "scene.json").write_text(json.dumps(meta, indent=1))
        clock.lap("writing")
        return {"objects": len(scene.objects), "density": scene.density, "grasps": len(grasps.grasps),
                "class_histogram": histogram.tolist(), "seconds": clock.laps,
                "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


class _Clock:
    """Accumulates wall time per named phase."""

    def __init__(self):
        self.laps: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.laps[name] = self.laps.get(name, 0.0) + now - self._last
        self._last = now


_MAKER: SceneMaker | None = None


def _init_worker(params: GenerationParams, config: WorkcellConfig, code: str) -> None:
    global _MAKER
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C for the whole run
    tqdm.set_lock(threading.RLock())  # tqdm's default is a named semaphore, which a killed worker would leak
    _MAKER = SceneMaker(params, config, code)


def _die_with_parent() -> None:
    """On Linux, have the kernel kill this worker when the generating process dies.

    Without it, killing only the parent leaves workers that finish their
    scene and write it beside the next run's workers.
    """
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return


def _work(store_root: str, index: int) -> dict:
    assert _MAKER is not None
    return DatasetStore(Path(store_root)).write_scene(index, lambda folder: _MAKER.write(index, folder))


def code_version() -> str:
    """Package version and git commit (with '+dirty' when the tree has changes)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT, capture_output=True, text=True).stdout.strip()
        return f"{__version__}+{commit}{'.dirty' if dirty else ''}"
    except (OSError, subprocess.CalledProcessError):
        return __version__


class MixedCodeWarning(UserWarning):
    """A dataset folder holds scenes made by other code than the running one."""


def other_code(done: dict[int, dict], current: str) -> str:
    """What made the finished scenes `done` (index → manifest entry) other than the `current` code, as one
    sentence naming them ("" when none did); scenes from before the manifest recorded it are by "code unrecorded"."""
    makers: dict[str, list[int]] = {}
    for index, entry in sorted(done.items()):
        makers.setdefault(entry.get("code_version", "code unrecorded"), []).append(index)
    others = [f"{_ranges(indices)} by {code}" for code, indices in makers.items() if code != current]
    if not others:
        return ""
    return (f"scenes {'; '.join(others)}, and this run is {current}: other code may label a few scenes differently, "
            "so the set's card can differ from one made by one commit (models/datasets/README.md)")


def _ranges(indices: list[int]) -> str:
    """Sorted indices as runs: [0, 1, 2, 7] → "0-2, 7"."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs)


def prepare(out: Path, seed: int, views: int, noise_sigma: float, objects: str, config: WorkcellConfig,
            approach_rule: str = "best") -> tuple[DatasetStore, GenerationParams]:
    """Validate the request, build the object caches, and open (or check) the dataset folder.

    `approach_rule` picks each point's label among its grasps (s4g_drake.contact.labels): "best" scored, or
    "view", the near-best one approaching along the camera ray.
    """
    if approach_rule not in APPROACH_RULES:
        raise DatasetError(f"--approach-rule must be one of {', '.join(APPROACH_RULES)}, got {approach_rule!r}")
    if views < 1:
        raise DatasetError(f"--views must be >= 1, got {views}")
    if noise_sigma < 0:
        raise DatasetError(f"--noise-sigma must be >= 0, got {noise_sigma}")
    store = DatasetStore(out)
    store.check()
    library = load_objects(objects)
    validate_request(library, 1, config)
    caches = [object_grasps(o) for o in tqdm(library, desc="object grasp caches", leave=False)]
    thresholds = tuple(float(t) for t in class_thresholds(caches))
    params = GenerationParams(seed=seed, views=views, noise_sigma=noise_sigma, objects=objects, thresholds=thresholds,
                              approach_rule=approach_rule)
    store.open({**params.as_dict(), "workcell": config_as_dict(config)})
    return store, params


def generate(store: DatasetStore, params: GenerationParams, config: WorkcellConfig, scenes: int, workers: int,
             executor: ExecutorSpec = ExecutorSpec()) -> dict:
    """Make scenes 0..scenes-1 that are not finished yet, `workers` at a time; returns the card.

    On the serial executor the workers are spawned processes that re-import the calling script, so call
    this from under `if __name__ == "__main__":`; on Ray they are tasks (`executor`, its own workers).
    """
    if scenes < 1:
        raise DatasetError(f"--scenes must be >= 1, got {scenes}")
    if workers < 1:
        raise DatasetError(f"--workers must be >= 1, got {workers}")
    done, code = store.finished(), code_version()
    mixed = other_code(done, code)
    if mixed:
        warnings.warn(MixedCodeWarning(f"{store.root}: {mixed}"), stacklevel=2)
    todo = [i for i in range(scenes) if i not in done]
    bar = tqdm(total=scenes, initial=scenes - len(todo), desc="scenes", unit="scene", smoothing=0.1)
    if executor.kind != "serial":
        return _generate_on(executor, store, params, config, code, todo, scenes, bar)
    others = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
                               initargs=(params, config, code))
    try:  # no `except ... as`: a caught exception bound in this frame would keep the pool's queues alive to the exit
        _make_scenes(pool, store, todo, workers, bar)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_stop(pool, others, store, scenes)) from None
    except BrokenProcessPool:
        raise GenerationError(f"a worker process died while making a scene; {_stop(pool, others, store, scenes)}") from None
    finally:
        bar.close()
    pool.shutdown()
    return write_card(store)


def _make_scenes(pool: ProcessPoolExecutor, store: DatasetStore, todo: list[int], workers: int, bar: tqdm) -> None:
    """Scenes `todo` on the pool, 2 × `workers` submitted at a time."""
    pending = {pool.submit(_work, str(store.root), i) for i in todo[: 2 * workers]}
    queue = iter(todo[2 * workers :])
    while pending:
        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in finished:
            future.result()
            bar.update(1)
            nxt = next(queue, None)
            if nxt is not None:
                pending.add(pool.submit(_work, str(store.root), nxt))


def _stop(pool: ProcessPoolExecutor, others: set, store: DatasetStore, scenes: int) -> str:
    """Cancel the queued scenes and stop the pool's workers (the child processes not in `others`) now; returns
    how far the run got and how to resume it."""
    workers = [p for p in multiprocessing.active_children() if p not in others]
    for process in workers:
        process.terminate()
    for process in workers:
        process.join()
    pool.shutdown(cancel_futures=True)  # returns at once: the pool's manager sees its workers gone
    return _how_far(store, scenes)


def _how_far(store: DatasetStore, scenes: int) -> str:
    """How many scenes are finished, and how to make the rest."""
    return f"{len(store.finished())} of {scenes} scenes are finished in {store.root}; run the same command again to resume"


def scene_files(index: int, params: GenerationParams, config: WorkcellConfig, code: str) -> tuple[dict, dict[str, bytes]]:
    """Scene `index` made in a temporary folder (its entry recording `code`): its summary and its files'
    bytes, for the generating process to write (a Ray worker need not see the dataset's folder)."""
    with tempfile.TemporaryDirectory() as tmp:
        summary = SceneMaker(params, config, code).write(index, Path(tmp))
        return summary, {path.name: path.read_bytes() for path in Path(tmp).iterdir()}


def _generate_on(executor: ExecutorSpec, store: DatasetStore, params: GenerationParams, config: WorkcellConfig, code: str,
                 todo: list[int], scenes: int, bar: tqdm) -> dict:
    """Scenes `todo` as tasks on `executor`, each written here as it arrives; returns the card."""

    def keep(index: int, result: tuple[dict, dict[str, bytes]]) -> None:
        summary, files = result
        store.write_scene(index, lambda folder: _unpack(folder, files, summary))
        bar.update(1)

    try:
        with open_executor(executor) as run:
            failures = run.map(Work(scene_files, (params, config, code)), todo, keep)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_how_far(store, scenes)) from None
    finally:
        bar.close()
    card = write_card(store, failures)
    if failures:
        died = "; ".join(f"scene {f.key}: {f.error}" for f in failures)
        raise GenerationError(f"{len(failures)} scene(s) died on every try ({died}); {_how_far(store, scenes)}")
    return card


def _unpack(folder: Path, files: dict[str, bytes], summary: dict) -> dict:
    """Write a task's scene files into `folder`; returns its summary (DatasetStore.write_scene's entry)."""
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return summary


def label_coverage(root: Path, entries: dict[int, dict]) -> dict:
    """How many of the scenes' objects own at least one viable grasp (`grasp_owner` of each scene.npz)."""
    labelled = 0
    for entry in entries.values():
        with np.load(root / entry["folder"] / "scene.npz") as scene:
            labelled += len(np.unique(scene["grasp_owner"]))
    objects = sum(e["objects"] for e in entries.values())
    return {"objects": objects, "with_labels": labelled, "fraction": labelled / objects if objects else 0.0}


def write_card(store: DatasetStore, failures: Sequence[Failure] = ()) -> dict:
    """The dataset card: counts, class histogram, label coverage, thresholds and parameters, and the scenes
    whose worker died on every try (`failures`; a rerun makes them). It describes the data alone, not the
    code that wrote it, so a set regenerated from its seed at a later commit has the same card and hash."""
    entries = store.finished()
    histogram = np.sum([e["class_histogram"] for e in entries.values()], axis=0).tolist() if entries else []
    densities: dict[str, int] = {}
    for e in entries.values():
        densities[e["density"]] = densities.get(e["density"], 0) + 1
    params = store.params()
    card = {
        "scenes": len(entries),
        "views_per_scene": params["views"],
        "viewed_points": int(sum(histogram)) if histogram else 0,
        "class_histogram": histogram,
        "thresholds": params["thresholds"],
        "densities": densities,
        "grasps_per_scene": float(np.mean([e["grasps"] for e in entries.values()])) if entries else 0.0,
        "label_coverage": label_coverage(store.root, entries),
        "parameters": params,
        "failed_scenes": [{"scene": f.key, "error": f.error} for f in failures],
    }
    write_json_atomic(store.root / CARD_NAME, card)
    return card
