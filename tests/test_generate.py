"""`s4g-drake generate`: a killed run resumes to exactly N valid scenes; bad requests are refused."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from s4g_drake import REPO_ROOT
from s4g_drake.cli import main
from s4g_drake.dataset import generate as G
from s4g_drake.dataset.generate import GenerationParams, MixedCodeWarning, SceneMaker, code_version, other_code, prepare
from s4g_drake.dataset.store import DatasetError, DatasetStore
from s4g_drake.world.config import WorkcellConfig, load_workcell_config
from tests.conftest import SCENES, write_synthetic_dataset


def test_killed_run_resumes_to_exactly_n_valid_scenes(small_dataset):
    out = small_dataset
    entries = DatasetStore(out).finished()
    assert sorted(entries) == list(range(SCENES))
    folders = sorted(p.name for p in (out / "scenes").iterdir())
    assert folders == [f"scene_{i:06d}" for i in range(SCENES)]
    lines = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert sorted(e["index"] for e in lines) == list(range(SCENES))
    assert {e["code_version"] for e in lines} == {code_version()}, "each scene records the code that made it"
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
    owners = [np.unique(np.load(out / "scenes" / f"scene_{i:06d}" / "scene.npz")["grasp_owner"]) for i in range(SCENES)]
    coverage = card["label_coverage"]
    assert coverage["objects"] == sum(e["objects"] for e in entries.values())
    assert coverage["with_labels"] == sum(map(len, owners)) and 0 < coverage["fraction"] <= 1


def test_show_labels_draws_a_scene(small_dataset, tmp_path, capsys):
    html = tmp_path / "labels.html"
    assert main(["show-labels", str(small_dataset), "--scene", "1", "--html", str(html)]) == 0
    line = capsys.readouterr().out
    assert line.startswith("scene 1 view 0:") and "with a viable grasp" in line
    assert "meshcat" in html.read_text().lower()


def test_show_labels_of_a_missing_scene(small_dataset, capsys):
    assert main(["show-labels", str(small_dataset), "--scene", "99"]) == 2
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


def test_a_failing_draw_is_redrawn_and_recorded(tmp_path):
    maker = SceneMaker(GenerationParams(seed=3, views=1, min_objects=2, max_objects=2, thresholds=(4.0,)), WorkcellConfig(), "0.1+driver")
    real, seeds = maker._write, []

    def flaky(seed, folder):
        seeds.append(seed)
        if len(seeds) == 1:
            (folder / "partial.npz").write_text("half")
            raise RuntimeError("contact solver gave up")
        return real(seed, folder)

    maker._write = flaky
    folder = tmp_path / "scene"
    folder.mkdir()
    entry = maker.write(0, folder)
    assert entry["attempt"] == 1 and "contact solver gave up" in entry["errors"][0]
    assert entry["code_version"] == "0.1+driver", "the generating process's code, not the worker's"
    assert len(set(seeds)) == 2 and not (folder / "partial.npz").exists()
    assert (folder / "view_0.npz").is_file()


def _pool_workers(parent: int) -> list[str]:
    """The pool's worker processes under `parent` (not multiprocessing's resource tracker)."""
    children = subprocess.run(["pgrep", "-P", str(parent)], capture_output=True, text=True).stdout.split()
    return [c for c in children if "resource_tracker" not in open(f"/proc/{c}/cmdline").read()]


def test_workers_die_with_a_killed_parent(tmp_path):
    out = tmp_path / "data"
    command = [sys.executable, "-m", "s4g_drake.cli", "generate", "--out", str(out), "--scenes", "4", "--workers", "1", "--views", "1"]
    run = subprocess.Popen(command, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 180
    while not (out / "manifest.jsonl").exists() and time.time() < deadline:
        time.sleep(0.2)
    workers = _pool_workers(run.pid)
    run.kill()
    run.wait()
    time.sleep(1.0)
    alive = [w for w in workers if os.path.exists(f"/proc/{w}") and "zombie" not in open(f"/proc/{w}/status").read()]
    assert workers and not alive, f"orphaned workers still running: {alive}"


def test_the_approach_rule_is_recorded_only_when_it_is_not_the_default(tmp_path):
    assert "approach_rule" not in GenerationParams(seed=1).as_dict()
    assert GenerationParams(seed=1, approach_rule="view").as_dict()["approach_rule"] == "view"
    with pytest.raises(DatasetError, match="--approach-rule must be one of best, view"):
        prepare(tmp_path / "data", 1, 1, 0.0, "default", load_workcell_config(), approach_rule="nearest")


def test_the_scenes_made_by_other_code_are_named_as_runs_of_indices():
    done = {i: {"code_version": "0.1+aaa"} for i in (0, 1, 2, 7)} | {3: {"code_version": "0.1+bbb"}, 4: {}, 5: {"code_version": "0.1+bbb"}}
    message = other_code(done, "0.1+bbb")
    assert message.startswith("scenes 0-2, 7 by 0.1+aaa; 4 by code unrecorded, and this run is 0.1+bbb")
    assert other_code({i: {"code_version": "0.1+bbb"} for i in range(3)}, "0.1+bbb") == ""


def test_resuming_a_folder_of_other_codes_scenes_warns_before_any_work(tmp_path, monkeypatch):
    """Two scenes of unrecorded code are done and a third is asked for: the warning names them before the
    third is made."""
    store = DatasetStore(write_synthetic_dataset(tmp_path / "data", 2))
    made = []
    monkeypatch.setattr(G, "_make_scenes", lambda pool, store, todo, workers, bar: made.append((todo, [str(w.message) for w in caught])))
    monkeypatch.setattr(G, "write_card", lambda store: {})
    with pytest.warns(MixedCodeWarning) as caught:
        G.generate(store, GenerationParams(seed=5, views=1, thresholds=(4.0,)), WorkcellConfig(), scenes=3, workers=1)
    (todo, warned), = made
    assert todo == [2] and len(warned) == 1 and "scenes 0-1 by code unrecorded, and this run is" in warned[0]
