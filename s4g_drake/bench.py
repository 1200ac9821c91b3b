"""Benchmarks: `python -m s4g_drake.bench scene|generate|detect|clear|train|pieces`.

Prints wall times; record them in docs/benchmarks.md with the machine and
date. Run pinned to one core for the issue's goal: `taskset -c 0 python -m
s4g_drake.bench scene`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import multiprocessing
import os
import platform
import resource
import statistics
import tempfile
import time
import warnings
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus
from torch.utils.data import DataLoader, RandomSampler

from s4g_drake.clearing.trials import TrialOptions, run_trials
from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.labels import build_object_grasps, class_thresholds, object_grasps
from s4g_drake.contact.visibility import OcclusionTest
from s4g_drake.dataset.generate import GenerationParams, generate, prepare
from s4g_drake.dataset.store import DatasetStore
from s4g_drake.grasping import selection as selection_module
from s4g_drake.grasping.detector import S4GDetector
from s4g_drake.grasping.selection import SelectionPolicy, repair
from s4g_drake.network.config import load_network_config
from s4g_drake.network.model import S4GNet
from s4g_drake.network.precision import PRECISIONS
from s4g_drake.network.train import keep_freed_memory, train_step
from s4g_drake.network.training_data import ViewSamples, WithNeighbourhoods, split_scenes
from s4g_drake.systems.perception import Proposal
from s4g_drake.systems.selector import GraspSelector
from s4g_drake.world.cloud_ops import workspace_box
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import ObjectModel, ObjectPiecesWarning, decompose, default_library, load_object_folder
from s4g_drake.world.objects.decomposition import DEFAULT_MAX_PIECES, DEFAULT_VOLUME_BUDGET
from s4g_drake.world.objects.library import FAMILY_SPLITS, family_split
from s4g_drake.world.scene_cloud import sample_complete_cloud, sample_workcell_cloud
from s4g_drake.world.scenes import SettledScene, synthesize_scene
from s4g_drake.world.sleeping import SleepPolicy
from s4g_drake.world.station import capture_view


REST_SECONDS = 2.0  # simulated seconds of a settled scene at rest, whose contact is most of a clearing attempt's time


def machine_description() -> str:
    """CPU model, core count and Python, for the benchmark record."""
    model = platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")]
        model = names[0] if names else model
    return f"{model}, {os.cpu_count()} cores visible, {len(os.sched_getaffinity(0))} used; Python {platform.python_version()}"


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - start


def render_frame_seconds(scene, frames: int) -> float:
    """Median time to re-render the camera's depth (the state is touched so the cache misses)."""
    plant = scene.station.plant
    plant_context = plant.GetMyContextFromRoot(scene.context)
    port = scene.station.diagram.GetOutputPort("depth_image")
    times = []
    for _ in range(frames):
        plant.SetPositions(plant_context, plant.GetPositions(plant_context))
        times.append(_timed(port.Eval, scene.context)[1])
    return statistics.median(times)


def bench_scene(seeds: int, n_objects: int, frames: int) -> list[str]:
    """Median synthesis (drop + settle), capture and complete-cloud times over `seeds` scenes."""
    config = load_workcell_config()
    library = default_library()
    _, cold = _timed(lambda: capture_view(*_settled(library, n_objects, 10_000, config), config.camera.intrinsics))
    rows = {"settle": [], "capture": [], "complete_cloud": [], "total": [], "frame": [], "sim_time": []}
    for seed in range(seeds):
        scene, settle = _timed(synthesize_scene, library, n_objects, seed, config)
        _, capture = _timed(capture_view, scene.station, scene.context, config.camera.intrinsics)
        _, cloud = _timed(sample_complete_cloud, scene.objects, scene.poses, config, np.random.default_rng(seed))
        rows["settle"].append(settle)
        rows["capture"].append(capture)
        rows["complete_cloud"].append(cloud)
        rows["total"].append(settle + capture + cloud)
        rows["frame"].append(render_frame_seconds(scene, frames))
        rows["sim_time"].append(scene.report.sim_time)
    med = {k: statistics.median(v) for k, v in rows.items()}
    return [
        f"machine: {machine_description()}",
        f"scene: {n_objects} objects, {seeds} seeds, medians (first scene of the process, cold: {cold:.2f} s, excluded)",
        f"  total (settle + render + complete cloud): {med['total']:.2f} s wall  (max {max(rows['total']):.2f} s)",
        f"  drop and settle: {med['settle']:.2f} s wall for {med['sim_time']:.2f} s simulated",
        f"  capture (render depth+label, noise, back-project): {1000 * med['capture']:.0f} ms",
        f"  complete cloud sampling: {1000 * med['complete_cloud']:.0f} ms",
        f"  depth frame render: {1000 * med['frame']:.1f} ms per frame ({frames} frames per scene)",
    ]


