"""Algorithm 1: NMS spacing and order, the collision filter, and the sampling law."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.evaluate import lowest_hand_point
from s4g_drake.contact.normals import estimate_normals
from s4g_drake.grasping import selection
from s4g_drake.grasping.selection import (
    MAX_GRASPS,
    SelectionPolicy,
    executable_set,
    friction_cone_cos,
    grasp_distance,
    grasp_distances,
    inside_cone,
    non_maximum_suppression,
    sampling_probabilities,
    select,
)
from s4g_drake.world.geometry import symmetric_poses
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER
from tests.boxes import BIN, FLOOR, WALL_Y, box_at, floor, top_down


def _random_grasps(n: int, seed: int = 0, spread: float = 0.1) -> GraspArray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.uniform(-spread, spread, (n, 3))
    return GraspArray(poses, rng.uniform(0, 1, n), np.full(n, 0.05))


def test_distance_is_zero_for_a_grasp_and_its_symmetric_twin():
    grasps = _random_grasps(5)
    np.testing.assert_allclose(grasp_distance(grasps.poses[0], symmetric_poses(grasps.poses)[:1]), 0.0, atol=1e-6)
    assert grasp_distance(grasps.poses[0], grasps.poses[1:]).min() > 0


def test_nms_never_keeps_two_close_grasps_and_keeps_score_order():
    grasps = _random_grasps(400)
    keep = non_maximum_suppression(grasps, max_grasps=50)
    assert 1 < len(keep) <= 50
    assert np.all(np.diff(grasps.scores[keep]) <= 0)
    for a in range(len(keep)):
        others = np.delete(keep, a)
        assert grasp_distance(grasps.poses[keep[a]], grasps.poses[others]).min() >= 1.0
    assert keep[0] == np.argmax(grasps.scores)


def test_nms_suppresses_near_duplicates_and_stops_at_n():
    base = _random_grasps(1)
    poses = np.repeat(base.poses, 10, axis=0)
    poses[:, 0, 3] += np.arange(10) * 0.001
    grasps = GraspArray(poses, np.linspace(1, 0.1, 10), np.full(10, 0.05))
    np.testing.assert_array_equal(non_maximum_suppression(grasps, 5), [0])
    assert len(non_maximum_suppression(_random_grasps(400), max_grasps=3)) == 3


def test_colliding_grasps_are_never_accepted():
    grasps = _random_grasps(100)
    free = np.arange(100) % 2 == 0
    keep = non_maximum_suppression(grasps, 20, collision_free=free)
    assert np.all(free[keep])


def test_sampling_frequencies_follow_the_probabilities():
    grasps = _random_grasps(6, spread=1.0)
    rng = np.random.default_rng(3)
    first = select(grasps, 6, rng)
    draws = np.array([select(grasps, 6, rng).chosen for _ in range(20000)])
    frequencies = np.bincount(draws, minlength=len(first.executable)) / len(draws)
    np.testing.assert_allclose(frequencies, first.probabilities, atol=0.015)
    np.testing.assert_allclose(first.probabilities, sampling_probabilities(first.executable.scores))
    assert np.argmax(first.probabilities) == 0


def test_same_seed_draws_the_same_grasp_and_nothing_gives_none():
    grasps = _random_grasps(50)
    a = select(grasps, 10, np.random.default_rng(9)).chosen
    assert a == select(grasps, 10, np.random.default_rng(9)).chosen
    assert select(grasps, 10, np.random.default_rng(0), collision_free=np.zeros(50, bool)) is None
    with pytest.raises(ValueError, match="max_grasps"):
        select(grasps, 0, np.random.default_rng(0))


def _box_scene(seed: int = 0):
    """A plane and a 4 cm box, with 600 jittered grasps around the box (many colliding, many duplicates)."""
    rng = np.random.default_rng(seed)
    plane = np.column_stack([rng.uniform(-0.2, 0.2, 4000), rng.uniform(-0.2, 0.2, 4000), np.zeros(4000)])
    box = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.04], (3000, 3))
    poses = np.tile(np.eye(4), (600, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.4, (600, 3))).as_matrix() @ np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    poses[:, :3, 3] = rng.normal([0, 0, 0.1], [0.04, 0.04, 0.02], (600, 3))
    return GraspArray(poses, rng.uniform(0.3, 1.0, 600), np.full(600, 0.05)), np.vstack([plane, box])


def test_the_lazy_executable_set_equals_the_plain_algorithm_1(monkeypatch):
    grasps, cloud = _box_scene()
    monkeypatch.setattr(selection, "MAX_CHECKS", len(grasps))
    lazy = executable_set(grasps, cloud, 0.3, 8)
    order = np.argsort(-grasps.scores, kind="stable")
    free = GraspEvaluator(cloud, np.tile([0.0, 0.0, 1.0], (len(cloud), 1)), np.zeros(len(cloud), int)).evaluate(grasps.poses[order], grasps.widths[order]).collision_free
    plain = grasps[order][non_maximum_suppression(grasps[order], 8, free)]
    assert len(lazy) >= 2
    np.testing.assert_array_equal(lazy.poses, plain.poses)


def test_collision_tests_stay_within_the_budget(monkeypatch):
    grasps, cloud = _box_scene(1)
    tested = []
    real = GraspEvaluator.evaluate

    def counting(self, poses, widths=None, skip_collided=False):
        tested.append(len(poses))
        return real(self, poses, widths, skip_collided)

    monkeypatch.setattr(GraspEvaluator, "evaluate", counting)
    monkeypatch.setattr(selection, "MAX_CHECKS", 50)
    executable_set(grasps, cloud, 0.3, 100)
    assert 0 < sum(tested) <= 50


def test_pairwise_distances_match_the_one_to_many_distance():
    a, b = _random_grasps(6, seed=3), _random_grasps(9, seed=4)
    matrix = grasp_distances(a.poses, b.poses)
    for i in range(6):
        np.testing.assert_allclose(matrix[i], grasp_distance(a.poses[i], b.poses), atol=1e-12)


def _top_down_grasp(z: float) -> GraspArray:
    """A grasp approaching straight down with its finger base at height z (fingertips finger_length lower)."""
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
    pose[:3, 3] = [0, 0, z]
    return GraspArray(pose[None], np.ones(1), np.full(1, 0.05))


def test_the_known_environment_rejects_grasps_that_reach_into_it():
    """A cube seen from above on an unseen floor: a grasp whose fingertips go through the floor is
    collision-free against the cloud alone, and rejected once the floor is known; one that stops
    short of the floor is kept."""
    cube, floor = _cube_on_unseen_floor()
    finger = GRIPPER.finger_length
    deep, shallow = _top_down_grasp(finger - 0.01), _top_down_grasp(finger + 0.015)
    assert len(executable_set(deep, cube, 0.0)) == 1
    assert len(executable_set(deep, cube, 0.0, environment=floor)) == 0
    assert len(executable_set(shallow, cube, 0.0, environment=floor)) == 1


def test_the_workcell_environment_rejects_a_hand_straddling_the_drop_off_bins_wall():
    """The drop-off bin's +y wall runs beside the bin, inside the detector's workspace crop. A top-down hand
    across its top edge holds only wall points between its fingers: the observed cloud alone accepts it as
    a grasp, and the workcell's environment, which holds that wall, rejects it."""
    from s4g_drake.world.config import load_workcell_config
    from s4g_drake.world.scene_cloud import sample_workcell_cloud
    from s4g_drake.world.workcell import bin_slabs

    config = load_workcell_config()
    dropoff = config.dropoff_bin
    wall = next(s for s in bin_slabs(dropoff) if s.name == "wall_py")
    centre = np.array([0.25, dropoff.center_xy[1] + wall.centre[1], wall.centre[2] + wall.size[2] / 2])
    rng = np.random.default_rng(0)
    seen = centre + rng.uniform([-0.03, -wall.size[1] / 2, -0.03], [0.03, wall.size[1] / 2, 0.0], (3000, 3))  # the wall's top
    pose = np.eye(4)
    approach, closing = np.array([0, 0, -1.0]), np.array([0, 1.0, 0])
    pose[:3, :3] = np.column_stack([approach, closing, np.cross(approach, closing)])
    pose[:3, 3] = centre + [0, 0, GRIPPER.finger_length - 0.02]
    straddling = GraspArray(pose[None], np.ones(1), np.full(1, 0.03))
    environment = sample_workcell_cloud(config).points
    assert len(executable_set(straddling, seen, 0.0)) == 1
    assert len(executable_set(straddling, seen, 0.0, environment=environment)) == 0


