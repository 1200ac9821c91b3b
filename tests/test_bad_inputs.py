"""The bad-input matrix (docs/reliability.md): one row per bad input to a command.

Every row must exit with status 2 and a last stderr line that is the error naming the problem (the row's
text, or each of its texts; no traceback), refused before the work, and leave the folder it ran in exactly as it was: no output, no
temporary file, no folder made, no existing file changed. Rows marked `{ro}` write into a read-only
folder (as root, made immutable with chattr: permission bits do not bind root); rows marked `{noray}` run
as if Ray were not installed.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d
import pytest
import torch
import trimesh

from s4g_drake import REPO_ROOT
from s4g_drake.clearing.trials import RoundResult, TrialOptions, build_report
from s4g_drake.cli import OUTPUTS, build_parser, main
from s4g_drake.dataset.generate import scene_seed
from s4g_drake.grasping.user_cloud import PLANE_DISTANCE
from s4g_drake.outputs import check_output
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library
from tests.conftest import TINY_NETWORK, write_synthetic_dataset

ROWS = [
    # output paths: every command's, checked before its work
    ("demo-out-read-only", "demo --out {ro}/demo", "cannot write in"),
    ("demo-out-is-a-file", "demo --out {inp}/file.txt", "exists and is not a folder"),
    ("clear-report-read-only", "clear --method antipodal --objects 1 --report {ro}/trial.json", "cannot write in"),
    ("clear-report-is-a-folder", "clear --method antipodal --objects 1 --report {inp}/folder", "is a folder"),
    ("clear-html-read-only", "clear --method antipodal --objects 1 --report {tmp}/t.json --html {ro}/r.html", "cannot write in"),
    ("clear-report-exists", "clear --method antipodal --objects 1 --report {inp}/trial.json", "pass --resume to continue it or --overwrite"),
    ("clear-resume-and-overwrite", "clear --method antipodal --report {inp}/trial.json --resume --overwrite", "not allowed with argument"),
    ("evaluate-report-read-only", "evaluate --scenes 1 --seed 100 --report {ro}/eval.json", "cannot write in"),
    ("evaluate-report-under-a-file", "evaluate --scenes 1 --seed 100 --report {inp}/file.txt/eval.json", "is a file, not a folder"),
    ("scene-out-read-only", "scene --objects 1 --out {ro}/scene", "cannot write in"),
    ("scene-html-read-only", "scene --objects 1 --out {tmp}/scene --html {ro}/r.html", "cannot write in"),
    ("scene-out-is-a-file", "scene --out {inp}/file.txt", "exists and is not a folder"),
    ("generate-out-read-only", "generate --out {ro}/data --scenes 1", "cannot write in"),
    ("generate-out-is-a-file", "generate --out {inp}/file.txt --scenes 1", "exists and is not a folder"),
    ("train-out-read-only", "train --data {data} --out {ro}/model.pt", "cannot write in"),
    ("train-out-is-a-folder", "train --data {data} --out {inp}/folder", "is a folder"),
    ("train-baseline-out-read-only", "train-baseline --kind gpd3 --data {data} --out {ro}/gpd3.pt", "cannot write in"),
    ("detect-out-read-only", "detect {inp}/cloud.npy --out {ro}/grasps.json", "cannot write in"),
    ("detect-out-under-a-file", "detect {inp}/cloud.npy --out {inp}/file.txt/grasps.json", "is a file, not a folder"),
    ("detect-out-is-a-folder", "detect {inp}/cloud.npy --out {inp}/folder", "is a folder"),
    ("report-out-read-only", "report {inp}/file.txt --out {ro}/results.md", "cannot write in"),
    ("top-down-plot-read-only", "top-down {data} --plot {ro}/fig.png", "cannot write in"),
    ("top-down-json-is-a-folder", "top-down {data} --json {inp}/folder", "is a folder"),
    ("label-coverage-json-read-only", "label-coverage --json {ro}/coverage.json", "cannot write in"),
    ("training-report-out-is-a-file", "training-report --checkpoint {inp}/trunc.pt --runs {inp} --out {inp}/file.txt",
     "exists and is not a folder"),
    ("show-labels-html-read-only", "show-labels {data} --html {ro}/labels.html", "cannot write in"),
    # clouds: checked by content
    ("cloud-ply-without-vertices", "detect {inp}/empty.ply --out {tmp}/g.json", "number of vertex <= 0"),
    ("cloud-text-renamed-ply", "detect {inp}/text.ply --out {tmp}/g.json", "is not a .ply file"),
    ("cloud-text-renamed-pcd", "detect {inp}/text.pcd --out {tmp}/g.json", "is not a .pcd file"),
    ("cloud-text-renamed-npy", "detect {inp}/text.npy --out {tmp}/g.json", "is not a .npy file: its header is missing"),
    ("cloud-truncated-ply", "detect {inp}/trunc.ply --out {tmp}/g.json", "cannot read the .ply file"),
    ("cloud-truncated-pcd", "detect {inp}/trunc.pcd --out {tmp}/g.json", "cannot read the .pcd file"),
    ("cloud-truncated-npy", "detect {inp}/trunc.npy --out {tmp}/g.json", "not a numeric .npy array"),
    ("cloud-empty-npy", "detect {inp}/empty.npy --out {tmp}/g.json", "holds no points"),
    ("cloud-nan", "detect {inp}/nan.npy --out {tmp}/g.json", "holds NaN or inf values"),
    ("cloud-inf", "detect {inp}/inf.npy --out {tmp}/g.json", "holds NaN or inf values"),
    ("cloud-wrong-shape", "detect {inp}/flat.npy --out {tmp}/g.json", "must be a numeric (N, 3) array"),
    ("cloud-object-array", "detect {inp}/object.npy --out {tmp}/g.json", "not a numeric .npy array"),
    ("cloud-missing", "detect {inp}/none.npy --out {tmp}/g.json", "does not exist"),
    ("cloud-unknown-format", "detect {inp}/file.txt --out {tmp}/g.json", "expected a .npy, .ply or .pcd file"),
    ("environment-text-renamed-ply", "detect {inp}/cloud.npy --environment {inp}/text.ply --out {tmp}/g.json", "is not a .ply file"),
    ("cloud-5m-up-strict", "detect {inp}/high.npy --strict --out {tmp}/g.json", "from the camera"),
    ("cloud-millimetres-strict", "detect {inp}/millimetres.npy --strict --out {tmp}/g.json", "looks like millimetres"),
    ("cloud-room-strict", "detect {inp}/room.npy --strict --out {tmp}/g.json", "more than a tabletop"),
    ("cloud-tilted-strict", "detect {inp}/tilted.npy --strict --out {tmp}/g.json", "tilted"),
    ("cloud-nothing-in-workspace-strict", "detect {inp}/cloud.npy --strict --workspace 5 5 5 6 6 6 --out {tmp}/g.json",
     "points lie in the workspace"),
    ("workspace-inverted", "detect {inp}/cloud.npy --workspace 0.7 -0.2 0 0.3 0.2 0.3 --out {tmp}/g.json", "XMIN 0.7 >= XMAX 0.3"),
    ("camera-not-finite", "detect {inp}/cloud.npy --checkpoint {inp}/tiny.pt --camera-position nan 0 1 --out {tmp}/g.json",
     "camera_position must be 3 finite numbers"),
    # checkpoints
    ("checkpoint-truncated", "detect {inp}/cloud.npy --checkpoint {inp}/trunc.pt --out {tmp}/g.json", "not an S4G checkpoint"),
    ("checkpoint-wrong-kind", "detect {inp}/cloud.npy --checkpoint {inp}/kind.pt --out {tmp}/g.json", "not an S4G checkpoint"),
    ("checkpoint-missing", "detect {inp}/cloud.npy --checkpoint {inp}/none.pt --out {tmp}/g.json", "does not exist"),
    ("clear-checkpoint-truncated", "clear --objects 1 --checkpoint {inp}/trunc.pt --report {tmp}/t.json", "not an S4G checkpoint"),
    ("evaluate-baseline-wrong-kind", "evaluate --scenes 1 --seed 100 --methods gpd12 --baseline-dir {inp} --report {tmp}/e.json",
     "not a GPD/PointNetGPD checkpoint"),
    ("train-init-truncated", "train --data {data} --config {inp}/tiny.yaml --out {tmp}/m.pt --init {inp}/trunc.pt",
     "is not an `s4g-drake train` checkpoint"),
    ("train-resume-truncated-state", "train --data {data} --config {inp}/tiny.yaml --out {inp}/resumed.pt --resume",
     "is not a training state"),
    ("training-report-checkpoint-truncated", "training-report --checkpoint {inp}/trunc.pt --runs {inp} --out {tmp}/rep",
     "is not a torch checkpoint"),
    # objects: the user's scale obeyed, objects that cannot be used named
    ("objects-too-big-at-the-given-scale", "scene --objects 1 --objects-from {inp}/plank --objects-scale 1 --out {tmp}/s",
     "object 'plank' (5 x 20 x 1000 cm) is too big for the bin (40 x 60 cm inside)"),
    ("objects-vanish-at-the-guessed-scale", "scene --objects 1 --objects-from {inp}/plank --out {tmp}/s",
     ("object 'plank'", "vanishes once scaled: 10 x 0.2 x 0.05 mm")),
    ("objects-1m-cube", "scene --objects 1 --objects-from {inp}/cube --out {tmp}/s", "object 'cube' (100 x 100 x 100 cm) is too big"),
    ("clear-objects-1m-cube", "clear --method antipodal --objects 1 --objects-from {inp}/cube --report {tmp}/t.json", "object 'cube'"),
    ("generate-objects-1m-cube", "generate --objects {inp}/cube --out {tmp}/data --scenes 1", "object 'cube'"),
    ("evaluate-objects-1m-cube", "evaluate --scenes 1 --seed 100 --methods antipodal --objects-from {inp}/cube --report {tmp}/e.json",
     "object 'cube'"),
    ("objects-empty-folder", "scene --objects-from {inp}/folder --out {tmp}/s", "no meshes"),
    ("objects-garbage-mesh", "scene --objects-from {inp}/garbage --out {tmp}/s", "broken.obj"),
    ("objects-missing-folder", "scene --objects-from {tmp}/missing --out {tmp}/s", "object folder not found"),
    # seeds, counts, noise levels, methods
    ("scene-negative-seed", "scene --seed -1 --out {tmp}/s", "expected a seed (an integer >= 0), got -1"),
    ("clear-negative-seed", "clear --seed -1 --report {tmp}/t.json", "expected a seed (an integer >= 0), got -1"),
    ("evaluate-negative-seed", "evaluate --scenes 1 --seed -1 --report {tmp}/e.json", "expected a seed (an integer >= 0), got -1"),
    ("generate-negative-seed", "generate --out {tmp}/d --scenes 1 --seed -5", "expected a seed (an integer >= 0), got -5"),
    ("train-negative-seed", "train --data {data} --out {tmp}/m.pt --seed -1", "expected a seed (an integer >= 0), got -1"),
    ("scene-zero-objects", "scene --objects 0 --out {tmp}/s", "expected a positive integer, got 0"),
    ("scene-more-objects-than-the-bin", "scene --objects 40 --out {tmp}/s", "the bin holds at most 15"),
    ("clear-more-objects-than-the-set", "clear --method antipodal --objects 14 --objects-from {inp}/block --report {tmp}/t.json",
     "larger than the object set (1 objects)"),
    ("clear-zero-rounds", "clear --rounds 0 --report {tmp}/t.json", "expected a positive integer, got 0"),
    ("generate-zero-scenes", "generate --out {tmp}/d --scenes 0", "expected a positive integer, got 0"),
    ("evaluate-negative-scenes", "evaluate --scenes -2 --seed 100 --report {tmp}/e.json", "expected a positive integer, got -2"),
    ("train-zero-epochs", "train --data {data} --out {tmp}/m.pt --epochs 0", "expected a positive integer, got 0"),
    ("detect-zero-turns", "detect {inp}/cloud.npy --turns 0 --out {tmp}/g.json", "expected a positive integer, got 0"),
    ("scene-negative-noise", "scene --noise-sigma -1 --out {tmp}/s", "expected a finite number >= 0, got -1"),
    ("evaluate-noise-not-numbers", "evaluate --scenes 1 --seed 100 --noise-sigma a,b --report {tmp}/e.json",
     "comma-separated numbers"),
    ("clear-push-allowance-too-big", "clear --method antipodal --objects 1 --push-allowance 0.5 --report {tmp}/t.json",
     "--push-allowance must be between 0 and"),
    ("clear-push-after-beyond-max-idle", "clear --method antipodal --objects 1 --max-idle 2 --push-after 3 --report {tmp}/t.json",
     "--push-after must be from 1 to --max-idle (2), where the round would end first; got 3"),
    ("clear-zero-push-after", "clear --push-after 0 --report {tmp}/t.json", "expected a positive integer, got 0"),
    ("report-push-pair-of-one", "report {inp}/file.json --push-pair {inp}/file.json --out {tmp}/results.md",
     "expected two comma-separated paths, got 1"),
    ("clear-unknown-method", "clear --method magic --report {tmp}/t.json", "unknown method"),
    ("evaluate-unknown-method", "evaluate --scenes 1 --seed 100 --methods s4g,magic --report {tmp}/e.json", "unknown method"),
    ("detect-unknown-precision", "detect {inp}/cloud.npy --precision fp8 --out {tmp}/g.json", "invalid choice: 'fp8'"),
    # datasets and reports
    ("generate-out-holds-something-else", "generate --out {inp}/garbage --scenes 1", "is not empty and holds no dataset"),
    ("train-data-missing", "train --data {tmp}/nodata --out {tmp}/m.pt", "holds no finished scene"),
    ("top-down-not-a-dataset", "top-down {inp}/folder", "holds no finished scenes"),
    ("clear-resume-not-a-report", "clear --method antipodal --objects 1 --report {inp}/file.json --resume", "not a trial report"),
    ("report-not-an-eval-report", "report {inp}/file.json --out {tmp}/results.md", "file.json"),
    ("clear-resume-another-seed", "clear --method antipodal --objects 1 --seed 2 --report {inp}/trial-seed1.json --resume --executor ray",
     "it was run with seed 1 (asked 2)"),
    ("clear-resume-a-round-of-another-seed", "clear --method antipodal --objects 1 --seed 1 --report {inp}/trial-foreign-round.json "
     "--resume --executor ray", "its round 0 was drawn from seed 12345"),
    ("clear-resume-a-round-twice", "clear --method antipodal --objects 1 --seed 1 --rounds 2 --report {inp}/trial-round-twice.json "
     "--resume --executor ray", "it holds round 0 twice"),
    # executors: Ray, its cluster and its workers
    ("clear-ray-not-installed", "clear --method antipodal --objects 1 --report {tmp}/t.json --executor ray {noray}",
     "--executor ray needs Ray, which is not installed: pip install 's4g_drake[ray]'"),
    ("evaluate-ray-not-installed", "evaluate --scenes 1 --seed 100 --report {tmp}/e.json --executor ray {noray}",
     "--executor ray needs Ray, which is not installed"),
    ("generate-ray-not-installed", "generate --out {tmp}/d --scenes 1 --executor ray {noray}", "--executor ray needs Ray, which is not installed"),
    ("clear-address-unreachable", "clear --method antipodal --objects 1 --report {tmp}/t.json --executor ray --address 127.0.0.1:1",
     "--address 127.0.0.1:1: no Ray cluster answers there (Connection refused)"),
    ("evaluate-address-unreachable", "evaluate --scenes 1 --seed 100 --report {tmp}/e.json --executor ray --address 127.0.0.1:1",
     "no Ray cluster answers there"),
    ("generate-address-unreachable", "generate --out {tmp}/d --scenes 1 --executor ray --address ray://127.0.0.1:1",
     "--address ray://127.0.0.1:1: no Ray cluster answers there"),
    ("clear-address-malformed", "clear --method antipodal --objects 1 --report {tmp}/t.json --executor ray --address nowhere",
     "--address expects host:port, ray://host:port or auto, got 'nowhere'"),
    ("clear-address-without-ray", "clear --method antipodal --objects 1 --report {tmp}/t.json --address 127.0.0.1:6379",
     "--address names a Ray cluster: it needs --executor ray"),
    ("clear-zero-workers", "clear --executor ray --workers 0 --report {tmp}/t.json", "expected a positive integer, got 0"),
    ("evaluate-zero-workers", "evaluate --scenes 1 --seed 100 --executor ray --workers 0 --report {tmp}/e.json",
     "expected a positive integer, got 0"),
    ("generate-zero-workers", "generate --out {tmp}/d --scenes 1 --executor ray --workers 0", "expected a positive integer, got 0"),
    ("clear-workers-without-ray", "clear --method antipodal --objects 1 --workers 2 --report {tmp}/t.json",
     "--workers 2 sets how many Ray tasks run at once: it needs --executor ray"),
    ("clear-replay-on-ray", "clear --method antipodal --objects 1 --report {tmp}/t.json --html {tmp}/r.html --executor ray",
     "--html records the rounds in this process: it needs --executor serial"),
]


@pytest.fixture
def read_only(tmp_path):
    """A folder no one can write in (chattr +i as root), emptied of nothing; restored afterwards."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0 and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("root without chattr: no folder is read-only to it")
    yield folder
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(folder)], check=True)
    folder.chmod(0o755)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """Every input file the rows name, good and bad."""
    root = tmp_path_factory.mktemp("inputs")
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(0.3, 0.7, 4000), rng.uniform(-0.2, 0.2, 4000), np.zeros(4000)])
    box = rng.uniform([0.45, -0.03, 0.0], [0.55, 0.03, 0.08], (2000, 3))
    cloud = np.concatenate([table, box])
    np.save(root / "cloud.npy", cloud)
    np.save(root / "high.npy", cloud + [0.0, 0.0, 5.0])
    np.save(root / "millimetres.npy", 1000 * cloud)
    np.save(root / "room.npy", np.concatenate([cloud, rng.uniform(-5, 5, (500, 3))]))
    np.save(root / "tilted.npy", cloud[:, [2, 1, 0]] + [0.5, 0.0, 0.0])
    np.save(root / "empty.npy", np.zeros((0, 3)))
    np.save(root / "nan.npy", np.where(rng.random((100, 3)) < 0.1, np.nan, 0.5))
    np.save(root / "inf.npy", np.full((100, 3), np.inf))
    np.save(root / "flat.npy", cloud[:, :2])
    np.save(root / "object.npy", np.array([{"points": 1}], dtype=object), allow_pickle=True)
    _truncate(root / "cloud.npy", root / "trunc.npy")
    for kind in (".ply", ".pcd"):
        open3d.io.write_point_cloud(str(root / f"cloud{kind}"), open3d.geometry.PointCloud(open3d.utility.Vector3dVector(cloud)))
        _truncate(root / f"cloud{kind}", root / f"trunc{kind}")
        (root / f"text{kind}").write_text("x y z\n0.1 0.2 0.3\n")
    (root / "text.npy").write_text("0.1 0.2 0.3\n")
    (root / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                                    "property float z\nend_header\n")
    (root / "file.txt").write_text("not a folder")
    (root / "file.json").write_text('{"not": "a report"}')
    (root / "trial.json").write_text('{"rounds": 3}')
    (root / "folder").mkdir()
    (root / "garbage").mkdir()
    (root / "garbage" / "broken.obj").write_bytes(b"\x00\xff garbage \x13")
    for name, size in (("plank", (10.0, 0.2, 0.05)), ("cube", (1.0, 1.0, 1.0)), ("block", (0.06, 0.04, 0.03))):
        (root / name).mkdir()
        trimesh.creation.box(size).export(root / name / f"{name}.stl")
    (root / "tiny.yaml").write_text(TINY_NETWORK)
    _tiny_checkpoint(root / "tiny.pt", root / "tiny.yaml")
    _truncate(root / "tiny.pt", root / "trunc.pt")
    torch.save({"kind": "gpd3", "model": {}}, root / "kind.pt")
    shutil.copy(root / "tiny.pt", root / "gpd12.pt")
    (root / "resumed.state.pt").write_bytes((root / "tiny.pt").read_bytes()[:1000])
    _trial_reports(root)
    return root


