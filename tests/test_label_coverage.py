"""Label coverage by stage: each stage keeps a subset of the one before, and neighbours take grasps away."""

import numpy as np
import pytest

from s4g_drake.cli import main
from s4g_drake.clearing.trials import TrialError, workcell_record
from s4g_drake.reports.label_coverage import (
    RESTING_COVERAGE, STAGES, clutter_coverage, coverage_report, format_coverage, format_left, left_report,
    resting_coverage, resting_poses,
)
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects import default_library
from s4g_drake.world.objects.shapes import RIM_FAMILIES

CONFIG = WorkcellConfig()


def _cylinder():
    return next(o for o in default_library() if o.name == "cylinder_001")


def _standing(obj, y: float) -> np.ndarray:
    """The object upright on the bin floor at (bin centre x, y)."""
    pose = np.eye(4)
    pose[:3, 3] = [CONFIG.bin.center_xy[0], y, CONFIG.bin.floor_z - obj.load_mesh().bounds[0, 2] + 1e-4]
    return pose


def test_an_object_alone_keeps_grasps_at_every_stage_and_no_neighbour_takes_any():
    obj = _cylinder()
    (row,) = clutter_coverage([obj], _standing(obj, 0.0)[None], CONFIG, np.random.default_rng(0))
    assert row.name == "cylinder_001" and row.family == "cylinder"
    assert all(a >= b for a, b in zip(row.kept, row.kept[1:])), "each stage keeps a subset of the one before"
    assert all(row.covered(stage) for stage in STAGES)
    kept = dict(zip(STAGES, row.kept))
    assert kept["clutter"] == kept["workcell"], "with no other object the clutter stage removes nothing"


def _trial(names, poses, delivered) -> dict:
    """A `clear` report of one round whose only detection logged `poses` of `names`."""
    record = {"index": 0, "kind": "grasp", "outcome": "no_grasp", "scene_objects": list(names),
              "scene_poses": np.asarray(poses).tolist()}
    drawn = [{"name": n, "family": n.split("_")[0], "delivered": d} for n, d in zip(names, delivered)]
    return {"method": "oracle", "seed": 0, "workcell": workcell_record(CONFIG), "attempt_log": [record],
            "per_round": [{"objects_drawn": drawn}]}


def test_the_objects_a_round_left_keep_their_grasps_per_stage_and_say_where_they_lie():
    """A cylinder left standing in the bin keeps grasps at every stage; one dropped beside the bin is
    outside the clutter area; a delivered one is not listed."""
    obj = _cylinder()
    beside = _standing(obj, 0.0)
    beside[0, 3] -= 0.5  # on the table, beyond the bin's -x wall
    delivered = next(o for o in default_library() if o.name == "cylinder_000")
    trial = _trial([obj.name, delivered.name, obj.name], [_standing(obj, 0.0), _standing(delivered, 0.1), beside],
                   [False, True, False])
    report = left_report(trial, default_library(), CONFIG)
    assert [(row["name"], row["inside"]) for row in report["left"]] == [(obj.name, True), (obj.name, False)]
    assert all(report["left"][0]["kept"][stage] > 0 for stage in STAGES)
    assert "outside" in format_left(report) and "cylinder_001" in format_left(report)


def test_left_objects_of_another_workcell_or_object_set_are_refused_before_any_work():
    obj = _cylinder()
    trial = _trial([obj.name], [_standing(obj, 0.0)], [False])
    with pytest.raises(TrialError, match="another workcell"):
        left_report(trial | {"workcell": {}}, default_library(), CONFIG)
    with pytest.raises(TrialError, match=r"objects \['cylinder_001'\] are not in the object set"):
        left_report(trial, [o for o in default_library() if o.name != obj.name], CONFIG)
    with pytest.raises(TrialError, match="not a `clear` report"):
        left_report({"per_round": []}, default_library(), CONFIG)


def test_resting_and_left_together_are_refused(tmp_path, capsys):
    assert main(["label-coverage", "--resting", "--left", str(tmp_path / "trial.json")]) == 2
    assert "two different reports" in capsys.readouterr().err


