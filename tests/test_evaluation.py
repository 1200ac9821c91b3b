"""Held-out grasp-quality evaluation: judging, seeds, the report's shape, a failing method."""

import hashlib
import json

import numpy as np
import pytest
import trimesh

from s4g_drake import REPO_ROOT
from s4g_drake.clearing.trials import git_commit, workcell_record
from s4g_drake.cli import main
from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.judge import judge_grasps
from s4g_drake.grasping import selection
from s4g_drake.grasping.methods import DEFAULT_CHECKPOINT
from s4g_drake.grasping.proposer import DetectionTiming
from s4g_drake.grasping.selection import SelectionPolicy
from s4g_drake.reports.evaluation import EvaluationError, HeldOutScene, check_seed, evaluate, scene_bootstrap_ci
from s4g_drake.world.config import WorkcellConfig, load_workcell_config
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.scene_record import TABLE_ID

BOX = (0.04, 0.06, 0.08)


def _box_scene() -> GraspEvaluator:
    """A 4 × 6 × 8 cm box standing on a table patch, sampled densely with outward normals."""
    rng = np.random.default_rng(0)
    box = trimesh.creation.box(BOX)
    box.apply_translation([0, 0, BOX[2] / 2])
    points, faces = trimesh.sample.sample_surface_even(box, 6000, seed=1)
    table = np.column_stack([rng.uniform(-0.15, 0.15, (8000, 2)), np.zeros(8000)])
    table = table[(np.abs(table[:, 0]) > BOX[0] / 2) | (np.abs(table[:, 1]) > BOX[1] / 2)]
    cloud = np.vstack([points, table])
    normals = np.vstack([box.face_normals[faces], np.tile([0, 0, 1.0], (len(table), 1))])
    ids = np.concatenate([np.zeros(len(points), int), np.full(len(table), TABLE_ID)])
    return GraspEvaluator(cloud, normals, ids)


def _top_down(xyz, closing=(1.0, 0.0, 0.0)) -> np.ndarray:
    """A grasp pose approaching straight down, closing along `closing`."""
    x, y = np.array([0.0, 0.0, -1.0]), np.asarray(closing, float)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = xyz
    return pose


def _grasps(*poses) -> GraspArray:
    return GraspArray(np.array(poses), np.ones(len(poses)), np.full(len(poses), 0.068))


def test_a_perfect_grasp_scores_one_and_is_collision_free():
    judged = judge_grasps(_box_scene(), _grasps(_top_down([0, 0, BOX[2] + 0.01])))
    assert judged.antipodal[0] == pytest.approx(1.0, abs=0.02)
    assert judged.collision_free[0]


def test_a_grasp_through_the_box_scores_zero_and_collides():
    # Closing across the 6 cm side at 3 cm depth puts the palm inside the box.
    judged = judge_grasps(_box_scene(), _grasps(_top_down([0, 0, BOX[2] - 0.03], closing=(0, 1.0, 0))))
    assert judged.antipodal[0] == 0.0
    assert not judged.collision_free[0]


def test_a_colliding_grasp_on_one_object_keeps_its_antipodal_score_unmasked():
    box = trimesh.creation.box(BOX)
    points, faces = trimesh.sample.sample_surface_even(box, 6000, seed=1)
    alone = GraspEvaluator(points, box.face_normals[faces], np.zeros(len(points), int))  # no table under it
    judged = judge_grasps(alone, _grasps(_top_down([0, 0, BOX[2] / 2 + 0.01]), _top_down([0, 0, BOX[2] / 2 - 0.005])))
    assert judged.unmasked[0] == pytest.approx(judged.antipodal[0]) == pytest.approx(1.0, abs=0.02)
    assert not judged.collision_free[1] and judged.antipodal[1] == 0.0  # the palm dips 5 mm into the box's top
    assert judged.unmasked[1] == pytest.approx(1.0, abs=0.02)