def bench_generate(scenes: int, workers: int, views: int) -> list[str]:
    """Scenes per hour for 10-object scenes, the time split per scene, peak memory, and cache build time."""
    config = load_workcell_config()
    library = default_library()
    caches = [object_grasps(o) for o in library]
    params = GenerationParams(seed=123, views=views, min_objects=10, max_objects=10, thresholds=tuple(class_thresholds(caches)))
    with tempfile.TemporaryDirectory() as folder:
        store = DatasetStore(Path(folder) / "bench")
        store.open(params.as_dict())
        _, wall = _timed(generate, store, params, config, scenes, workers)
        entries = list(store.finished().values())
    phases = {k: statistics.mean(e["seconds"][k] for e in entries) for k in entries[0]["seconds"]}
    rss = max(e["peak_rss_mb"] for e in entries)
    builds = {o.family: _timed(build_object_grasps, o)[1] for o in library if o.name in ("box_000", "mug_000", "bowl_000")}
    return [
        f"machine: {machine_description()}",
        f"generate: {scenes} scenes of 10 objects, {views} views, {workers} workers: {wall:.0f} s wall -> {3600 * scenes / wall:.0f} scenes/hour",
        "  per scene (mean, one worker): " + ", ".join(f"{k} {v:.2f} s" for k, v in phases.items()),
        f"  peak memory per worker: {rss:.0f} MB",
        "  object cache build: " + ", ".join(f"{k} {v:.1f} s" for k, v in builds.items()),
    ]


DETECT_VARIANTS = {"without the alignment": SelectionPolicy(align=False),
                   "without the cone filter": SelectionPolicy(cone_filter=False, align=False),
                   "without the visibility preference": SelectionPolicy(seen_preference=False)}


