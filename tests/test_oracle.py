"""The label oracle: the complete scene's labels as proposals, fed the true poses through GraspPerception."""

import json

import numpy as np
import pytest
import trimesh
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.analysis import Simulator

from s4g_drake.clearing.trials import TrialError, TrialOptions, run_trials
from s4g_drake.cli import main
from s4g_drake.contact.judge import judge_grasps, scene_judge
from s4g_drake.grasping.methods import make_proposer, parse_methods
from s4g_drake.grasping.oracle import LabelOracle
from s4g_drake.grasping.proposer import DetectionTiming, DetectorError
from s4g_drake.systems.perception import POLL_PERIOD, GraspPerception
from s4g_drake.world.cloud_ops import bin_interior, workspace_box
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.objects import default_library

CONFIG = load_workcell_config()


def _resting(name: str) -> tuple:
    """A library object standing on the bin floor at the bin's centre, in its mesh's own orientation."""
    obj = next(o for o in default_library() if o.name == name)
    low = trimesh.load(obj.visual_mesh, force="mesh").bounds[0, 2]
    pose = np.eye(4)
    pose[:3, 3] = [*CONFIG.bin.center_xy, CONFIG.bin.floor_z - low + 0.001]
    return obj, pose


def _cloud(points: np.ndarray) -> PointCloud:
    cloud = PointCloud(len(points), Fields(BaseField.kXYZs))
    cloud.mutable_xyzs()[:] = points.T
    return cloud


def test_the_oracles_grasps_are_viable_on_the_complete_scene():
    obj, pose = _resting("box_003")
    oracle = LabelOracle(CONFIG)
    oracle.observe([obj], pose[None])
    grasps, _ = oracle.propose(np.array([[*CONFIG.bin.center_xy, 0.1]]), np.array([0.0, 0.0, 1.0]), None)
    assert len(grasps) > 10
    assert np.all((grasps.scores > 0) & (grasps.scores <= 1))
    verdict = judge_grasps(scene_judge([obj], pose[None], CONFIG, seed=3), grasps)
    assert verdict.collision_free.mean() > 0.95 and (verdict.antipodal > 0).mean() > 0.95
    lo, hi = bin_interior(CONFIG.bin)
    centres = grasps.poses[:, :2, 3]
    assert np.all((centres > lo[:2] - 0.1) & (centres < hi[:2] + 0.1))
    assert oracle.timing.forward > 0


def test_the_plain_oracle_keeps_the_grasps_the_robustness_minimum_drops():
    obj, pose = _resting("box_003")
    counts = {}
    for robust in (True, False):
        oracle = LabelOracle(CONFIG, robust=robust)
        oracle.observe([obj], pose[None])
        counts[robust] = len(oracle.propose(np.array([[*CONFIG.bin.center_xy, 0.1]]), np.array([0.0, 0.0, 1.0]), None)[0])
    assert counts[False] > counts[True] > 0
    assert isinstance(make_proposer("oracle-plain", config=CONFIG), LabelOracle)
    assert not make_proposer("oracle-plain", config=CONFIG).robust and make_proposer("oracle", config=CONFIG).robust


def test_the_oracle_labels_a_scene_the_same_whatever_it_proposed_before():
    """The complete cloud is drawn from the seed and the scene, so a clearing round rerun alone repeats its labels."""
    obj, pose = _resting("box_003")
    moved = pose.copy()
    moved[:2, 3] += 0.05
    view = np.array([[*CONFIG.bin.center_xy, 0.1]]), np.array([0.0, 0.0, 1.0]), None
    fresh, after_another = LabelOracle(CONFIG), LabelOracle(CONFIG)
    after_another.observe([obj], moved[None])
    after_another.propose(*view)
    for oracle in (fresh, after_another):
        oracle.observe([obj], pose[None])
    first, second = fresh.propose(*view)[0], after_another.propose(*view)[0]
    np.testing.assert_array_equal(first.poses, second.poses)
    np.testing.assert_array_equal(first.scores, second.scores)
    other_seed = LabelOracle(CONFIG, seed=1)
    other_seed.observe([obj], pose[None])
    assert not np.array_equal(other_seed.propose(*view)[0].scores, first.scores)


def test_the_oracle_refuses_to_propose_without_a_scene():
    with pytest.raises(DetectorError, match="no scene observed"):
        LabelOracle(CONFIG).propose(np.zeros((3, 3)), np.zeros(3), None)
    obj, pose = _resting("box_003")
    with pytest.raises(DetectorError, match="1 objects but 2 poses"):
        LabelOracle(CONFIG).observe([obj], np.stack([pose, pose]))