def test_a_grasp_of_empty_air_is_not_antipodal():
    judged = judge_grasps(_box_scene(), _grasps(_top_down([0.5, 0.5, 0.3])))
    assert judged.antipodal[0] == judged.unmasked[0] == 0.0 and judged.collision_free[0]


def test_training_seeds_are_refused():
    with pytest.raises(EvaluationError, match="training data"):
        check_seed(1000, [1000])
    check_seed(5000, [1000, None])


class _Fixed:
    """A proposer returning given grasps; raises on the scene seeds in `fail_on`."""

    min_quality = 0.0

    def __init__(self, poses: list[np.ndarray], fail_on: tuple[int, ...] = ()):
        self.poses, self.fail_on, self.timing = poses, fail_on, DetectionTiming()
        self.current = -1

    def propose(self, points, camera_position, workspace):
        if self.current in self.fail_on:
            raise ValueError("bad scene")
        return _grasps(*self.poses), points


def _scenes(judge: GraspEvaluator, seeds, cloud: np.ndarray, proposer: _Fixed):
    for seed in seeds:
        proposer.current = seed
        yield HeldOutScene(seed, "simple", 1, {0.0: cloud}, np.array([0.0, 0.0, 1.0]), judge)


def test_report_has_the_fixed_keys_and_counts_failures():
    judge = _box_scene()
    cloud = np.random.default_rng(2).uniform(-0.02, 0.02, (500, 3)) + [0, 0, 0.04]
    good = _top_down([0, 0, BOX[2] + 0.01])
    proposer = _Fixed([good], fail_on=(2,))
    errors = []
    config = WorkcellConfig()  # its bin and table lie away from this box on z = 0, so they reject nothing
    report = evaluate({"fixed": proposer}, _scenes(judge, [1, 2, 3], cloud, proposer), [0.0], config,
                      on_error=lambda name, seed, e: errors.append((name, seed)))
    entry = report["fixed"]["0"]
    assert {"antipodal_mean", "collision_free_rate", "scenes", "time_ms"} <= entry.keys()
    assert entry["scenes"] == 2 and entry["failures"] == 1 and errors == [("fixed", 2)]
    assert entry["by_density"]["simple"]["scenes"] == 2
    assert entry["grasps"] == 2 and entry["antipodal_mean"] > 0.95 and entry["collision_free_rate"] == 1.0
    assert entry["collision_free_ci95"] == [1.0, 1.0]  # two identical scenes: nothing to resample
    assert entry["antipodal_ci95"][0] == pytest.approx(entry["antipodal_mean"])


def test_the_harness_prefers_each_methods_grasps_in_view_unless_told_otherwise():
    """The visibility scene's two executable grasps (tests/test_visibility.py): with the preference, the default,
    only the one whose hand stays in view is judged."""
    from tests.test_visibility import _box_and_bar_seen_from_above, _side_and_top_down

    grasps, cloud = _side_and_top_down(), _box_and_bar_seen_from_above()
    proposer = _Fixed(list(grasps.poses))
    judged = {}
    for preference in (True, False):
        report = evaluate({"fixed": proposer}, _scenes(_box_scene(), [1], cloud, proposer), [0.0], WorkcellConfig(),
                          policy=SelectionPolicy(workcell_filter=False, cone_filter=False, align=False, seen_preference=preference))
        judged[preference] = report["fixed"]["0"]["grasps"]
    assert judged == {True: 1, False: 2}


def test_the_scene_bootstrap_resamples_scenes_not_grasps():
    """One scene of 10 zeros and nine of one grasp scoring 1: the pooled mean is 9 / 19."""
    sums, counts = np.array([0.0] + [1.0] * 9), np.array([10] + [1] * 9)
    low, high = scene_bootstrap_ci(sums, counts)
    assert low < 9 / 19 < high
    assert low < 0.2 and high == 1.0  # a resample without the zero scene scores 1; per grasp it could not
    assert scene_bootstrap_ci(sums, counts) == [low, high]  # seeded: a report is reproducible
    narrow = scene_bootstrap_ci(np.tile(sums, 16), np.tile(counts, 16))
    assert narrow[0] < 9 / 19 < narrow[1] and narrow[1] - narrow[0] < (high - low) / 2.5
    assert scene_bootstrap_ci(np.zeros(3), np.zeros(3)) is None