def _cube_on_unseen_floor() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    cube = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.04], (3000, 3))
    floor = np.column_stack([rng.uniform(-0.2, 0.2, (8000, 2)), np.zeros(8000)])
    return cube, floor


CAMERA = np.array([0.0, 0.0, 1.0])
REPAIR_ONLY = SelectionPolicy(cone_filter=False, align=False, seen_preference=False, repair=True)


def _repaired_set(grasps: GraspArray, cloud: np.ndarray, floor: np.ndarray, policy: SelectionPolicy = REPAIR_ONLY) -> GraspArray:
    """The executable set with the repair fallback, seen from CAMERA, the floor the environment."""
    return policy.executable(grasps, cloud, 0.0, MAX_GRASPS, CAMERA, environment=floor).grasps


def test_repair_backs_a_grasp_out_of_the_floor_and_keeps_its_score():
    """Fingertips 1 cm into the floor: Algorithm 1 accepts nothing; the repair retreats the grasp along its
    approach (one of REPAIR_MOVES, in the grasp's frame) and keeps the network's score."""
    cube, floor = _cube_on_unseen_floor()
    deep = _top_down_grasp(GRIPPER.finger_length - 0.01)
    assert len(executable_set(deep, cube, 0.0, environment=floor)) == 0
    repaired = _repaired_set(deep, cube, floor)
    assert len(repaired) == 1 and repaired.scores[0] == deep.scores[0]
    move = np.linalg.inv(deep.poses[0]) @ repaired.poses[0]
    matches = [k for k, m in enumerate(selection.REPAIR_MOVES) if np.allclose(m, move, atol=1e-9)]
    assert len(matches) == 1 and selection.REPAIR_MOVES[matches[0]][0, 3] < 0
    judge = GraspEvaluator(np.concatenate([cube, floor]), np.tile([0, 0, 1.0], (len(cube) + len(floor), 1)),
                           np.r_[np.zeros(len(cube), int), np.full(len(floor), -1)])
    assert judge.evaluate(repaired.poses).collision_free[0]


