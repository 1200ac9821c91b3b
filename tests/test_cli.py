"""`s4g-drake scene`: the files it writes, and one clear error for each bad input."""

import json

import numpy as np
import pytest

from s4g_drake.cli import main


def test_scene_writes_plain_numpy_and_json_and_a_replay(tmp_path, capsys):
    out, html = tmp_path / "scene", tmp_path / "replay.html"
    assert main(["scene", "--objects", "3", "--seed", "0", "--out", str(out), "--html", str(html)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("scene seed=0: ") and "\n" not in line
    with np.load(out / "scene.npz") as data:
        assert data["object_poses"].shape[1:] == (4, 4)
        assert data["complete_points"].shape[1] == 3
        assert len(data["complete_ids"]) == len(data["complete_points"])
        assert len(data["viewed_ids"]) == len(data["viewed_points"]) > 1000
        assert data["depth"].shape == (424, 512)
        assert data["camera_pose"].shape == (4, 4)
        n_objects = len(data["object_poses"])
    meta = json.loads((out / "scene.json").read_text())
    assert meta["seed"] == 0 and meta["intrinsics"]["width"] == 512
    assert len(meta["object_names"]) == n_objects >= 1
    page = html.read_text()
    assert "<html" in page.lower() and "meshcat" in page.lower()
    assert not list(out.glob(".*tmp*"))


def _error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("count", ["0", "-3", "two"])
def test_non_positive_object_count_is_an_argument_error(tmp_path, capsys, count):
    err = _error(capsys, ["scene", "--objects", count, "--out", str(tmp_path / "s")])
    assert "positive integer" in err
    assert not (tmp_path / "s").exists()


def _user_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("s4g-drake: error:") and "Traceback" not in err
    return err


def test_more_objects_than_the_bin_holds(tmp_path, capsys):
    err = _user_error(capsys, ["scene", "--objects", "40", "--out", str(tmp_path / "s")])
    assert "bin holds at most 15" in err
    assert not (tmp_path / "s").exists()


def test_unknown_object_folder(tmp_path, capsys):
    err = _user_error(capsys, ["scene", "--objects-from", str(tmp_path / "missing"), "--out", str(tmp_path / "s")])
    assert "missing" in err
    assert not (tmp_path / "s").exists()


def test_unreadable_mesh_in_the_object_folder(tmp_path, capsys):
    folder = tmp_path / "objects"
    folder.mkdir()
    (folder / "broken.obj").write_bytes(b"\x00\xff garbage \x13")
    err = _user_error(capsys, ["scene", "--objects-from", str(folder), "--out", str(tmp_path / "s")])
    assert "broken.obj" in err
    assert not (tmp_path / "s").exists()


def test_out_that_is_a_file(tmp_path, capsys):
    path = tmp_path / "file"
    path.write_text("x")
    err = _user_error(capsys, ["scene", "--out", str(path)])
    assert "not a folder" in err
    assert path.read_text() == "x"


def test_scene_from_a_user_folder_in_millimetres(tmp_path, capsys, monkeypatch):
    import trimesh

    monkeypatch.setenv("HOME", str(tmp_path))
    folder = tmp_path / "mine"
    folder.mkdir()
    trimesh.creation.box((60.0, 40.0, 30.0)).export(folder / "block.stl")
    out = tmp_path / "scene"
    argv = ["scene", "--objects", "2", "--objects-from", str(folder), "--objects-scale", "0.001", "--out", str(out)]
    assert main(argv) == 0
    assert "s4g-drake: note: convex pieces per object (decomposed -> kept, volume added by merging): block 1 -> 1 (+0.0 %)" \
        in capsys.readouterr().err
    with np.load(out / "scene.npz") as data:
        points = data["complete_points"][data["complete_ids"] == 0]
        pose = data["object_poses"][0]
    local = (points - pose[:3, 3]) @ pose[:3, :3]
    np.testing.assert_allclose(np.ptp(local, axis=0), [0.06, 0.04, 0.03], atol=2e-3)
    assert json.loads((out / "scene.json").read_text())["object_names"] == ["block", "block"]
