"""Grasp-quality evaluation on held-out scenes: the paper's Table 1 protocol.

Each held-out scene is generated like the training data (1–15 objects dropped and settled) from seeds
disjoint from the training set's, and viewed by the head camera at every requested noise level. Each
method proposes grasps on the viewed cloud; its executable set (`selection.SelectionPolicy.executable`:
its own ranking, the collision filter on the observed cloud and the known bin and table, the policy's
other tests, and NMS), at most TOP_K grasps, is judged by the contact model against the complete scene:

* antipodal: the contact model's s_a (cos·cos at the two fingers), 0 when the grasp collides or its
  closing region spans anything but exactly one object (the reference evaluation's rule);
* collision-free: no complete-scene point inside a finger or the palm;
* antipodal without the collision mask (`antipodal_unmasked_mean`): s_a when the closing region holds
  exactly one object, colliding or not. This is the figure the paper's Table 1 can have reported: its
  S4G row pairs an antipodal score of 0.7364 with 47.02 % collision-free grasps, which a mean that
  counts colliding grasps as 0 cannot reach (it would be at most 0.4702).

Two sets are judged per scene. The executable set above is the policy's first non-empty tier (in the
friction cone and in view, when any grasp is), so its mean is taken over a method's few best where the
cone leaves few. The full top-10 (`top10` in a cell) is the paper's count: the policy's tiers one after
another (`executable(tiered=True)`, the set the clearing draws from), up to TOP_K grasps. Each cell
gives the grasps judged per scene beside its means, over all scenes and over the scenes of at least
CROWDED objects (`grasps_per_scene`, `grasps_per_crowded_scene`).

A scene where a method returns no grasp counts as no grasp (it adds nothing to the means but is
reported); a method that raises on a scene is recorded as a failure for that scene.

Both means pool grasps, and grasps in one scene are not independent: 20 scenes leave the antipodal
mean uncertain by about ±0.1 (docs/benchmarks.md, "Grasp quality: Table 1"). So each cell also gives a 95 % interval
from a bootstrap over its scenes (`antipodal_ci95`, `collision_free_ci95`): scenes, not grasps, are
resampled, with a fixed seed so a report is reproducible.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.judge import Judgement, judge_grasps, scene_judge
from s4g_drake.grasping.proposer import Proposer
from s4g_drake.grasping.selection import SelectionPolicy
from s4g_drake.world.camera import apply_depth_noise, depth_to_points
from s4g_drake.world.cloud_ops import workspace_box
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_cloud import sample_workcell_cloud
from s4g_drake.world.scenes import DENSITIES, scene_seed, synthesize_scene
from s4g_drake.world.station import render_view
from s4g_drake.world.workcell import camera_pose

TOP_K = 10
CROWDED = 5
BOOTSTRAP_RESAMPLES = 2000
MIN_OBJECTS, MAX_OBJECTS = 1, 15


class EvaluationError(ValueError):
    """A request the evaluation cannot run (seeds, methods, sizes)."""


@dataclass(frozen=True, eq=False)
class HeldOutScene:
    """One evaluation scene: the viewed cloud per noise level and the complete-scene judge."""

    seed: int
    density: str
    n_objects: int
    clouds: dict[float, np.ndarray]
    camera_position: np.ndarray
    judge: GraspEvaluator


def check_seed(seed: int, training_seeds: Sequence[int | None]) -> None:
    """Refuse a base seed that generated training data: its scenes would not be held out."""
    if seed in {int(s) for s in training_seeds if s is not None}:
        raise EvaluationError(f"--seed {seed} generated the training data; pick a seed the model never saw")


def make_scene(index: int, seed: int, library: Sequence[ObjectModel], config: WorkcellConfig, sigmas: Sequence[float]) -> HeldOutScene:
    """Held-out scene `index` of base seed `seed`, viewed by the head camera at each noise level."""
    draw = scene_seed(seed, index)
    rng = np.random.default_rng(draw)
    n_objects = int(rng.integers(MIN_OBJECTS, MAX_OBJECTS + 1))
    scene = synthesize_scene(library, n_objects, draw, config, noise_sigma=0.0)
    judge = scene_judge(scene.objects, scene.poses, config, rng)
    X_WC = camera_pose(config.camera)
    view = render_view(scene.station, scene.context, config.camera, X_WC, rng)
    clouds = {float(s): depth_to_points(apply_depth_noise(view.depth, s, rng), config.camera.intrinsics, X_WC)[0] for s in sigmas}
    return HeldOutScene(draw, scene.density, len(scene.objects), clouds, X_WC.translation(), judge)


@dataclass
class _Tally:
    """Accumulated figures of one (method, noise level, density) cell."""

    antipodal: list[float]
    collision_free: list[bool]
    unmasked: list[float]
    times_ms: list[float]
    per_scene: list[tuple[int, float, int, int]] = field(default_factory=list)  # (grasps, Σ antipodal, collision-free, objects)
    scenes: int = 0
    empty: int = 0
    failures: int = 0
    top10: _Tally | None = None

    @classmethod
    def cell(cls) -> _Tally:
        """An empty cell with its full top-10's figures beside it."""
        return cls([], [], [], [], top10=cls([], [], [], []))

    def add(self, judgement: Judgement, time_ms: float, n_objects: int, top10: Judgement | None = None) -> None:
        if top10 is not None and self.top10 is not None:
            self.top10.add(top10, time_ms, n_objects)
        self.scenes += 1
        self.empty += len(judgement.antipodal) == 0
        self.antipodal += judgement.antipodal.tolist()
        self.collision_free += judgement.collision_free.tolist()
        self.unmasked += judgement.unmasked.tolist()
        self.times_ms.append(time_ms)
        self.per_scene.append((len(judgement.antipodal), float(judgement.antipodal.sum()), int(judgement.collision_free.sum()),
                               n_objects))

    def merge(self, other: _Tally) -> None:
        """Append `other`'s scenes, as if they had been added after this cell's."""
        if self.top10 is not None and other.top10 is not None:
            self.top10.merge(other.top10)
        self.antipodal += other.antipodal
        self.collision_free += other.collision_free
        self.unmasked += other.unmasked
        self.times_ms += other.times_ms
        self.per_scene += other.per_scene
        self.scenes += other.scenes
        self.empty += other.empty
        self.failures += other.failures

    def summary(self) -> dict:
        counts, antipodal, free, objects = (np.array(column, float) for column in zip(*self.per_scene)) if self.per_scene else [np.zeros(0)] * 4
        crowded = counts[objects >= CROWDED]
        figures = {
            "antipodal_mean": float(np.mean(self.antipodal)) if self.antipodal else 0.0,
            "collision_free_rate": float(np.mean(self.collision_free)) if self.collision_free else 0.0,
            "antipodal_unmasked_mean": float(np.mean(self.unmasked)) if self.unmasked else 0.0,
            "scenes": self.scenes, "grasps": len(self.antipodal), "scenes_without_grasps": self.empty,
            "failures": self.failures, "time_ms": float(np.median(self.times_ms)) if self.times_ms else 0.0,
            "antipodal_ci95": scene_bootstrap_ci(antipodal, counts), "collision_free_ci95": scene_bootstrap_ci(free, counts),
            "grasps_per_scene": float(counts.mean()) if len(counts) else 0.0,
            "crowded_scenes": len(crowded), "grasps_per_crowded_scene": float(crowded.mean()) if len(crowded) else None,
        }
        return figures | ({"top10": self.top10.summary()} if self.top10 is not None and self.top10.per_scene else {})


