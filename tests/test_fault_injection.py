"""Faults injected into the long jobs with real signals (docs/reliability.md): a `generate` worker killed
mid-scene, Ctrl-C on `generate`, and `train` killed mid-epoch. Each must stop cleanly, keep what it had
finished, and resume to the result of an uninterrupted run. (A clearing round whose simulation throws is
tests/test_trials.py::test_a_simulation_exception_fails_one_attempt_and_the_trial_goes_on.)
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import trimesh

from s4g_drake import REPO_ROOT
from s4g_drake.contact.labels import object_grasps
from s4g_drake.network.train import TrainOptions, state_path, train
from s4g_drake.world.objects import load_object_folder
from s4g_drake.world.scenes import scene_seed
from tests.conftest import TINY_NETWORK, write_synthetic_dataset

SEED = 0  # its scene 0 drops 11 blocks: several seconds of work to interrupt


@pytest.fixture(scope="module")
def blocks(tmp_path_factory) -> tuple[Path, dict]:
    """A folder of one 6 x 4 x 3 cm block, and the environment whose HOME caches its pieces and grasps."""
    root = tmp_path_factory.mktemp("blocks")
    folder = root / "objects"
    folder.mkdir()
    trimesh.creation.box((0.06, 0.04, 0.03)).export(folder / "block.stl")
    env = {**os.environ, "HOME": str(root / "home")}
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HOME", env["HOME"])
        object_grasps(load_object_folder(folder)[0])
    return folder, env


def _generate(out: Path, blocks: tuple[Path, dict], scenes: int) -> subprocess.Popen:
    command = [sys.executable, "-m", "s4g_drake.cli", "generate", "--out", str(out), "--scenes", str(scenes), "--workers", "1",
               "--views", "1", "--seed", str(SEED), "--objects", str(blocks[0])]
    # Ctrl-C as a terminal delivers it, whatever the test runner inherited: a runner started in the background
    # of a non-interactive shell ignores SIGINT, and its children would too.
    return subprocess.Popen(command, cwd=REPO_ROOT, env=blocks[1], start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _scene_in_progress(out: Path, run: subprocess.Popen, timeout: float = 300) -> int:
    """The pid of the worker writing the first scene, once it has started."""
    deadline = time.time() + timeout
    while time.time() < deadline and run.poll() is None:
        started = list((out / "scenes").glob(".tmp-scene_*")) if (out / "scenes").is_dir() else []
        if started:
            time.sleep(0.5)  # well inside the scene's synthesis and labelling
            return int(started[0].name.rsplit("-", 1)[1])
        time.sleep(0.05)
    raise AssertionError(f"no scene started: {run.communicate()}")


def _alive(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


def test_a_worker_killed_mid_scene_stops_the_run_and_the_rerun_makes_that_scene(blocks, tmp_path):
    out = tmp_path / "data"
    run = _generate(out, blocks, scenes=1)
    os.kill(_scene_in_progress(out, run), signal.SIGKILL)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 1, err
    assert err.strip().splitlines()[-1] == (f"s4g-drake: error: a worker process died while making a scene; 0 of 1 scenes "
                                            f"are finished in {out}; run the same command again to resume")
    assert not list((out / "scenes").iterdir()), "the killed scene's folder must be gone"
    again = _generate(out, blocks, scenes=1)
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err
    meta = json.loads((out / "scenes" / "scene_000000" / "scene.json").read_text())
    assert meta["seed"] == scene_seed(SEED, 0)
    assert len(meta["object_names"]) + len(meta["settle_report"]["dropped"]) == 11  # every drawn block kept or reported


def test_ctrl_c_cancels_the_queued_scenes_and_says_how_to_resume(blocks, tmp_path):
    out = tmp_path / "data"
    run = _generate(out, blocks, scenes=3)
    worker = _scene_in_progress(out, run)
    os.killpg(run.pid, signal.SIGINT)  # as a terminal does: to the whole process group
    start = time.time()
    _, err = run.communicate(timeout=120)
    assert run.returncode == 130, err
    assert time.time() - start < 5, "the run must stop, not finish its scenes"
    assert err.strip().splitlines()[-1] == (f"s4g-drake: interrupted: 0 of 3 scenes are finished in {out}; "
                                            f"run the same command again to resume")
    assert "Traceback" not in err and not _alive(worker)
    assert not list((out / "scenes").iterdir()) and not (out / "manifest.jsonl").exists()


def _train_command(data: Path, out: Path, config: Path, epochs: int, resume: bool) -> list[str]:
    return [sys.executable, "-m", "s4g_drake.cli", "train", "--data", str(data), "--out", str(out), "--config", str(config),
            "--epochs", str(epochs), "--batch-size", "2", "--threads", "1", "--device", "cpu"] + (["--resume"] if resume else [])


def _epoch(path: Path) -> int:
    return torch.load(path, weights_only=False)["epoch"] if path.is_file() else 0


def test_train_killed_mid_epoch_resumes_losing_at_most_that_epoch(tmp_path):
    data = write_synthetic_dataset(tmp_path / "data", scenes=201)  # 180 training views: 90 steps an epoch
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_NETWORK)
    out = tmp_path / "run" / "model.pt"
    run = subprocess.Popen(_train_command(data, out, config, 3, resume=False), cwd=REPO_ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while _epoch(state_path(out)) < 1 and time.time() < deadline and run.poll() is None:
        time.sleep(0.01)
    time.sleep(0.2)  # into epoch 2
    run.send_signal(signal.SIGKILL)
    run.communicate()
    assert _epoch(state_path(out)) == 1 and _epoch(out) == 1, "the kill should land in epoch 2, and keep epoch 1 whole"
    resumed = subprocess.run(_train_command(data, out, config, 3, resume=True), cwd=REPO_ROOT, capture_output=True, text=True,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    straight = tmp_path / "straight" / "model.pt"
    train(TrainOptions(data, straight, str(config), epochs=3, batch_size=2, threads=1, device="cpu"))
    a, b = torch.load(out, weights_only=False), torch.load(straight, weights_only=False)
    assert a["epoch"] == b["epoch"] == 3
    for name, value in b["model"].items():
        torch.testing.assert_close(a["model"][name], value, msg=name)