class _SceneRecorder:
    """A proposer that needs the scene and records what it was shown."""

    min_quality, needs_scene = 0.0, True

    def __init__(self):
        self.timing, self.seen = DetectionTiming(), []

    def observe(self, objects, poses):
        self.seen.append((tuple(o.name for o in objects), poses.copy()))

    def propose(self, points, camera_position, workspace):
        return GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), points


def test_perception_passes_the_true_poses_of_the_scene_objects_to_a_scene_reader():
    obj, pose = _resting("box_003")
    proposer = _SceneRecorder()
    system = GraspPerception(proposer, CONFIG.bin, scene_objects=[obj], object_bodies=[2])
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.get_point_cloud_input_port().FixValue(context, _cloud(np.array([[0.5, 0.0, 0.05]])))
    system.get_camera_pose_input_port().FixValue(context, RigidTransform([0.0, 0.0, 1.0]))
    bodies = [RigidTransform(), RigidTransform([9.0, 9.0, 9.0]), RigidTransform(pose)]
    system.get_body_poses_input_port().FixValue(context, bodies)
    system.get_request_input_port().FixValue(context, [1.0])
    simulator.AdvanceTo(3 * POLL_PERIOD)
    (names, poses), = proposer.seen
    assert names == ("box_003",)
    np.testing.assert_allclose(poses, pose[None])


def test_perception_refuses_a_scene_reader_without_the_scene():
    with pytest.raises(ValueError, match="reads the true scene"):
        GraspPerception(_SceneRecorder(), CONFIG.bin)


def test_the_oracle_is_a_clearing_method_only():
    assert isinstance(make_proposer("oracle", config=CONFIG), LabelOracle)
    with pytest.raises(DetectorError, match="run in clear only"):
        parse_methods("s4g,oracle")


def test_the_oracle_takes_no_checkpoint(tmp_path):
    with pytest.raises(TrialError, match="takes no --checkpoint"):
        run_trials(TrialOptions(objects=1, method="oracle", checkpoint=tmp_path / "x.pt"), default_library(), CONFIG,
                   tmp_path / "t.json")


def test_an_oracle_trial_clears_a_lone_cylinder(tmp_path):
    """End to end through the clearing diagram: the true pose reaches the oracle and its grasp is executed."""
    library = [o for o in default_library() if o.name == "cylinder_001"]
    report = run_trials(TrialOptions(rounds=1, objects=1, max_attempts=2, seed=1, method="oracle"), library, CONFIG,
                        tmp_path / "trial.json", progress=False)
    assert report["method"] == "oracle" and report["checkpoint"]["path"] is None
    assert report["successes"] == report["attempts"] == 1 and report["completion_rate"] == 1.0
    assert json.loads((tmp_path / "trial.json").read_text())["successes"] == 1


def test_the_cli_refuses_the_oracle_in_evaluate(capsys):
    assert main(["evaluate", "--methods", "oracle", "--scenes", "1", "--seed", "123457", "--report", "/dev/null"]) == 2
    assert "run in clear only" in capsys.readouterr().err


def test_the_oracle_proposes_only_for_objects_inside_the_workspace():
    obj, pose = _resting("box_003")
    delivered = pose.copy()
    delivered[:2, 3] = CONFIG.dropoff_bin.center_xy
    workspace = workspace_box(CONFIG.bin)
    counts = {}
    for name, poses in (("bin", pose[None]), ("both", np.stack([pose, delivered]))):
        oracle = LabelOracle(CONFIG)
        oracle.observe([obj] * len(poses), poses)
        grasps, _ = oracle.propose(np.array([[*CONFIG.bin.center_xy, 0.1]]), np.array([0.0, 0.0, 1.0]), workspace)
        counts[name] = len(grasps)
        assert np.all((grasps.poses[:, :2, 3] > workspace[0][:2] - 0.1) & (grasps.poses[:, :2, 3] < workspace[1][:2] + 0.1))
    assert counts["both"] > 10 and counts["bin"] > 10
    oracle = LabelOracle(CONFIG)
    oracle.observe([obj, obj], np.stack([pose, delivered]))
    everywhere = oracle.propose(np.array([[*CONFIG.bin.center_xy, 0.1]]), np.array([0.0, 0.0, 1.0]), None)[0]
    assert np.any(np.linalg.norm(everywhere.poses[:, :2, 3] - CONFIG.dropoff_bin.center_xy, axis=1) < 0.15)