def test_repair_leaves_a_set_that_algorithm_1_found_unchanged():
    cube, floor = _cube_on_unseen_floor()
    shallow = _top_down_grasp(GRIPPER.finger_length + 0.015)
    plain = executable_set(shallow, cube, 0.0, environment=floor)
    fallback = _repaired_set(shallow, cube, floor)
    assert len(plain) == 1
    np.testing.assert_array_equal(fallback.poses, plain.poses)


def test_repair_drops_grasps_no_move_makes_collision_free():
    """A grasp 20 cm above the cube closes on nothing under every move, and one buried in the cube's middle
    keeps points in its palm under every move: neither survives."""
    cube, floor = _cube_on_unseen_floor()
    far, buried = _top_down_grasp(0.3), _top_down_grasp(0.0)
    for grasps in (far, buried):
        assert len(selection.repair(grasps, cube, CAMERA, floor)) == 0
        assert len(_repaired_set(grasps, cube, floor)) == 0


def test_repair_takes_the_collision_free_move_with_the_best_antipodal_contacts():
    """A top-down grasp 1.5 cm too deep and 8 mm off the axis of an upright cylinder, seen from one side:
    the move chosen is collision-free and has the best s_a·s_o of all collision-free moves on that view,
    better than the smallest collision-free move's."""
    rng = np.random.default_rng(1)
    angle, z = rng.uniform(np.pi, 2 * np.pi, 4000), rng.uniform(0.0, 0.06, 4000)
    side = np.column_stack([0.015 * np.cos(angle), 0.015 * np.sin(angle), z])
    radius, turn = 0.015 * np.sqrt(rng.uniform(0, 1, 800)), rng.uniform(0, 2 * np.pi, 800)
    top = np.column_stack([radius * np.cos(turn), radius * np.sin(turn), np.full(800, 0.06)])
    cloud, camera = np.concatenate([side, top]), np.array([0.0, -0.6, 0.4])
    pose = _top_down_grasp(0.045).poses[0].copy()
    pose[0, 3] = 0.008
    grasp = GraspArray(pose[None], np.ones(1), np.full(1, 0.05))
    judge = GraspEvaluator(cloud, estimate_normals(cloud, 0.01, viewpoint=camera), np.zeros(len(cloud), int))
    assert not judge.evaluate(grasp.poses).collision_free[0]
    every = judge.evaluate(pose @ selection.REPAIR_MOVES)
    repaired = selection.repair(grasp, cloud, camera)
    chosen = judge.evaluate(repaired.poses)
    assert len(repaired) == 1 and chosen.collision_free[0] and chosen.antipodal[0] > 0.3
    merit = (every.antipodal * every.occupancy)[every.collision_free]
    assert merit[0] < merit.max()
    assert chosen.antipodal[0] * chosen.occupancy[0] == pytest.approx(merit.max())