def scene_bootstrap_ci(sums: np.ndarray, counts: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = 0) -> list[float] | None:
    """95 % interval of the pooled mean Σ sums / Σ counts over scenes, by resampling the scenes.

    `sums` and `counts` are per scene (a scene's total and its number of grasps). None without a grasp.
    """
    sums, counts = np.asarray(sums, float), np.asarray(counts, float)
    if counts.sum() == 0:
        return None
    draws = np.random.default_rng(seed).integers(0, len(counts), size=(resamples, len(counts)))
    totals = counts[draws].sum(axis=1)
    means = sums[draws].sum(axis=1)[totals > 0] / totals[totals > 0]
    return [float(q) for q in np.percentile(means, [2.5, 97.5])]


def run_method(proposer: Proposer, scene: HeldOutScene, sigma: float, workspace, environment: np.ndarray | None,
               policy: SelectionPolicy) -> tuple[Judgement, Judgement, float]:
    """One method on one scene at one noise level: its judged executable set under `policy` (the first
    non-empty tier), its judged full top-10 (the policy's tiers in order) and the wall time (ms) of the
    proposal and the selection."""
    start = time.perf_counter()
    grasps, cloud = proposer.propose(scene.clouds[sigma], scene.camera_position, workspace)
    found = policy.executable(grasps, cloud, proposer.min_quality, TOP_K, scene.camera_position, environment=environment,
                              tiered=True)
    elapsed = 1000 * (time.perf_counter() - start)
    return judge_grasps(scene.judge, found.first_tier), judge_grasps(scene.judge, found.grasps[:TOP_K]), elapsed


