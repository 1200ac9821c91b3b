"""Studies on Ray (s4g_drake.executors), on a local two-worker cluster: the report a serial run writes, a
task whose worker dies run once more and then named in the report, and a resume that runs only what is
missing, on either executor."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import ray
from ray import cloudpickle

from s4g_drake.clearing import trials
from s4g_drake.clearing.trials import TrialError, TrialOptions, run_trials
from s4g_drake.cli import main
from s4g_drake.dataset import generate
from s4g_drake.dataset.generate import scene_seed
from s4g_drake.executors import RETRIES, ExecutorSpec, Failure, Work, open_executor, start_ray
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the tasks below run on workers that cannot import tests/
RAY = ExecutorSpec("ray", workers=2)
ROUNDS = TrialOptions(rounds=2, objects=1, max_attempts=1, seed=1, method="antipodal", max_idle=1, max_pushes=0)
TIMES_AND_MEMORY = {"wall_time_s", "real_time_factor", "wall_s", "total_ms", "processing_ms", "inference_ms", "selection_ms", "planning_ms",
                    "timing_ms", "wall_per_attempt_s", "simulation_per_attempt_s", "time_ms", "seconds", "peak_rss_mb"}


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """The two-worker cluster every study here runs on (open_executor uses a Ray already started)."""
    start_ray(RAY)
    yield
    ray.shutdown()


def _untimed(value):
    """`value` (a report read back from JSON) without its timings and peak memory, at any depth."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in TIMES_AND_MEMORY}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _twice(key: int) -> int:
    return 2 * key


class _Dies:
    """A task that kills its worker on keys `dying` (a line in `tries` per try), else runs `function`; with
    `once`, only on a key's first try."""

    def __init__(self, dying: set[int], tries: Path, function=_twice, once: bool = False):
        self.dying, self.tries, self.function, self.once = dying, tries, function, once

    def __call__(self, key: int, *shared):
        if key in self.dying:
            earlier = self.tries.read_text().split() if self.tries.exists() else []
            with open(self.tries, "a") as log:
                log.write(f"{key}\n")
            if not (self.once and str(key) in earlier):
                os._exit(1)
        return self.function(key, *shared)


def _raises_on_two(key: int) -> int:
    if key == 2:
        raise TrialError("round 2 cannot be settled")
    return key


def _map(work: Work, keys, spec: ExecutorSpec = RAY) -> tuple[dict, list[Failure]]:
    results = {}
    with open_executor(spec) as run:
        failures = run.map(work, keys, results.__setitem__)
    return results, failures


def test_a_task_whose_worker_dies_runs_once_more_then_is_named(tmp_path):
    results, failures = _map(Work(_Dies({1}, tmp_path / "tries")), range(4))
    assert results == {0: 0, 2: 4, 3: 6}
    assert [f.key for f in failures] == [1] and failures[0].error.startswith("WorkerCrashedError:")
    assert (tmp_path / "tries").read_text().split() == ["1"] * (1 + RETRIES)


def test_a_task_whose_worker_dies_once_gives_its_result(tmp_path):
    results, failures = _map(Work(_Dies({0}, tmp_path / "tries", once=True)), range(2))
    assert results == {0: 0, 1: 2} and failures == []
    assert (tmp_path / "tries").read_text().split() == ["0", "0"]


def test_an_exception_in_a_task_is_the_studys_error_once_the_earlier_tasks_are_handed_back():
    results = {}
    with pytest.raises(TrialError, match="^round 2 cannot be settled$"):
        with open_executor(ExecutorSpec("ray", workers=1)) as run:
            run.map(Work(_raises_on_two), range(5), results.__setitem__)
    assert results == {0: 0, 1: 1}


def test_the_serial_executor_runs_each_task_here_in_order():
    order = []
    results, failures = _map(Work(_twice, (), lambda key: order.append(key) or -key), [2, 0, 1], ExecutorSpec())
    assert order == [2, 0, 1] and results == {2: -2, 0: 0, 1: -1} and failures == []


@pytest.fixture(scope="module")
def cylinder() -> list:
    return [o for o in default_library() if o.name == "cylinder_001"]


@pytest.fixture(scope="module")
def serial_trial(cylinder, tmp_path_factory) -> dict:
    """Two short rounds on one cylinder, run here: the report each Ray run must write."""
    path = tmp_path_factory.mktemp("serial") / "trial.json"
    run_trials(ROUNDS, cylinder, load_workcell_config(), path, progress=False)
    return json.loads(path.read_text())


def test_a_trial_on_ray_writes_the_serial_report(serial_trial, cylinder, tmp_path):
    run_trials(ROUNDS, cylinder, load_workcell_config(), tmp_path / "trial.json", progress=False, executor=RAY)
    written = json.loads((tmp_path / "trial.json").read_text())
    assert written["rounds"] == 2 and written["failed_rounds"] == [] and written["attempt_log"]
    assert _untimed(written) == _untimed(serial_trial)


def _first_round_only(report: dict) -> dict:
    """`report` as a run stopped after its first round left it."""
    row = report["per_round"][0]
    entries = row["attempts"] + row["detections_without_grasp"] + row["pushes"]
    return report | {"per_round": report["per_round"][:1], "attempt_log": report["attempt_log"][:entries]}