def test_a_neighbour_standing_close_takes_grasps_away():
    obj = _cylinder()
    radius = obj.load_mesh().bounds[1, 0]
    alone, = clutter_coverage([obj], _standing(obj, 0.0)[None], CONFIG, np.random.default_rng(0))
    pair = clutter_coverage([obj, obj], np.stack([_standing(obj, -radius - 0.003), _standing(obj, radius + 0.003)]), CONFIG,
                            np.random.default_rng(0))
    for row in pair:
        kept = dict(zip(STAGES, row.kept))
        assert kept["clutter"] < kept["workcell"], "grasps whose fingers pass through the neighbour are gone"
        assert kept["clutter"] < dict(zip(STAGES, alone.kept))["clutter"]


def test_the_report_counts_objects_per_family_and_stage():
    library = [o for o in default_library() if o.name in ("cylinder_001", "box_000")]
    report = coverage_report(library, 2, 1, 0, CONFIG)
    assert report["covered"]["objects"] == 2 and sorted(report["families"]) == ["box", "cylinder"]
    assert [report["covered"][s] for s in STAGES] == sorted((report["covered"][s] for s in STAGES), reverse=True)
    assert {o["name"] for o in report["per_object"]} == {"cylinder_001", "box_000"}
    assert report["workcell"]["bin"]["inner_size"] == CONFIG.bin.inner_size
    lines = format_coverage(report).splitlines()
    assert lines[1].split() == ["family", "objects", *STAGES, "swept"] and lines[-1].split()[:2] == ["all", "2"]
    assert report["covered"]["swept"] == sum(o["swept"] for o in report["per_object"])


def test_more_objects_than_the_set_get_one_clear_error(capsys):
    assert main(["label-coverage", "--objects", "99", "--rounds", "1"]) == 2
    assert "99 objects asked for but the set holds 52" in capsys.readouterr().err


def test_zero_rounds_are_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit):
        main(["label-coverage", "--rounds", "0"])
    assert "expected a positive integer" in capsys.readouterr().err


def _one_per_family():
    library = default_library()
    return [next(o for o in library if o.family == family) for family in dict.fromkeys(o.family for o in library)]


def _assert_resting_rule(objects):
    """Each object keeps a label in RESTING_COVERAGE of its common resting poses; a rim family (bowl, plate),
    graspable only at its rim, in its upright pose, the likeliest (upside down no parallel hand holds it)."""
    for obj in objects:
        row = resting_coverage(obj, CONFIG)
        assert len(row.labels) >= 1 and sum(row.probabilities) > 0
        if obj.family in RIM_FAMILIES:
            assert row.labels[0] > 0 and row.probabilities[0] >= 0.5, (obj.name, row.probabilities, row.labels)
        else:
            assert row.fraction >= RESTING_COVERAGE, (obj.name, row.probabilities, row.labels)


def test_one_object_of_each_family_keeps_labels_in_its_resting_poses_alone_in_the_bin():
    """The committed caches, judged alone in the bin: the first object of every family (all of them: -m slow)."""
    _assert_resting_rule(_one_per_family())


@pytest.mark.slow
def test_every_default_object_keeps_labels_in_its_resting_poses_alone_in_the_bin():
    _assert_resting_rule(default_library())


def test_the_resting_poses_are_the_common_ones_placed_on_the_bin_floor():
    obj = _cylinder()
    poses, probabilities = resting_poses(obj, CONFIG)
    assert 2 <= len(poses) <= 3 and np.all(np.diff(probabilities) <= 1e-12) and probabilities.min() >= 0.05
    for X in poses:
        lowest = (obj.load_mesh().vertices @ X[:3, :3].T + X[:3, 3])[:, 2].min()
        assert lowest == pytest.approx(CONFIG.bin.floor_z, abs=1e-6)
        np.testing.assert_allclose(X[:2, 3], CONFIG.bin.center_xy, atol=0.05)