def evaluate(methods: dict[str, Proposer], scenes: Iterator[HeldOutScene], sigmas: Sequence[float], config: WorkcellConfig,
             **options) -> dict:
    """Per method and noise level: overall and per-density figures (see the module docstring); `options`
    are `tally`'s."""
    return summarise(tally(methods, scenes, sigmas, config, **options), methods, sigmas)


def tally(
    methods: dict[str, Proposer],
    scenes: Iterator[HeldOutScene],
    sigmas: Sequence[float],
    config: WorkcellConfig,
    on_error: Callable[[str, int, Exception], None] = lambda *_: None,
    policy: SelectionPolicy = SelectionPolicy(),
) -> dict[tuple[str, float, str], _Tally]:
    """The figures of each (method, noise level, density) cell over `scenes`, for `summarise`, each
    method's grasps selected under `policy` (with its workcell filter, the known bin and table are the
    environment; the paper's Algorithm 1 checks the observed cloud only). Runs over consecutive parts of
    the scenes, their cells merged in scene order (`merge_cells`), give this run's."""
    workspace = workspace_box(config.bin)
    environment = sample_workcell_cloud(config).points if policy.workcell_filter else None
    cells: dict[tuple[str, float, str], _Tally] = {}
    for scene in scenes:
        for name, proposer in methods.items():
            for sigma in sigmas:
                for density in ("all", scene.density):
                    cells.setdefault((name, sigma, density), _Tally.cell())
                try:
                    judgement, top10, elapsed = run_method(proposer, scene, sigma, workspace, environment, policy)
                except (ValueError, RuntimeError) as error:
                    on_error(name, scene.seed, error)
                    for density in ("all", scene.density):
                        cells[(name, sigma, density)].failures += 1
                    continue
                for density in ("all", scene.density):
                    cells[(name, sigma, density)].add(judgement, elapsed, scene.n_objects, top10)
    return cells


def merge_cells(cells: dict[tuple[str, float, str], _Tally], later: dict[tuple[str, float, str], _Tally]) -> None:
    """Add the cells of `later` scenes to `cells`."""
    for key, cell in later.items():
        cells.setdefault(key, _Tally.cell()).merge(cell)


def summarise(cells: dict[tuple[str, float, str], _Tally], methods: Sequence[str], sigmas: Sequence[float]) -> dict:
    """The report of `tally`'s cells: per method and noise level, the overall figures and those per density."""
    report: dict = {}
    for name in methods:
        for sigma in sigmas:
            cell = cells.get((name, sigma, "all"), _Tally.cell())
            entry = cell.summary() | {"antipodal_values": [round(v, 4) for v in cell.antipodal]}
            entry["by_density"] = {d: cells[(name, sigma, d)].summary() for d in DENSITIES if (name, sigma, d) in cells}
            report.setdefault(name, {})[f"{sigma:g}"] = entry
    return report