def test_a_round_that_dies_is_named_and_a_resume_on_ray_runs_only_it(serial_trial, cylinder, tmp_path, monkeypatch):
    path = tmp_path / "trial.json"
    path.write_text(json.dumps(_first_round_only(serial_trial)))
    monkeypatch.setattr(trials, "play_round", _Dies({1}, tmp_path / "tries", trials.play_round))
    run_trials(ROUNDS, cylinder, load_workcell_config(), path, progress=False, resume=True, executor=RAY)
    written = json.loads(path.read_text())
    assert written["per_round"] == serial_trial["per_round"][:1], "the finished round is kept as it was"
    (failed,) = written["failed_rounds"]
    assert failed["round"] == 1 and failed["seed"] == scene_seed(1, 1) and "WorkerCrashedError" in failed["error"]
    monkeypatch.undo()
    run_trials(ROUNDS, cylinder, load_workcell_config(), path, progress=False, resume=True, executor=RAY)
    resumed = json.loads(path.read_text())
    assert resumed["per_round"][0] == serial_trial["per_round"][0], "only the missing round ran"
    assert _untimed(resumed) == _untimed(serial_trial)


def test_cli_clear_names_the_rounds_that_died_and_exits_1(tmp_path, capsys, monkeypatch):
    died = {"round": 1, "seed": scene_seed(0, 1), "error": "WorkerCrashedError: the worker died (tried 2 times)"}
    summary = {"rounds": 1, "failed_rounds": [died]}
    monkeypatch.setattr("s4g_drake.cli.run_trials", lambda opts, *args, executor, **kwargs: summary if executor == RAY else {})
    report = tmp_path / "trial.json"
    code = main(["clear", "--method", "antipodal", "--rounds", "2", "--report", str(report), "--executor", "ray", "--workers", "2"])
    assert code == 1 and capsys.readouterr().err == (
        f"s4g-drake: error: 1 round(s) died on every try (round 1: {died['error']}); {report} holds the other 1: "
        "run the same command with --resume to run the rest\n")


def test_cli_evaluate_names_the_scenes_that_died_in_the_report_and_exits_1(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("s4g_drake.cli.run_study", lambda *args: ({}, [], [Failure(1, "WorkerCrashedError: gone (tried 2 times)")]))
    report = tmp_path / "eval.json"
    code = main(["evaluate", "--scenes", "2", "--seed", "29", "--methods", "antipodal", "--report", str(report), "--executor", "ray"])
    assert code == 1 and capsys.readouterr().err.endswith(f"(scene 1: WorkerCrashedError: gone (tried 2 times)); {report} holds the other 1\n")
    assert json.loads(report.read_text())["failed_scenes"] == [
        {"scene": 1, "seed": scene_seed(29, 1), "error": "WorkerCrashedError: gone (tried 2 times)"}]


def test_evaluate_on_ray_writes_the_serial_report(tmp_path, capsys):
    command = ["evaluate", "--scenes", "2", "--seed", "29", "--methods", "antipodal", "--noise-sigma", "0"]
    assert main([*command, "--report", str(tmp_path / "serial.json")]) == 0
    assert main([*command, "--report", str(tmp_path / "ray.json"), "--executor", "ray", "--workers", "2"]) == 0
    serial, on_ray = (json.loads((tmp_path / f"{name}.json").read_text()) for name in ("serial", "ray"))
    assert serial["methods"]["antipodal"]["0"]["scenes"] == 2 and on_ray["failed_scenes"] == []
    assert _untimed(on_ray) == _untimed(serial)


def _dataset(root: Path) -> dict:
    """A dataset folder's content without its timings: the manifest by scene, the card, each scene's meta and arrays."""
    manifest = {e["index"]: _untimed(e) for e in map(json.loads, (root / "manifest.jsonl").read_text().splitlines())}
    scenes = {}
    for folder in sorted((root / "scenes").iterdir()):
        arrays = {f"{path.name}/{k}": v for path in sorted(folder.glob("*.npz")) for k, v in np.load(path).items()}
        scenes[folder.name] = (json.loads((folder / "scene.json").read_text()), arrays)
    return {"manifest": manifest, "card": _untimed(json.loads((root / "card.json").read_text())), "scenes": scenes}


def test_generate_on_ray_names_a_scene_that_died_and_its_resume_makes_the_serial_dataset(tmp_path, capsys, monkeypatch):
    """A serial dataset of two scenes; a copy without its second scene resumed on Ray, where that scene's
    worker dies on both tries, then resumed again."""
    command = ["generate", "--scenes", "2", "--views", "1", "--seed", "29", "--workers", "2"]
    serial, resumed = tmp_path / "serial", tmp_path / "resumed"
    assert main([*command, "--out", str(serial)]) == 0
    shutil.copytree(serial, resumed)
    shutil.rmtree(resumed / "scenes" / "scene_000001")
    (resumed / "manifest.jsonl").write_text("".join(line + "\n" for line in (serial / "manifest.jsonl").read_text().splitlines()
                                                    if json.loads(line)["index"] == 0))
    monkeypatch.setattr(generate, "scene_files", _Dies({1}, tmp_path / "tries", generate.scene_files))
    assert main([*command, "--out", str(resumed), "--executor", "ray"]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(
        "s4g-drake: error: 1 scene(s) died on every try (scene 1: WorkerCrashedError")
    assert [f["scene"] for f in json.loads((resumed / "card.json").read_text())["failed_scenes"]] == [1]
    assert (tmp_path / "tries").read_text().split() == ["1"] * (1 + RETRIES)
    monkeypatch.undo()
    assert main([*command, "--out", str(resumed), "--executor", "ray"]) == 0
    serial, on_ray = _dataset(serial), _dataset(resumed)
    assert sorted(serial["manifest"]) == [0, 1] and on_ray["card"]["failed_scenes"] == []
    assert on_ray["manifest"] == serial["manifest"] and on_ray["card"] == serial["card"]
    assert on_ray["scenes"].keys() == serial["scenes"].keys()
    for name, (meta, arrays) in serial["scenes"].items():
        assert on_ray["scenes"][name][0] == meta and on_ray["scenes"][name][1].keys() == arrays.keys()
        assert all(np.array_equal(on_ray["scenes"][name][1][k], v) for k, v in arrays.items()), name