def bench_detect(runs: int, configs: list[str], precisions: list[str] = ("fp32", "bf16")) -> list[str]:
    """Detection latency from a raw viewed cloud to the chosen grasp, as the clearing selects it: p50 and p90
    of `runs` after a warm-up run (which also groups the workcell's voxels, once), by stage, and the
    selection by part (`SelectionClock`).

    The selection is the clearing's GraspSelector (`clearing.clearing_selector`) without the arm's approach
    limit, which would leave a dozen of the random network's grasps: the default `SelectionPolicy` with the
    workcell (bin and table) as the known environment, all tiers, and the draw. The weights are random
    (latency does not depend on them) and min_quality is 0, so Algorithm 1 works through all CANDIDATES and,
    no random-weight grasp being in the friction cone, the alignment always runs: the slowest case. Also
    timed, on the same proposal: the selection without the alignment, the cone filter or the visibility
    preference; `detect()` with the detector's own selection (no environment); the repair fallback.
    """
    config = load_workcell_config()
    scene = synthesize_scene(default_library(), 10, 7, config)
    view = capture_view(scene.station, scene.context, config.camera.intrinsics)
    camera, environment = np.asarray(config.camera.position, float), sample_workcell_cloud(config).points
    lines = [f"machine: {machine_description()}", f"detect: raw cloud of {len(view.points)} points, 10-object scene, {runs} runs, "
             "cloud to chosen grasp as the clearing selects it (default SelectionPolicy, workcell environment)"]
    for name, precision in ((n, p) for n in configs for p in precisions):
        detector = _random_detector(name, precision)
        lines += _detect_lines(name, detector, view.points, camera, workspace_box(config.bin), environment, runs)
    lines.append(f"  peak memory of the process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return lines


def _detect_lines(name: str, detector: S4GDetector, points: np.ndarray, camera: np.ndarray, workspace,
                  environment: np.ndarray, runs: int) -> list[str]:
    """The lines of `bench_detect` for the detector of network config `name`."""
    rows, clock = [], SelectionClock()
    selector = GraspSelector(0.0, environment=environment)
    for run in range(runs + 1):
        start = time.perf_counter()
        grasps, cloud = detector.propose(points, camera, workspace)
        with clock.timing() as parts:
            _, seconds = _timed(selector.select, Proposal(run + 1, grasps, cloud, viewpoint=camera))
        rows.append((detector.timing.preprocessing, detector.timing.forward, 1000 * seconds, 1000 * (time.perf_counter() - start)))
        if run > 0:
            clock.record(parts, 1000 * seconds)
    pre, fwd, select, total = (statistics.median(column) for column in zip(*rows[1:]))
    p90 = {k: np.percentile([row[k] for row in rows[1:]], 90) for k in (2, 3)}
    proposal = Proposal(1, grasps, cloud, viewpoint=camera)
    variants = {label: _median_ms(lambda: GraspSelector(0.0, environment=environment, policy=policy).select(proposal), runs)
                for label, policy in DETECT_VARIANTS.items()}
    own = _median_ms(lambda: detector.detect(points, camera, workspace), runs)
    fix = _median_ms(lambda: repair(grasps, cloud, camera, environment), 5)
    return [f"  {name} ({detector.model.config.num_points} points, {detector.precision}): total {total:.0f} ms p50, "
            f"{p90[3]:.0f} ms p90 = preprocessing {pre:.0f} + forward {fwd:.0f} + selection {select:.0f} ms ({p90[2]:.0f} ms p90)",
            "    selection by part (median): " + ", ".join(f"{part} {ms:.0f} ms" for part, ms in clock.medians().items()),
            "    selection " + ", ".join(f"{label} {ms:.0f} ms" for label, ms in variants.items())
            + f"; detect() with the detector's own selection {own:.0f} ms in all; repair fallback {fix:.0f} ms"]
def _random_detector(name: str, precision: str) -> S4GDetector:
    """A detector of network config `name` with random weights (seed 0) and min_quality 0."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "random.pt"
        net_config = load_network_config(name)
        torch.manual_seed(0)
        torch.save({"model": S4GNet(net_config).state_dict(), "network_config": dataclasses.asdict(net_config), "thresholds": [4.0]}, path)
        return S4GDetector.from_checkpoint(path, min_quality=0.0, precision=precision)


def _median_ms(fn: Callable[[], object], runs: int) -> float:
    """Median wall time (ms) of `runs` calls of `fn`."""
    return statistics.median(1000 * _timed(fn)[1] for _ in range(runs))


class SelectionClock:
    """Wall ms per part of Algorithm 1's selection, from wrappers put around the contact-model tests it runs
    while `timing` is open: the cone normals (PCA), the contact model's voxel grid and trees, the candidates'
    tests (collision, friction cone, clearance, centring), the occlusion test, and the alignment's turned
    candidates (with its palm-core test); "other" is the rest of the selection (NMS, tiers, the draw)."""

    TARGETS = (("normals", selection_module, "estimate_normals"), ("contact model", GraspEvaluator, "__init__"),
               ("candidates' tests", GraspEvaluator, "evaluate"), ("occlusion", OcclusionTest, "passes"),
               ("alignment's turns", GraspEvaluator, "evaluate_moves"), ("alignment's turns", GraspEvaluator, "holds_point"))

    def __init__(self) -> None:
        self.runs: dict[str, list[float]] = defaultdict(list)

    @contextlib.contextmanager
    def timing(self):
        """A context that yields {part: ms} of the calls inside it."""
        parts = {part: 0.0 for part, _, _ in self.TARGETS}
        originals = [getattr(owner, attribute) for _, owner, attribute in self.TARGETS]
        for (part, owner, attribute), original in zip(self.TARGETS, originals):
            setattr(owner, attribute, _accumulating(original, parts, part))
        try:
            yield parts
        finally:
            for (_, owner, attribute), original in zip(self.TARGETS, originals):
                setattr(owner, attribute, original)

    def record(self, parts: dict[str, float], selection_ms: float) -> None:
        """Keep one selection's parts, and what `selection_ms` leaves as "other"."""
        for part, ms in (parts | {"other": selection_ms - sum(parts.values())}).items():
            self.runs[part].append(ms)

    def medians(self) -> dict[str, float]:
        return {part: statistics.median(values) for part, values in self.runs.items()}


def _accumulating(fn: Callable, parts: dict[str, float], part: str) -> Callable:
    """`fn`, adding its wall ms to parts[part] at each call."""
    @functools.wraps(fn)
    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            parts[part] += 1000 * (time.perf_counter() - start)
    return timed


class PhaseClock:
    """Simulated and wall seconds per planner phase (`PlannerState.mode`), from a monitor on each round's
    simulator (`run_trials(observe=...)`); the monitor runs after every step, so its cost is in the wall time."""

    def __init__(self) -> None:
        self.sim: dict[str, float] = {}
        self.wall: dict[str, float] = {}

    def __call__(self, cell, simulator) -> None:
        planner_context = cell.planner.GetMyContextFromRoot(simulator.get_context())
        last = [None, simulator.get_context().get_time(), time.perf_counter()]

        def monitor(root):
            mode, now, wall = cell.planner.planner_state(planner_context).mode, root.get_time(), time.perf_counter()
            if last[0] is not None:
                self.sim[last[0]] = self.sim.get(last[0], 0.0) + now - last[1]
                self.wall[last[0]] = self.wall.get(last[0], 0.0) + wall - last[2]
            last[:] = mode, now, wall
            return EventStatus.Succeeded()

        simulator.set_monitor(monitor)

    def lines(self, executed: int) -> list[str]:
        """One line per phase: simulated and wall seconds per executed attempt, and the real-time factor."""
        n = max(executed, 1)
        return [f"  {mode:8s} sim {self.sim[mode] / n:5.2f} s, wall {self.wall[mode] / n:6.2f} s per executed attempt, "
                f"real-time factor {self.sim[mode] / max(self.wall[mode], 1e-9):.2f}" for mode in self.sim]


def bench_clear(method: str, objects: int, attempts: int, seed: int, families: str = "all", sleep: bool = True) -> list[str]:
    """One bin-clearing round: wall time, real-time factor, the median executed attempt's wall time by part,
    and each planner phase's simulated and wall time (the detect phase's wall time is the detection's).
    `sleep`: resting objects sleep (s4g_drake.world.sleeping), as in `clear`; False simulates them all.

    Medians are over the attempts that executed a grasp; an unreachable or empty detection costs only its
    perception, selection and IK time, which the second line gives for every attempt.
    """
    config, clock = load_workcell_config(), PhaseClock()
    with tempfile.TemporaryDirectory() as folder:
        report = run_trials(TrialOptions(1, objects, attempts, seed, method, sleep=SleepPolicy() if sleep else None), family_split(default_library(), families), config,
                            Path(folder) / "trial.json", progress=False, observe=clock)
    row, log = report["per_round"][0], report["attempt_log"]
    executed = [a for a in log if a["grasp_pose"]]
    return [
        f"machine: {machine_description()}",
        f"clear: {method}, {objects} objects, up to {attempts} attempts, seed {seed}: {row['wall_time_s']:.0f} s wall for "
        f"{row['attempts']} attempts ({row['successes']} successes, {len(executed)} executed), {row['sim_time_s']:.0f} s simulated, "
        f"real-time factor {row['real_time_factor']:.2f}",
        f"  every attempt (median): perception {(_median(log, 'processing_ms') + _median(log, 'inference_ms')) / 1000:.2f} s "
        f"+ selection {_median(log, 'selection_ms') / 1000:.2f} s + IK {_median(log, 'planning_ms') / 1000:.2f} s",
        f"  executed attempt (median): wall {_median(executed, 'wall_s'):.1f} s, of which simulation "
        f"{_median([{'sim': a['wall_s'] - a['total_ms'] / 1000} for a in executed], 'sim'):.1f} s, simulated "
        f"{_median([{'sim': a['sim_end'] - a['sim_start']} for a in executed], 'sim'):.1f} s",
        "phases:",
        *clock.lines(len(executed)),
    ]


def _median(rows: list[dict], key: str) -> float:
    """Median of rows[i][key] (NaN for no rows)."""
    return statistics.median(r[key] for r in rows) if rows else float("nan")


TRAIN_PHASES = ("data loading", "neighbour search", "forward", "loss", "backward", "optimiser")
# Loader workers start as `train`'s do on Linux, forked, not by the spawn that started the path's process.
_LOADER_START = "fork" if "fork" in multiprocessing.get_all_start_methods() else None


def bench_train(data: Path | None, scenes: int, config: str, batch_size: int, steps: int, threads: int, workers: int,
                rounds: int) -> list[str]:
    """Training throughput of the plain path (neighbourhoods searched in the step, no loader worker, glibc's
    default malloc, one thread; also on `threads` threads when that is more) and of the fast one, as `train` runs:
    `threads` threads, `workers` loader workers searching the neighbourhoods, freed memory kept for reuse
    (s4g_drake.network.train.keep_freed_memory). With each path's CPU time, time per batch by phase and peak memory.

    Every path runs in a fresh process, `rounds` times in turn so that a changing background load falls on
    each alike; rates are the median round's. Without `data`, a dataset of `scenes` scenes is generated first.
    """
    paths = {"plain, 1 thread": (1, 0, False), **({f"plain, {threads} threads": (threads, 0, False)} if threads > 1 else {}),
             f"fast, {threads} thread(s) + {workers} loader worker(s)": (threads, workers, True)}
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as folder:
        root = data if data is not None else _bench_dataset(Path(folder) / "data", scenes)
        runs: dict[str, list[dict]] = {name: [] for name in paths}
        for _ in range(rounds):
            for name, path in paths.items():
                with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
                    runs[name].append(pool.submit(_train_run, root, config, batch_size, steps, *path).result())
    net = load_network_config(config)
    lines = [f"machine: {machine_description()}; load average {load:.1f} at the start",
             f"train: {config} config ({net.num_points} points), batch {batch_size}, {steps} timed steps after one warm-up, "
             f"{rounds} rounds, data {data if data is not None else f'generated ({scenes} scenes)'}"]
    medians = {name: sorted(results, key=lambda r: r["samples_per_s"])[len(results) // 2] for name, results in runs.items()}
    for name, median in medians.items():
        each = ", ".join(f"{r['samples_per_s']:.2f}" for r in runs[name])
        phases = ", ".join(f"{phase} {1000 * median['phases'].get(phase, 0.0):.0f} ms" for phase in TRAIN_PHASES)
        worker = f", each loader worker {median['worker_rss_mb']:.0f} MB" if median["worker_rss_mb"] else ""
        workers_cpu = f" + {median['worker_cpu_per_sample']:.2f} s in the workers" if median["worker_rss_mb"] else ""
        lines.append(f"  {name}: {median['samples_per_s']:.2f} samples/s (rounds: {each}); CPU {median['cpu_per_sample']:.2f} s "
                     f"a sample{workers_cpu}; per batch {phases}; peak RSS {median['rss_mb']:.0f} MB{worker}")
    *plain, fast = medians
    lines.append("  fast path speedup: " + ", ".join(
        f"{medians[fast]['samples_per_s'] / medians[p]['samples_per_s']:.2f}x over {p}" for p in plain))
    return lines


def _bench_dataset(out: Path, scenes: int) -> Path:
    """A freshly generated dataset of `scenes` scenes (4 views each) in `out`."""
    config = load_workcell_config()
    store, params = prepare(out, 0, 4, 0.003, "default", config)
    generate(store, params, config, scenes, 1)
    return out


def _train_run(data: Path, config: str, batch_size: int, steps: int, threads: int, workers: int, keep: bool) -> dict:
    """Samples/s of `steps` training steps after a warm-up one, CPU seconds per sample (this process and its loader
    workers), mean wall seconds per batch by phase, peak RSS (MB); `keep` keeps freed memory for reuse."""
    if keep:
        keep_freed_memory()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = load_network_config(config)
    samples = ViewSamples(data, split_scenes(data)[0], net.num_points, augment=True)
    draws = RandomSampler(samples, num_samples=(steps + 1) * batch_size, generator=torch.Generator().manual_seed(0))
    loader = iter(DataLoader(WithNeighbourhoods(samples, net) if workers else samples, batch_size, sampler=draws,
                             num_workers=workers, multiprocessing_context=_LOADER_START if workers else None))
    model = S4GNet(net).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    seconds: dict[str, float] = defaultdict(float)
    timer = _phase_timer(seconds)
    for step in range(steps + 1):
        if step == 1:
            seconds.clear()
            start, cpu = time.perf_counter(), time.process_time()
        with timer("data loading"):
            batch = next(loader)
        train_step(model, optimiser, batch, timer)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    del loader  # joins the loader workers, whose CPU time and peak RSS RUSAGE_CHILDREN then holds
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"samples_per_s": steps * batch_size / wall, "phases": {k: v / steps for k, v in seconds.items()},
            "cpu_per_sample": cpu / (steps * batch_size),
            "worker_cpu_per_sample": (children.ru_utime + children.ru_stime) / ((steps + 1) * batch_size),
            "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "worker_rss_mb": children.ru_maxrss / 1024 if workers else 0.0}


def _phase_timer(seconds: dict[str, float]) -> Callable[[str], contextlib.AbstractContextManager]:
    """A `timer(phase)` context that adds each phase's wall seconds to `seconds[phase]`."""
    @contextlib.contextmanager
    def timer(phase: str):
        start = time.perf_counter()
        yield
        seconds[phase] += time.perf_counter() - start
    return timer


def bench_pieces(families: str, budget: float, objects: int, seed: int, noise: float, repeats: int) -> list[str]:
    """Convex pieces of the default library's first object of each family, loaded as a user folder: CoACD's,
    those kept after merging and the volume merging added; then one scene of `objects` of them settled with
    either set of pieces and simulated REST_SECONDS more at rest, fastest of `repeats` (alternating, so both
    pay the process's warm-up alike).

    `noise` (m) moves each vertex along its normal by a normal draw of that spread, as a scan's surface.
    """
    first: dict[str, ObjectModel] = {}
    for model in family_split(default_library(), families):
        first.setdefault(model.family, model)
    with tempfile.TemporaryDirectory() as folder:
        meshes = _user_meshes(list(first.values()), Path(folder) / "meshes", noise, np.random.default_rng(seed))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            kept, load = _timed(load_object_folder, meshes, scale=1.0, cache_dir=Path(folder) / "cache",
                                volume_budget=budget)
        report = next(w.message for w in caught if issubclass(w.category, ObjectPiecesWarning))
        raw = [dataclasses.replace(m, collision_meshes=decompose(m.load_mesh(), Path(folder) / "raw", key=m.name,
                                                                 merge=False).pieces) for m in kept]
        rows = [f"  {name:14s} {len(r.collision_meshes):5d} {len(d.pieces):5d} {100 * d.volume_error:7.1f} %"
                for (name, d), r in zip(report.decompositions, raw)]
        scenes = _alternating_settles({"CoACD's": raw, "kept": kept}, objects, seed, repeats)
    return [
        f"machine: {machine_description()}",
        f"pieces: {len(kept)} objects ({families}) as user meshes, noise {1000 * noise:g} mm, cap {DEFAULT_MAX_PIECES}, "
        f"budget {100 * budget:g} %, loaded (CoACD and merging) in {load:.0f} s",
        f"  {'object':14s} CoACD  kept  volume added",
        *rows,
        f"  {'all':14s} {sum(len(m.collision_meshes) for m in raw):5d} {sum(len(m.collision_meshes) for m in kept):5d}",
        f"settle: {objects} objects, seed {seed}, fastest of {repeats}",
        *(f"  {label:8s} {sum(len(o.collision_meshes) for o in scene.objects):4d} pieces in the scene: settled in "
          f"{settle:5.1f} s wall ({scene.report.sim_time:.2f} s simulated), then {rest:5.1f} s wall for "
          f"{REST_SECONDS:g} s at rest" for label, (settle, rest, scene) in scenes.items()),
        f"  settled positions, kept against CoACD's: {_pose_gaps(*(scene for *_, scene in scenes.values()))}",
    ]


def _user_meshes(models: list[ObjectModel], folder: Path, noise: float, rng: np.random.Generator) -> Path:
    """`folder` holding each model's visual mesh as an OBJ file, its vertices moved along their normals by
    normal draws of spread `noise` (m)."""
    folder.mkdir()
    for model in models:
        mesh = model.load_mesh()
        mesh.vertices += mesh.vertex_normals * rng.normal(0.0, noise, (len(mesh.vertices), 1))
        mesh.export(folder / f"{model.name}.obj")
    return folder


def _alternating_settles(libraries: dict[str, list[ObjectModel]], objects: int, seed: int,
                         repeats: int) -> dict[str, tuple[float, float, SettledScene]]:
    """Each library's fastest wall times of `repeats` settles of the same scene and of REST_SECONDS more of it,
    taken in turn, and its settled scene."""
    config = load_workcell_config()
    runs: dict[str, list] = defaultdict(list)
    for _ in range(repeats):
        for label, library in libraries.items():
            scene, settle = _timed(synthesize_scene, library, objects, seed, config)
            poses = scene.poses.copy()
            simulator = Simulator(scene.station.diagram, scene.context)
            simulator.Initialize()
            rest = _timed(simulator.AdvanceTo, scene.context.get_time() + REST_SECONDS)[1]
            runs[label].append((settle, rest, dataclasses.replace(scene, poses=poses)))
    return {label: (min(r[0] for r in done), min(r[1] for r in done), done[0][2]) for label, done in runs.items()}


def _pose_gaps(one: SettledScene, other: SettledScene) -> str:
    """Median and largest distance (mm) between the same objects' settled positions in two scenes."""
    if [o.name for o in one.objects] != [o.name for o in other.objects]:
        return "different objects stayed in the bin"
    gaps = 1000 * np.linalg.norm(one.poses[:, :3, 3] - other.poses[:, :3, 3], axis=1)
    return f"median {np.median(gaps):.1f} mm, largest {gaps.max():.1f} mm"


def _settled(library, n_objects, seed, config):
    scene = synthesize_scene(library, n_objects, seed, config)
    return scene.station, scene.context


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m s4g_drake.bench", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    scene = commands.add_parser("scene", help="scene synthesis and rendering time")
    scene.add_argument("--seeds", type=int, default=5)
    scene.add_argument("--objects", type=int, default=10)
    scene.add_argument("--frames", type=int, default=20)
    gen = commands.add_parser("generate", help="training-data generation throughput")
    gen.add_argument("--scenes", type=int, default=20)
    gen.add_argument("--workers", type=int, default=2)
    gen.add_argument("--views", type=int, default=4)
    det = commands.add_parser("detect", help="detector latency, raw cloud to chosen grasp")
    det.add_argument("--runs", type=int, default=20)
    det.add_argument("--configs", nargs="+", default=["cpu", "paper"])
    det.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=["fp32", "bf16"])
    clear = commands.add_parser("clear", help="one bin-clearing round, timed by part")
    clear.add_argument("--method", default="antipodal")
    clear.add_argument("--objects", type=int, default=10)
    clear.add_argument("--attempts", type=int, default=15)
    clear.add_argument("--seed", type=int, default=0)
    clear.add_argument("--families", choices=FAMILY_SPLITS, default="all", help="the default library's objects to draw")
    clear.add_argument("--no-sleep", dest="sleep", action="store_false", help="simulate every object at every step")
    training = commands.add_parser("train", help="training throughput, plain and fast paths side by side")
    training.add_argument("--data", type=Path, default=None, help="a generated dataset (default: generate --scenes)")
    training.add_argument("--scenes", type=int, default=4)
    training.add_argument("--config", default="cpu")
    training.add_argument("--batch-size", type=int, default=4)
    training.add_argument("--steps", type=int, default=8)
    training.add_argument("--threads", type=int, default=1)
    training.add_argument("--workers", type=int, default=1)
    training.add_argument("--rounds", type=int, default=2)
    pieces = commands.add_parser("pieces", help="convex pieces of user meshes, CoACD's and merged, and their settling")
    pieces.add_argument("--families", choices=FAMILY_SPLITS, default="all", help="the default library's objects to load")
    pieces.add_argument("--budget", type=float, default=DEFAULT_VOLUME_BUDGET, help="the merge's volume budget")
    pieces.add_argument("--objects", type=int, default=10, help="objects in the settled scene")
    pieces.add_argument("--seed", type=int, default=0)
    pieces.add_argument("--noise", type=float, default=0.0, help="scan noise along the vertex normals (mm)")
    pieces.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if args.command == "pieces":
        print("\n".join(bench_pieces(args.families, args.budget, args.objects, args.seed, args.noise / 1000,
                                     args.repeats)))
    elif args.command == "clear":
        print("\n".join(bench_clear(args.method, args.objects, args.attempts, args.seed, args.families, args.sleep)))
    elif args.command == "scene":
        print("\n".join(bench_scene(args.seeds, args.objects, args.frames)))
    elif args.command == "detect":
        torch.set_num_threads(2)
        print("\n".join(bench_detect(args.runs, args.configs, args.precisions)))
    elif args.command == "generate":
        print("\n".join(bench_generate(args.scenes, args.workers, args.views)))
    elif args.command == "train":
        print("\n".join(bench_train(args.data, args.scenes, args.config, args.batch_size, args.steps, args.threads,
                                     args.workers, args.rounds)))


if __name__ == "__main__":
    main()