def test_repair_drops_grasps_that_would_hold_only_a_sliver():
    """A 1 cm speck (a few voxels) under a top-down grasp whose palm touches it: a move clears the palm, but
    no move holds REPAIR_MIN_VOXELS voxels, so nothing is kept; a 4 cm cube in its place is repaired."""
    rng = np.random.default_rng(3)
    speck = rng.uniform([-0.005, -0.005, 0.03], [0.005, 0.005, 0.04], (400, 3))
    grasp = _top_down_grasp(0.035)
    judge = GraspEvaluator(speck, np.tile([0, 0, 1.0], (len(speck), 1)), np.zeros(len(speck), int))
    every = judge.evaluate(grasp.poses[0] @ selection.REPAIR_MOVES)
    assert every.collision_free.any() and every.occupancy[every.collision_free].max() < np.log(selection.REPAIR_MIN_VOXELS)
    assert len(selection.repair(grasp, speck, CAMERA)) == 0
    cube, _ = _cube_on_unseen_floor()
    assert len(selection.repair(_top_down_grasp(0.035), cube, CAMERA)) == 1


def _slab_on_unseen_floor() -> tuple[np.ndarray, np.ndarray]:
    """A flat item lying on the floor (50 × 70 × 18 mm: its top and sides) and the floor, the environment."""
    rng = np.random.default_rng(4)
    box = rng.uniform([-0.025, -0.035, 0.0], [0.025, 0.035, 0.018], (12000, 3))
    faces = np.abs(box / [0.025, 0.035, 0.018])
    slab = box[(faces[:, 2] > 0.97) | (faces[:, 0] > 0.97) | (faces[:, 1] > 0.97)]
    floor = np.column_stack([rng.uniform(-0.2, 0.2, (8000, 2)), np.zeros(8000)])
    return slab, floor


def _tip_heights(poses: np.ndarray, width: float) -> np.ndarray:
    """(G, 2) heights of each hand's two fingertips (the ends of the fingers' inner faces) at opening `width`."""
    ends = poses[:, :3, 3] + poses[:, :3, 0] * GRIPPER.finger_length
    return np.stack([ends[:, 2] + poses[:, 2, 1] * width / 2, ends[:, 2] - poses[:, 2, 1] * width / 2], axis=1)


