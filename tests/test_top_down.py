"""The Fig. 4 recall curve on a tiny hand-made dataset with known approach angles."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from s4g_drake.dataset.store import SCENES_DIR, DatasetError, DatasetStore, scene_name
from s4g_drake.reports.top_down import (UNRECORDED, FamilyCoverage, approach_angles, approach_histogram, format_curve,
                                graspable_fractions, object_min_angles, plot_top_down)


def pose_at(angle_deg: float) -> np.ndarray:
    """A grasp pose whose approach (x) is `angle_deg` from straight down, tilted towards +x."""
    a = np.radians(angle_deg)
    x = np.array([np.sin(a), 0.0, -np.cos(a)])
    y = np.array([0.0, 1.0, 0.0])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    return pose


def write_scene_files(folder: Path, density: str, n_objects: int, grasps: list[tuple[int, float]],
                      families: list[str] | None = None) -> dict:
    """scene.npz and scene.json in the dataset layout; `grasps` is (owner, approach angle) pairs."""
    poses = np.array([pose_at(angle) for _, angle in grasps], np.float32).reshape(-1, 4, 4)
    np.savez_compressed(folder / "scene.npz", object_poses=np.tile(np.eye(4), (n_objects, 1, 1)), grasp_poses=poses,
                        grasp_scores=np.ones(len(grasps), np.float32), grasp_owner=np.array([o for o, _ in grasps], np.int16))
    meta = {"density": density, "object_names": [f"obj_{i}" for i in range(n_objects)]}
    if families is not None:
        meta["object_families"] = families
    (folder / "scene.json").write_text(json.dumps(meta))
    return {"objects": n_objects, "density": density, "grasps": len(grasps)}


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """Two finished scenes and one unfinished folder (no done marker) that must be ignored."""
    root = tmp_path / "data"
    store = DatasetStore(root)
    store.open({"seed": 0})
    # simple: object 0 at 10°/50°, object 1 at 40°, object 2 only from below (120°): not viable within 90°
    store.write_scene(0, lambda f: write_scene_files(f, "simple", 3, [(0, 10.0), (0, 50.0), (1, 40.0), (2, 120.0)]))
    # dense: object 0 at 70°, object 1 at 20° and 5°
    store.write_scene(1, lambda f: write_scene_files(f, "dense", 2, [(0, 70.0), (1, 20.0), (1, 5.0)]))
    unfinished = root / SCENES_DIR / scene_name(2)
    unfinished.mkdir()
    write_scene_files(unfinished, "dense", 1, [(0, 1.0)])
    return root


def test_approach_angles_and_histogram():
    angles = approach_angles(np.array([pose_at(a) for a in (0.0, 20.0, 89.0, 135.0)]))
    np.testing.assert_allclose(angles, [0.0, 20.0, 89.0, 135.0], atol=1e-6)
    np.testing.assert_array_equal(approach_histogram(angles), [1, 1, 0, 0, 0, 1])
    np.testing.assert_array_equal(object_min_angles(np.array([30.0, 10.0, 50.0]), np.array([1, 1, 0]), 3), [50.0, 10.0, np.inf])


def test_known_fractions(dataset: Path):
    curve = graspable_fractions(dataset)
    assert curve.thresholds_deg == (15.0, 30.0, 45.0, 60.0, 75.0, 90.0)
    assert list(curve.by_density) == ["simple", "dense"]
    simple, dense, overall = curve.by_density["simple"], curve.by_density["dense"], curve.overall
    assert (simple.scenes, simple.objects, simple.viable_objects, simple.grasps) == (1, 3, 2, 4)
    assert (dense.scenes, dense.objects, dense.viable_objects, dense.grasps) == (1, 2, 2, 3)
    assert (overall.scenes, overall.objects, overall.viable_objects, overall.grasps) == (2, 5, 4, 7)
    np.testing.assert_allclose(simple.fractions, [0.5, 0.5, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(dense.fractions, [0.5, 0.5, 0.5, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(overall.fractions, [0.5, 0.5, 0.75, 0.75, 1.0, 1.0])
    np.testing.assert_array_equal(simple.histogram, [1, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(dense.histogram, [1, 1, 0, 0, 1, 0])
    assert json.loads(json.dumps(curve.as_dict()))["curves"]["overall"]["graspable"] == [2, 2, 3, 3, 4, 4]


def test_text_and_plot(dataset: Path, tmp_path: Path):
    curve = graspable_fractions(dataset)
    lines = format_curve(curve).splitlines()
    assert [line.split()[0] for line in lines[1:4]] == ["simple", "dense", "overall"]
    assert lines[5] == "label coverage:"
    assert "75.00%" in lines[3]
    path = plot_top_down(curve, tmp_path / "figs" / "top_down.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(path.parent.glob(".*tmp*"))


def test_folder_without_scenes(tmp_path: Path):
    with pytest.raises(DatasetError, match="no finished scenes"):
        graspable_fractions(tmp_path)


def test_label_coverage_by_family(tmp_path: Path):
    """Objects without any viable grasp count against their family, whatever the approach of the others."""
    store = DatasetStore(tmp_path / "data")
    store.open({"seed": 0})
    store.write_scene(0, lambda f: write_scene_files(f, "simple", 3, [(0, 10.0), (1, 120.0)], ["fruit", "box", "box"]))
    store.write_scene(1, lambda f: write_scene_files(f, "simple", 1, [(0, 30.0)]))
    curve = graspable_fractions(tmp_path / "data")
    assert curve.by_family == {UNRECORDED: FamilyCoverage(1, 1), "box": FamilyCoverage(2, 1), "fruit": FamilyCoverage(1, 1)}
    assert curve.by_family["box"].fraction == 0.5
    assert json.loads(json.dumps(curve.as_dict()))["families"]["box"] == {"objects": 2, "viable_objects": 1, "fraction": 0.5}
    rows = {line.split()[0]: line.split()[1:] for line in format_curve(curve).split("label coverage:")[1].splitlines()[2:]}
    assert rows["box"] == ["2", "1", "(", "50.0%)"]


def test_family_list_must_match_the_objects(tmp_path: Path):
    store = DatasetStore(tmp_path / "data")
    store.open({"seed": 0})
    store.write_scene(0, lambda f: write_scene_files(f, "simple", 2, [(0, 10.0)], ["fruit"]))
    with pytest.raises(DatasetError, match="1 object families for 2 objects"):
        graspable_fractions(tmp_path / "data")