def test_the_evaluate_command_writes_the_fixed_keys_and_the_checkpoint_it_ran(tmp_path):
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--scenes", "1", "--seed", "5000", "--methods", "s4g", "--noise-sigma", "0.003", "--report", str(out)]) == 0
    report = json.loads(out.read_text())
    cell = report["methods"]["s4g"]["0.003"]
    assert {"antipodal_mean", "collision_free_rate", "scenes", "time_ms"} <= set(cell) and cell["scenes"] == 1
    assert report["checkpoints"]["s4g"]["sha256"] == hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    assert report["git_commit"] == git_commit() and report["git_commit"] != ""
    assert report["workcell"] == workcell_record(load_workcell_config()), "Table 1 marks the rows of another bin"
    assert report["seen_preference"] is True and report["cone_filter"] is True
    assert report["align"] is True, "Table 1 judges the clearing's selection, the alignment included"
    assert report["selection"] == selection.settings(SelectionPolicy()) and report["selection"]["centring"] is True


def test_the_evaluate_command_leaves_the_alignment_out_when_told_and_records_the_workcell_it_ran_in(tmp_path):
    out, table = tmp_path / "eval.json", REPO_ROOT / "sims" / "workcell_table.yaml"
    assert main(["evaluate", "--scenes", "1", "--seed", "5000", "--methods", "antipodal", "--noise-sigma", "0.003",
                 "--no-align", "--config", str(table), "--report", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["align"] is False and report["workcell"] == workcell_record(load_workcell_config(table))


def test_the_full_top_10_follows_the_first_tier_with_the_later_tiers_and_counts_grasps_per_scene():
    """The grasp 40° off the cube's seen face (tests/test_selection.py): the first tier holds only its turn
    into the friction cone, the full top-10 the grasp as proposed after it. The counts per scene say so, over
    all scenes and over those of CROWDED objects or more."""
    from s4g_drake.reports.evaluation import CROWDED
    from tests.test_selection import OBLIQUE_CAMERA, _cube_seen_from_the_side, _top_down_grasp, _turned

    cube = trimesh.creation.box((0.04, 0.04, 0.04))
    cube.apply_translation([0, 0, 0.02])
    points, faces = trimesh.sample.sample_surface_even(cube, 6000, seed=1)
    judge = GraspEvaluator(points, cube.face_normals[faces], np.zeros(len(points), int))
    proposer = _Fixed(list(_turned(_top_down_grasp(0.05), 40.0, 0.9).poses))
    cloud = _cube_seen_from_the_side()
    scenes = [HeldOutScene(seed, "simple", n, {0.0: cloud}, OBLIQUE_CAMERA, judge) for seed, n in ((1, 1), (2, CROWDED))]
    entry = evaluate({"fixed": proposer}, iter(scenes), [0.0], WorkcellConfig(), policy=SelectionPolicy(workcell_filter=False))["fixed"]["0"]
    assert (entry["grasps"], entry["grasps_per_scene"], entry["crowded_scenes"], entry["grasps_per_crowded_scene"]) == (2, 1.0, 1, 1.0)
    full = entry["top10"]
    assert (full["grasps"], full["grasps_per_scene"], full["grasps_per_crowded_scene"]) == (4, 2.0, 2.0)
    assert full["antipodal_mean"] < entry["antipodal_mean"], "the grasp as proposed closes at 40° to the faces"
    lone = evaluate({"fixed": proposer}, iter(scenes[:1]), [0.0], WorkcellConfig(), policy=SelectionPolicy(workcell_filter=False))
    assert lone["fixed"]["0"]["crowded_scenes"] == 0 and lone["fixed"]["0"]["grasps_per_crowded_scene"] is None