def test_repair_levels_a_hand_tilted_across_a_thin_item_into_the_floor():
    """A top-down grasp across an 18 mm flat item's 50 mm width, its closing axis tilted 8° and its fingertips
    1 cm too deep, so one tip is in the floor (as the network's grasps on the household flat items are): the
    repair's levelling moves bring both tips beside the item's lower half, collision-free; the moves that
    keep the closing axis clear the floor only with one tip at the item's top or above it."""
    slab, floor = _slab_on_unseen_floor()
    pose = _top_down_grasp(GRIPPER.finger_length + 0.004).poses[0]
    tilt = np.eye(4)
    tilt[:2, :2] = [[np.cos(np.radians(8.0)), -np.sin(np.radians(8.0))], [np.sin(np.radians(8.0)), np.cos(np.radians(8.0))]]
    pose = pose @ tilt
    pose[:3, 3] += 0.01 * pose[:3, 0]
    grasp = GraspArray(pose[None], np.ones(1), np.full(1, 0.07))
    assert len(executable_set(grasp, slab, 0.0, environment=floor)) == 0
    repaired = _repaired_set(grasp, slab, floor)
    assert len(repaired) == 1 and abs(repaired.poses[0, 2, 1]) < np.sin(np.radians(3.5))  # 8° less a 5° or 10° step
    assert lowest_hand_point(repaired.poses, GRIPPER, repaired.widths)[0] >= 0.0
    assert _tip_heights(repaired.poses, 0.07).max() < 0.5 * 0.018
    keeping = pose @ selection.REPAIR_MOVES[np.isclose(selection.REPAIR_MOVES[:, 1, 1], 1.0)]  # the closing axis kept
    judge = GraspEvaluator(np.concatenate([slab, floor]), np.tile([0, 0, 1.0], (len(slab) + len(floor), 1)),
                           np.r_[np.zeros(len(slab), int), np.full(len(floor), -1)])
    free = judge.evaluate(keeping, np.full(len(keeping), 0.07)).collision_free
    assert free.any() and _tip_heights(keeping[free], 0.07).max(axis=1).min() > 0.9 * 0.018


def test_the_friction_cone_follows_drakes_combined_friction():
    """Pad μ 1.0 and the objects' 0.6 combine to 0.75 (2μ₁μ₂/(μ₁+μ₂)): cos α = 0.8; equal μ gives cos(atan μ)."""
    assert friction_cone_cos(1.0, 0.6) == pytest.approx(0.8)
    assert friction_cone_cos(0.5, 0.5) == pytest.approx(np.cos(np.arctan(0.5)))


OBLIQUE_CAMERA = np.array([0.6, 0.0, 0.6])


def _cube_seen_from_the_side() -> np.ndarray:
    """A 4 cm cube's top and +x faces: what the oblique camera sees (its −x and ±y faces are hidden)."""
    rng = np.random.default_rng(2)
    top = np.column_stack([rng.uniform(-0.02, 0.02, (2000, 2)), np.full(2000, 0.04)])
    side = np.column_stack([np.full(2000, 0.02), rng.uniform(-0.02, 0.02, 2000), rng.uniform(0.0, 0.04, 2000)])
    return np.concatenate([top, side])


def _turned(grasps: GraspArray, degrees: float, score: float) -> GraspArray:
    """The grasps turned about the vertical (their approach axis) by `degrees`, with `score`."""
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", degrees, degrees=True).as_matrix()
    return GraspArray(turn @ grasps.poses, np.full(len(grasps), score), grasps.widths)


def test_the_cone_filter_prefers_a_grasp_across_the_seen_face():
    """Top-down grasps on the cube, closing across its seen +x face (cos α ≈ 1 on that finger, the other
    finger's face unseen) or 40° off it (cos α = 0.77 < 0.8): both pass Algorithm 1, the better-scored
    oblique one first; with the cone filter only the one across the face is left."""
    cloud, square = _cube_seen_from_the_side(), _top_down_grasp(0.05)
    oblique = _turned(square, 40.0, 0.9)
    across = _turned(square, 0.0, 0.5)
    both = GraspArray(np.concatenate([oblique.poses, across.poses]), np.r_[0.9, 0.5], np.r_[oblique.widths, across.widths])
    plain = executable_set(both, cloud, 0.0)
    assert len(plain) == 2 and plain.scores[0] == 0.9
    coned = executable_set(both, cloud, 0.0, cone_camera=OBLIQUE_CAMERA)
    assert len(coned) == 1 and coned.scores[0] == 0.5
    judge = GraspEvaluator(cloud, estimate_normals(cloud, 0.01, viewpoint=OBLIQUE_CAMERA), np.zeros(len(cloud), int))
    scores = judge.evaluate(both.poses)
    np.testing.assert_array_equal(inside_cone(scores, friction_cone_cos()), [False, True])
    assert scores.right_cos[1] == 0.0 and scores.left_cos[1] > 0.9 and 0.7 < scores.left_cos[0] < 0.8
    np.testing.assert_array_equal(scores.antipodal, scores.left_cos * scores.right_cos)