def _trial_reports(root: Path) -> None:
    """A one-round trial report of `clear --method antipodal --objects 1 --seed 1`, and two whose rounds are not its seed's."""
    round_0 = RoundResult(0, scene_seed(1, 0), 1, 0, (), 1.0, 1.0, (), (), "test", (("cylinder_001", "cylinder", False),))
    opts = TrialOptions(rounds=1, objects=1, seed=1, method="antipodal")
    report = build_report(opts, [round_0], None, "test", load_workcell_config(), default_library())
    (root / "trial-seed1.json").write_text(json.dumps(report))
    foreign = report | {"per_round": [report["per_round"][0] | {"seed": 12345}]}
    (root / "trial-foreign-round.json").write_text(json.dumps(foreign))
    (root / "trial-round-twice.json").write_text(json.dumps(report | {"per_round": report["per_round"] * 2}))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("dataset") / "data", scenes=2)


def _truncate(source: Path, target: Path) -> None:
    data = source.read_bytes()
    target.write_bytes(data[: len(data) // 2])


def _tiny_checkpoint(path: Path, config: Path) -> None:
    import dataclasses

    from s4g_drake.network.config import load_network_config
    from s4g_drake.network.model import S4GNet

    network = load_network_config(str(config))
    torch.save({"model": S4GNet(network).state_dict(), "network_config": dataclasses.asdict(network), "thresholds": [4.0]}, path)


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under `root` (the object cache's home left out): a file's bytes, a folder's None."""
    return {str(p.relative_to(root)): None if p.is_dir() else p.read_bytes()
            for p in root.rglob("*") if "home" not in p.relative_to(root).parts}


def _run(argv: list[str], capsys) -> tuple[int, str]:
    """main's exit status (argparse's too) and its stderr."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [pytest.param(argv, message, id=name) for name, argv, message in ROWS])
def test_a_bad_input_is_refused_before_any_work(argv, message, inputs, dataset, tmp_path, capsys, monkeypatch, request):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    ro = request.getfixturevalue("read_only") if "{ro}" in argv else None
    if "{noray}" in argv:
        monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    before = _tree(tmp_path), _tree(inputs), _tree(dataset)
    code, err = _run(shlex.split(argv.format(tmp=tmp_path, ro=ro, inp=inputs, data=dataset, noray="")), capsys)
    last = err.strip().splitlines()[-1] if err.strip() else ""
    assert code == 2, err
    assert "error:" in last and all(part in last for part in ((message,) if isinstance(message, str) else message)), err
    assert "Traceback" not in err
    assert (_tree(tmp_path), _tree(inputs), _tree(dataset)) == before, "the command left something behind"


def test_every_command_declares_its_output_paths():
    commands = next(a for a in build_parser()._actions if a.dest == "command").choices
    assert set(OUTPUTS) == set(commands)
    for command, outputs in OUTPUTS.items():
        destinations = {a.dest for a in commands[command]._actions}
        assert {name for name, _ in outputs} <= destinations, command


def test_each_row_is_named_once_and_listed_in_the_docs():
    names = [name for name, _, _ in ROWS]
    listed = (REPO_ROOT / "docs" / "reliability.md").read_text()
    assert len(names) == len(set(names))
    assert [name for name in names if f"| `{name}` |" not in listed] == []


@pytest.mark.parametrize("cloud, message", [("high.npy", "from the camera"), ("millimetres.npy", "looks like millimetres"),
                                            ("room.npy", "more than a tabletop"), ("tilted.npy", "tilted")])
def test_an_implausible_cloud_is_warned_about_and_still_detected(cloud, message, inputs, tmp_path, capsys):
    out = tmp_path / "g.json"
    code, err = _run(["detect", str(inputs / cloud), "--checkpoint", str(inputs / "tiny.pt"), "--out", str(out)], capsys)
    assert code == 0 and out.is_file()
    assert any(line.startswith("s4g-drake: warning:") and message in line for line in err.splitlines()), err


def test_missing_output_folders_are_made_when_written(inputs, tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "grasps.json"
    check_output(tmp_path / "other" / "eval.json", "--report")
    assert not (tmp_path / "other").exists()
    code, err = _run(["detect", str(inputs / "cloud.npy"), "--checkpoint", str(inputs / "tiny.pt"), "--out", str(out)], capsys)
    assert code == 0 and out.is_file(), err
    assert not list(tmp_path.rglob(".*tmp*"))


def test_the_plane_is_removed_unless_kept(inputs, tmp_path, capsys, monkeypatch):
    from s4g_drake.grasping import detector as module

    seen, real = [], module.S4GDetector.detect

    def spy(self, points, *args, **kwargs):
        seen.append(len(points))
        return real(self, points, *args, **kwargs)

    monkeypatch.setattr(module.S4GDetector, "detect", spy)
    argv = ["detect", str(inputs / "cloud.npy"), "--checkpoint", str(inputs / "tiny.pt"), "--out", str(tmp_path / "g.json")]
    assert _run(argv, capsys)[0] == 0 and _run(argv + ["--keep-plane"], capsys)[0] == 0
    above = int((np.load(inputs / "cloud.npy")[:, 2] > PLANE_DISTANCE).sum())  # the box but its bottom 5 mm
    assert seen[1] == 6000 and abs(seen[0] - above) <= 10
