"""`s4g-drake generate`: a killed run resumes to exactly N valid scenes; bad requests are refused."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from s4g_drake import REPO_ROOT
from s4g_drake.cli import main
from s4g_drake.dataset.store import DatasetStore

SCENES = 3


def _command(out) -> list[str]:
    return [sys.executable, "-m", "s4g_drake.cli", "generate", "--out", str(out), "--scenes", str(SCENES),
            "--workers", "1", "--views", "2", "--seed", "5"]


def _finished(out) -> int:
    path = out / "manifest.jsonl"
    return len(path.read_text().splitlines()) if path.exists() else 0


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """A dataset whose generation was killed after its first scene, then resumed."""
    out = tmp_path_factory.mktemp("generate") / "data"
    run = subprocess.Popen(_command(out), cwd=REPO_ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while _finished(out) < 1 and time.time() < deadline and run.poll() is None:
        time.sleep(0.2)
    os.killpg(run.pid, signal.SIGKILL)
    run.wait()
    assert 1 <= _finished(out) < SCENES, "the kill should land mid-run"
    again = subprocess.run(_command(out), cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    return out


def test_killed_run_resumes_to_exactly_n_valid_scenes(resumed):
    out = resumed
    entries = DatasetStore(out).finished()
    assert sorted(entries) == list(range(SCENES))
    folders = sorted(p.name for p in (out / "scenes").iterdir())
    assert folders == [f"scene_{i:06d}" for i in range(SCENES)]
    lines = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert sorted(e["index"] for e in lines) == list(range(SCENES))
    for i in range(SCENES):
        folder = out / "scenes" / f"scene_{i:06d}"
        for view in range(2):
            with np.load(folder / f"view_{view}.npz") as v:
                n = len(v["points"])
                assert n > 100 and v["rotation"].shape == (n, 3, 3) and v["translation"].shape == (n, 3)
                assert set(np.unique(v["score_class"])) <= {0, 1, 2}
                assert np.all((v["score"] > 0) == (v["score_class"] > 0))
    card = json.loads((out / "card.json").read_text())
    assert card["scenes"] == SCENES and len(card["thresholds"]) == 1
    assert sum(card["class_histogram"]) == card["viewed_points"]


def test_show_labels_draws_a_scene(resumed, tmp_path, capsys):
    html = tmp_path / "labels.html"
    assert main(["show-labels", str(resumed), "--scene", "1", "--html", str(html)]) == 0
    line = capsys.readouterr().out
    assert line.startswith("scene 1 view 0:") and "with a viable grasp" in line
    assert "meshcat" in html.read_text().lower()


def test_show_labels_of_a_missing_scene(resumed, capsys):
    assert main(["show-labels", str(resumed), "--scene", "99"]) == 2
    assert "no view 0 of scene 99" in capsys.readouterr().err


def test_zero_scenes_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["generate", "--out", str(tmp_path / "d"), "--scenes", "0"])
    assert info.value.code == 2 and "positive integer" in capsys.readouterr().err


def test_out_with_other_parameters_is_refused_and_kept(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "params.json").write_text(json.dumps({"seed": 1, "views": 4, "noise_sigma": 0.0}))
    assert main(["generate", "--out", str(out), "--scenes", "1", "--seed", "2"]) == 2
    err = capsys.readouterr().err
    assert "other parameters" in err and "seed" in err
    assert json.loads((out / "params.json").read_text())["seed"] == 1


def test_out_that_holds_something_else_is_refused(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["generate", "--out", str(out), "--scenes", "1"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