def test_the_cone_filter_falls_back_to_the_plain_set_when_no_grasp_passes():
    cloud = _cube_seen_from_the_side()
    oblique = _turned(_top_down_grasp(0.05), 40.0, 0.9)
    coned = executable_set(oblique, cloud, 0.0, cone_camera=OBLIQUE_CAMERA)
    np.testing.assert_array_equal(coned.poses, executable_set(oblique, cloud, 0.0).poses)
    assert len(coned) == 1


def test_a_grasp_without_a_seen_contact_is_outside_the_cone():
    """Both fingers' faces hidden (the cube seen from above only, closing along x): no seen contact, no pass."""
    rng = np.random.default_rng(3)
    top = np.column_stack([rng.uniform(-0.02, 0.02, (3000, 2)), np.full(3000, 0.04)])
    judge = GraspEvaluator(top, np.tile([0.0, 0.0, 1.0], (len(top), 1)), np.zeros(len(top), int))
    scores = judge.evaluate(_top_down_grasp(0.05).poses)
    assert scores.left_cos[0] == 0.0 and scores.right_cos[0] == 0.0
    assert not inside_cone(scores, 0.8)[0]
    rounded = np.column_stack([rng.choice([-1e-13, 1e-13], (len(top), 2)), np.ones(len(top))])
    scores = GraspEvaluator(top, rounded, np.zeros(len(top), int)).evaluate(_top_down_grasp(0.05).poses)
    assert scores.left_cos[0] == 0.0 and scores.right_cos[0] == 0.0, "a normal across the closing axis up to rounding is no contact"


def test_repair_runs_under_the_cone_filter_too():
    """The deep grasp into the unseen floor: with both the cone camera and the repair camera, the set that
    Algorithm 1 leaves empty is still repaired (the cone test's fallback keeps the chain going)."""
    cube, floor = _cube_on_unseen_floor()
    deep = _top_down_grasp(GRIPPER.finger_length - 0.01)
    assert len(executable_set(deep, cube, 0.0, environment=floor, cone_camera=CAMERA)) == 0
    repaired = _repaired_set(deep, cube, floor, SelectionPolicy(align=False, seen_preference=False, repair=True))
    assert len(repaired) == 1 and repaired.poses[0, 2, 3] > deep.poses[0, 2, 3]


def test_align_to_cone_turns_a_grasp_about_its_approach_until_its_seen_contacts_are_in_the_cone():
    """The top-down grasp 40° off the cube's seen face comes back turned by 40° (within the 10° steps),
    its seen finger across the face, and it leads the tiers once the first tier would be empty; a cloud
    where no turn brings a seen contact (the top face only) gives nothing."""
    cloud = _cube_seen_from_the_side()
    oblique = _turned(_top_down_grasp(0.05), 40.0, 0.9)
    turned = selection.align_to_cone(oblique, cloud, OBLIQUE_CAMERA)
    assert len(turned) == 1 and turned.scores[0] == 0.9
    closing = turned.poses[0, :3, 1]
    assert abs(closing[0]) > np.cos(np.radians(10.5)) and np.allclose(turned.poses[0, :3, 0], oblique.poses[0, :3, 0])
    judge = GraspEvaluator(cloud, estimate_normals(cloud, 0.01, viewpoint=OBLIQUE_CAMERA), np.zeros(len(cloud), int))
    assert inside_cone(judge.evaluate(turned.poses), friction_cone_cos())[0]
    tiers, lead, first = selection.tiered_executable_set(oblique, cloud, 0.0, 10, None, None, None, OBLIQUE_CAMERA, align=True)
    assert lead == first == 1 and len(tiers) == 2
    np.testing.assert_allclose(tiers.poses[0], turned.poses[0])
    np.testing.assert_array_equal(tiers.poses[1], oblique.poses[0])
    assert selection.tiered_executable_set(oblique, cloud, 0.0, 10, None, None, None, OBLIQUE_CAMERA)[1] == 0
    rng = np.random.default_rng(3)
    top = np.column_stack([rng.uniform(-0.02, 0.02, (3000, 2)), np.full(3000, 0.04)])
    assert len(selection.align_to_cone(oblique, top, np.array([0.0, 0.0, 1.0]))) == 0


