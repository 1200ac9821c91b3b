"""Benchmarks: `python -m s4g_drake.bench scene [--seeds 5] [--objects 10]`.

Prints wall times; record them in docs/benchmarks.md with the machine and
date. Run pinned to one core for the issue's goal: `taskset -c 0 python -m
s4g_drake.bench scene`.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from s4g_drake.config import load_workcell_config
from s4g_drake.objects import default_library
from s4g_drake.scene_cloud import sample_complete_cloud
from s4g_drake.scenes import synthesize_scene
from s4g_drake.station import capture_view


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
    args = parser.parse_args(argv)
    if args.command == "scene":
        print("\n".join(bench_scene(args.seeds, args.objects, args.frames)))


if __name__ == "__main__":
    main()