def _lying_cylinder_seen_from_above(offset: float) -> np.ndarray:
    """The upper half of a 4 cm cylinder lying along y on the floor, its axis at x = `offset`: from a
    camera overhead both flanks that the fingers of `_top_down_grasp` close on (along x) are seen."""
    rng = np.random.default_rng(4)
    angle, along = rng.uniform(0.0, np.pi, 4000), rng.uniform(-0.05, 0.05, 4000)
    return np.column_stack([offset + 0.02 * np.cos(angle), along, 0.02 + 0.02 * np.sin(angle)])


def test_accepted_grasps_are_centred_on_their_seen_contacts_where_the_centred_hand_is_clear():
    """A top-down grasp 8 mm off the cylinder's axis comes back centred on it (within the seen points'
    spread) when both flanks are seen; with a wall 3 mm beyond the far finger's outer face the centred
    hand would hit it, so the grasp stays where it was; without cone normals nothing moves."""
    cloud, grasp = _lying_cylinder_seen_from_above(0.008), _top_down_grasp(0.10)
    centred = executable_set(grasp, cloud, 0.0, cone_camera=CAMERA)
    assert len(centred) == 1 and centred.poses[0, 0, 3] == pytest.approx(0.008, abs=1e-3)
    np.testing.assert_array_equal(centred.poses[0, :3, :3], grasp.poses[0, :3, :3])
    np.testing.assert_array_equal(executable_set(grasp, cloud, 0.0).poses, grasp.poses)
    rng = np.random.default_rng(5)
    outer = float(GRIPPER.pregrasp_opening(grasp.widths[0])) / 2 + GRIPPER.finger_width
    wall = np.column_stack([rng.uniform(outer + 0.003, outer + 0.004, 1500), rng.uniform(-0.05, 0.05, 1500),
                            rng.uniform(0.0, 0.08, 1500)])
    kept = executable_set(grasp, np.concatenate([cloud, wall]), 0.0, cone_camera=CAMERA)
    np.testing.assert_array_equal(kept.poses, grasp.poses)


def test_centring_keeps_the_tiers_nms_spacing():
    """Two top-down grasps 15.5 mm either side of a 2 cm rod's axis are 1.03 NMS apart, so Algorithm 1
    takes both; centred, both would land on the axis, so neither moves and the set stays spaced."""
    rng = np.random.default_rng(6)
    angle, along = rng.uniform(0.0, np.pi, 3000), rng.uniform(-0.05, 0.05, 3000)
    rod = np.column_stack([0.01 * np.cos(angle), along, 0.01 + 0.01 * np.sin(angle)])
    pose = _top_down_grasp(0.09).poses
    poses = np.concatenate([pose, pose])
    poses[:, 0, 3] = [0.0155, -0.0155]
    grasps = GraspArray(poses, np.array([0.9, 0.8]), np.full(2, 0.05))
    kept = executable_set(grasps, rod, 0.0, cone_camera=CAMERA)
    assert len(kept) == 2 and grasp_distance(kept.poses[0], kept.poses[1:])[0] >= 1.0
    np.testing.assert_array_equal(kept.poses, grasps.poses)


def test_a_grasp_with_one_seen_contact_is_not_moved():
    """The cube seen from the side: only the finger on its seen face has contacts, so the seen points'
    middle says nothing about the object's and the in-cone grasp is returned as proposed."""
    cloud = _cube_seen_from_the_side()
    pose = _top_down_grasp(0.05).poses.copy()
    pose[0, 0, 3] = 0.006
    across = GraspArray(pose, np.full(1, 0.5), np.full(1, 0.05))
    coned = executable_set(across, cloud, 0.0, cone_camera=OBLIQUE_CAMERA)
    np.testing.assert_array_equal(coned.poses, across.poses)


def test_the_padded_hand_grows_every_finger_face_and_shrinks_the_opening():
    """Each finger's outer face moves 3 mm out and its pad 3 mm in; the hand is 3 mm thicker and longer."""
    padded = selection.padded_hand(0.003)
    (centre, *_), (half, *_) = GRIPPER.finger_boxes()
    (grown, *_), (grown_half, *_) = padded.finger_boxes()
    assert grown[1] + grown_half[1] == pytest.approx(centre[1] + half[1] + 0.003)
    assert grown[1] - grown_half[1] == pytest.approx(centre[1] - half[1] - 0.003)
    assert padded.max_opening == pytest.approx(GRIPPER.max_opening - 0.006)
    assert padded.half_thickness == pytest.approx(GRIPPER.half_thickness + 0.003)
    assert padded.finger_length == pytest.approx(GRIPPER.finger_length + 0.003)
    with pytest.raises(ValueError, match="clearance"):
        selection.padded_hand(-0.001)


def test_the_grasps_on_the_object_a_failed_grasp_closed_on_are_those_on_its_segment_and_no_others():
    near, far = box_at(WALL_Y + 0.05), box_at(WALL_Y + 0.15)
    cloud = np.vstack([floor(), near, far])
    top = lambda box, dx=0.0: np.r_[box[:, :2].mean(axis=0) + [dx, 0.0], FLOOR + 0.066]
    grasps = GraspArray(np.stack([top_down(top(near)), top_down(top(far)), top_down(top(near, 0.05))]), np.ones(3), np.full(3, 0.04))
    failed = top_down(top(near, -0.055) + [0.0, 0.0, 0.06])[None]  # closed 6 cm above the near box's -x end: on nothing
    assert selection.on_failed_segments(cloud, BIN, grasps, failed).tolist() == [True, False, True]
    assert selection.on_failed_segments(cloud, BIN, grasps, grasps.poses[1:2]).tolist() == [False, True, False]
    assert not selection.on_failed_segments(cloud, BIN, grasps, np.zeros((0, 4, 4))).any()
    failed[0, 2, 3] += 0.2
    assert not selection.on_failed_segments(cloud, BIN, grasps, failed).any(), "a grasp that failed far above the boxes marks neither"


def test_the_push_allowance_follows_a_repaired_set_the_memory_of_failed_repairs_empties():
    """A grasp 5 mm into the seen floor: the repair backs it out; with every repaired grasp marked (their
    objects failed a repair before), the policy goes on to its push allowance, whose shorter fingers
    clear the floor with the grasp as it is."""
    cube, floor_points = _cube_on_unseen_floor()
    seen = np.vstack([cube, floor_points])
    deep = _top_down_grasp(GRIPPER.finger_length - 0.005)
    policy = SelectionPolicy(cone_filter=False, align=False, seen_preference=False, repair=True, push_allowance=0.01)
    repaired = policy.executable(deep, seen, 0.0, MAX_GRASPS, CAMERA)
    assert repaired.repaired and repaired.allowance == 0.0 and len(repaired.grasps) == 1
    marked = policy.executable(deep, seen, 0.0, MAX_GRASPS, CAMERA, off_repairs=lambda g: np.ones(len(g), bool))
    assert marked.allowance == 0.01 and len(marked.grasps) == 1
    np.testing.assert_array_equal(marked.grasps.poses, deep.poses)
