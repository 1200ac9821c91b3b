"""The gripper contact model against shapes whose right answers are known in closed form."""

import manifold3d as mf
import numpy as np
import pytest
import trimesh

from s4g_drake.contact import (
    ContactPairs,
    GraspEvaluator,
    antipodal_pairs,
    antipodal_score,
    estimate_normals,
    grasp_candidates,
    sample_grasps,
    smooth_normals,
)
from s4g_drake.contact.evaluate import lowest_hand_point
from s4g_drake.world.geometry import perturbations, symmetric_poses
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.scene_record import BIN_ID, OTHER_ID, TABLE_ID

L = GRIPPER.finger_length


def _surface(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Uniform surface samples and the true outward normals."""
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return points, mesh.face_normals[faces]


def _box(size, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    return trimesh.creation.box(size, trimesh.transformations.translation_matrix(centre))


def _pose(approach, closing, target, depth: float = L / 2) -> np.ndarray:
    """A grasp whose closing axis runs along `closing`, with `target` at x = depth in the grasp frame."""
    x = np.asarray(approach, dtype=float)
    x /= np.linalg.norm(x)
    y = np.asarray(closing, dtype=float)
    y -= (y @ x) * x
    y /= np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, np.cross(x, y)], axis=1)
    pose[:3, 3] = np.asarray(target, dtype=float) - depth * x
    return pose


def _angles(normals: np.ndarray, reference) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(normals @ np.asarray(reference, dtype=float), -1.0, 1.0)))


def _cloud(*parts: tuple[trimesh.Trimesh, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sampled points, normals and ids of (mesh, count, id) parts."""
    sampled = [(*_surface(mesh, count, seed=k), np.full(count, ident)) for k, (mesh, count, ident) in enumerate(parts)]
    return tuple(np.concatenate(arrays) for arrays in zip(*sampled))


@pytest.fixture(scope="module")
def box_cloud():
    points, normals = _surface(_box((0.04, 0.03, 0.05)), 6000)
    return points, smooth_normals(points, normals)


# Normals


def test_noisy_plane_normals_smooth_to_the_plane_normal():
    rng = np.random.default_rng(0)
    grid = np.arange(-0.075, 0.075, 0.0025)
    x, y = np.meshgrid(grid, grid)
    points = np.c_[x.ravel(), y.ravel(), rng.normal(scale=0.001, size=x.size)]
    raw = estimate_normals(points, 0.01, viewpoint=np.array([0.0, 0.0, 1.0]))
    smoothed = smooth_normals(points, raw)
    interior = np.all(np.abs(points[:, :2]) < 0.05, axis=1)
    assert np.percentile(_angles(raw[interior], [0, 0, 1]), 95) > 4.0
    assert _angles(smoothed[interior], [0, 0, 1]).max() < 3.0
    flipped = estimate_normals(points, 0.01, reference=-raw)
    assert np.all(flipped[:, 2] < 0)


def test_estimated_normals_are_the_least_variance_directions_of_the_radius_balls():
    """Against a per-point eigen decomposition: a curved patch's normals agree to 1e-6 rad and face the
    viewpoint. Where the ball spans no plane the view direction is kept: a pair (fewer than 3 points,
    itself included), 4 collinear points, and 4 points of a plane through the viewpoint (a scan line's)."""
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.04, 0.04, (1500, 2))
    patch = np.column_stack([xy, 4.0 * (xy**2).sum(axis=1)])
    viewpoint = np.array([0.0, 0.1, 0.5])
    pair = np.array([[0.3, 0.3, 0.3], [0.3, 0.3, 0.305]])
    line = np.array([-0.3, 0.3, 0.2]) + np.outer(np.arange(4) * 0.003, [1.0, 2.0, 2.0]) / 3.0
    ray, across = np.array([0.4, -0.3, -0.2]) - viewpoint, np.array([0.0, 0.0, 1.0])
    edge_on = viewpoint + np.outer([1.0, 1.0, 1.01, 1.01], ray) + np.outer([0.0, 0.004, 0.0, 0.004], across)
    points = np.concatenate([patch, pair, line, edge_on])
    normals = estimate_normals(points, 0.01, viewpoint=viewpoint)
    for i in rng.choice(len(patch), 200, replace=False):
        ball = points[np.linalg.norm(points - points[i], axis=1) <= 0.01]
        expected = np.linalg.eigh(np.cov(ball.T, bias=True))[1][:, 0]
        assert abs(expected @ normals[i]) > np.cos(1e-6)
    toward = viewpoint - points
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    assert np.all((normals * toward).sum(axis=1) > 0)
    np.testing.assert_allclose(normals[len(patch):], toward[len(patch):])


def test_box_edge_keeps_each_face_normal():
    points, normals = _surface(_box((0.06, 0.06, 0.06)), 8000, seed=2)
    top = normals[:, 2] > 0.9
    from_edge = 0.03 - np.abs(points[:, 0])
    near_edge = top & (from_edge > 0.004) & (from_edge < 0.006) & (np.abs(points[:, 1]) < 0.015)
    assert near_edge.sum() > 20
    assert _angles(smooth_normals(points, normals)[near_edge], [0, 0, 1]).max() < 3.0
    assert _angles(smooth_normals(points, normals, max_offset=np.inf)[near_edge], [0, 0, 1]).min() > 15.0


# Antipodal score, pairs and candidates


def test_antipodal_score_is_the_product_of_clipped_cosines():
    p_i, p_j = np.array([[0.01, 0, 0]] * 4), np.array([[-0.01, 0, 0]] * 4)
    n_i = np.array([[1, 0, 0], [1, 0, 0], [np.sqrt(0.5), np.sqrt(0.5), 0], [-1, 0, 0]])
    n_j = np.array([[-1, 0, 0], [-np.sqrt(0.5), 0, np.sqrt(0.5)], [-np.sqrt(0.5), np.sqrt(0.5), 0], [-1, 0, 0]])
    np.testing.assert_allclose(antipodal_score(p_i, n_i, p_j, n_j), [1.0, np.sqrt(0.5), 0.5, 0.0])


def test_pairs_join_opposite_box_faces_within_the_opening(box_cloud):
    points, normals = box_cloud
    pairs = antipodal_pairs(points, normals)
    width = np.linalg.norm(points[pairs.j] - points[pairs.i], axis=1)
    assert len(pairs) > 100
    assert np.all(pairs.i < pairs.j) and np.all(width <= GRIPPER.max_opening) and np.all(pairs.score >= 0.8)
    across = np.abs(points[pairs.j] - points[pairs.i]).argmax(axis=1)
    for axis, size in enumerate((0.04, 0.03, 0.05)):
        assert width[across == axis].min() == pytest.approx(size, abs=0.001)


def test_candidates_close_along_the_pair_at_the_given_depths():
    points = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.0, 0.09]])
    pairs = ContactPairs(np.array([0, 0]), np.array([1, 2]), np.array([1.0, 1.0]))
    candidates = grasp_candidates(points, pairs, n_approaches=8, depths=[0.02, 0.05])
    poses = candidates.grasps.poses
    assert len(poses) == 16 and np.all(candidates.pair == 0), "the 90 mm pair is wider than the opening"
    np.testing.assert_allclose(poses[:, :3, 1], np.broadcast_to([1.0, 0, 0], (16, 3)), atol=1e-12)
    middle_in_grasp = np.einsum("nji,nj->ni", poses[:, :3, :3], np.array([0.015, 0, 0]) - poses[:, :3, 3])
    np.testing.assert_allclose(middle_in_grasp, np.tile([[0.02, 0, 0], [0.05, 0, 0]], (8, 1)), atol=1e-12)
    approaches = poses[::2, :3, 0]
    np.testing.assert_allclose(approaches[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose((approaches * np.roll(approaches, -1, axis=0)).sum(axis=1), np.cos(np.pi / 4))
    np.testing.assert_allclose(candidates.grasps.widths, 0.03)


# Evaluation: antipodal


def test_box_grasped_across_faces_scores_one_and_across_edges_or_corners_low(box_cloud):
    points, normals = box_cloud
    evaluator = GraspEvaluator(points, normals, np.zeros(len(points), int))
    face = _pose([0, 0, -1], [1, 0, 0], [0, 0, 0])
    edge = _pose([0, 1, 0], [1, 0, 1], [0, 0, 0])
    corner = _pose(np.cross([1, 1, 1], [1, -1, 0]), [1, 1, 1], [0, 0, 0])
    scores = evaluator.evaluate(np.stack([face, edge, corner]))
    assert scores.antipodal[0] > 0.97
    assert scores.antipodal[1] == pytest.approx(0.5, abs=0.06)
    assert scores.antipodal[2] == pytest.approx(1 / 3, abs=0.06)
    assert scores.width[0] == pytest.approx(0.04, abs=1e-3)
    assert scores.collision_free[0] and scores.score[0] > 0


def _sphere_expectation(radius: float, depth: float, half_thickness: float) -> float:
    """s_a at the centre of a sphere by quadrature: the cos-weighted mean of cos over the contact cap, squared."""
    y, phi = np.meshgrid(np.linspace(radius - depth, radius, 1001), np.linspace(0, 2 * np.pi, 2001))
    inside = np.abs(np.sqrt(radius**2 - y**2) * np.sin(phi)) <= half_thickness
    cos = y / radius
    return float(((cos**2 * inside).sum() / (cos * inside).sum()) ** 2)


def test_sphere_through_its_centre_scores_the_cap_average_and_less_off_centre():
    radius = 0.025
    points = trimesh.creation.icosphere(5, radius).sample(12000, seed=np.random.default_rng(3))
    normals = points / np.linalg.norm(points, axis=1, keepdims=True)
    evaluator = GraspEvaluator(points, normals, np.zeros(len(points), int), voxel=0.002)
    offsets = np.array([0.0, 0.014, 0.018, 0.022])
    scores = evaluator.evaluate(np.stack([_pose([0, 0, -1], [1, 0, 0], [0, dz, 0]) for dz in offsets]))
    expected = _sphere_expectation(radius, evaluator.contact_depth, GRIPPER.half_thickness)
    assert scores.antipodal[0] == pytest.approx(expected, abs=0.02)
    assert expected > 0.8
    assert np.all(np.diff(scores.antipodal) < 0)


# Evaluation: collisions, objects, occupancy


def test_finger_in_a_neighbour_or_the_bin_wall_collides():
    grasp = _pose([0, 0, -1], [1, 0, 0], [0, 0, 0])[None]
    target = (_box((0.04, 0.03, 0.05)), 3000, 0)
    neighbour = (_box((0.01, 0.01, 0.01), (0.052, 0, 0)), 300, 1)
    wall = (_box((0.002, 0.1, 0.1), (0.055, 0, 0)), 3000, BIN_ID)
    for obstacle in (neighbour, wall):
        scores = GraspEvaluator(*_cloud(target, obstacle)).evaluate(grasp)
        assert not scores.collision_free[0] and scores.score[0] == 0
        assert scores.object_id[0] == 0, "the obstacle is in a finger, not in the closing region"
    alone = GraspEvaluator(*_cloud(target)).evaluate(grasp)
    assert alone.collision_free[0] and alone.score[0] > 0


def test_a_hand_opened_to_the_grasps_width_fits_between_neighbours_the_full_opening_hits():
    grasp = _pose([0, 0, -1], [1, 0, 0], [0, 0, 0])[None]
    target = (_box((0.03, 0.03, 0.05)), 3000, 0)
    neighbours = [(_box((0.01, 0.03, 0.05), (sign * 0.058, 0, 0)), 1000, k) for k, sign in ((1, -1), (2, 1))]
    evaluator = GraspEvaluator(*_cloud(target, *neighbours))
    full = evaluator.evaluate(grasp)
    assert full.collided[0] and full.score[0] == 0
    sized = evaluator.evaluate(grasp, widths=np.array([0.03]))
    assert not sized.collided[0] and sized.collision_free[0] and sized.score[0] > 0
    assert evaluator.evaluate_robust(grasp, widths=np.array([0.03])).score[0] > 0
    assert lowest_hand_point(grasp, GRIPPER, np.array([0.03]))[0] > lowest_hand_point(grasp, GRIPPER)[0] - 1e-12
    with pytest.raises(ValueError, match="outside the hand's range"):
        evaluator.evaluate(grasp, widths=np.array([0.2]))


def test_the_lowest_hand_point_is_a_corner_of_the_sized_fingers_or_the_palm():
    sideways = _pose([1, 0, 0], [0, 0, 1], [0, 0, 0])[None]  # approach along x, closing along world z
    full, sized = lowest_hand_point(sideways, GRIPPER)[0], lowest_hand_point(sideways, GRIPPER, np.array([0.02]))[0]
    assert full == pytest.approx(-GRIPPER.half_outer_width)
    assert sized == pytest.approx(-GRIPPER.half_outer_width), "the palm spans the full outer width"
    tilted = _pose([0, 0, -1], [0, 1, 0], [0, 0, 0])[None]  # pointing down: the fingertips are lowest
    assert lowest_hand_point(tilted, GRIPPER, np.array([0.02]))[0] == pytest.approx(L / 2 - GRIPPER.finger_length)


def test_palm_pushed_into_the_object_collides():
    evaluator = GraspEvaluator(*_cloud((_box((0.04, 0.03, 0.05)), 3000, 0)))
    too_deep, clear = (_pose([0, 0, -1], [1, 0, 0], [0, 0, 0], depth) for depth in (0.015, 0.035))
    scores = evaluator.evaluate(np.stack([too_deep, clear]))
    assert list(scores.collision_free) == [False, True]
    assert list(scores.object_id) == [0, 0]


def test_two_objects_or_the_table_in_the_closing_region_make_no_single_object_grasp():
    grasp = _pose([0, 0, -1], [1, 0, 0], [0, 0, 0])[None]
    left, right = (_box((0.015, 0.03, 0.05), (sign * 0.012, 0, 0)) for sign in (-1, 1))
    two = GraspEvaluator(*_cloud((left, 2000, 0), (right, 2000, 1))).evaluate(grasp)
    assert not two.collision_free[0] and two.object_id[0] == OTHER_ID and two.score[0] == 0
    on_table = _cloud((_box((0.03, 0.03, 0.03), (0, 0, 0.015)), 2000, 0), (_box((0.2, 0.2, 0.002), (0, 0, -0.001)), 6000, TABLE_ID))
    low = GraspEvaluator(*on_table).evaluate(_pose([0, 0, -1], [1, 0, 0], [0, 0, 0.015], depth=0.06)[None])
    assert low.object_id[0] == OTHER_ID and low.score[0] == 0


def test_a_point_thrown_far_away_does_not_break_the_evaluator():
    """A trial's complete scene once held an object blown 1e11 m away; the voxel grouping must still work
    and the grasps near the others score as before."""
    points, normals = _surface(_box((0.04, 0.03, 0.05)), 3000)
    ids = np.zeros(len(points), int)
    far = np.concatenate([points, [[1.3e11, 1e10, 6e10]]]), np.concatenate([normals, [[0.0, 0.0, 1.0]]]), np.r_[ids, 1]
    poses = np.stack([_pose([0, 0, -1], [1, 0, 0], [0, dy, 0]) for dy in (-0.01, 0.0, 0.01)])
    near = GraspEvaluator(points, normals, ids).evaluate(poses)
    assert (near.score > 0).all()
    np.testing.assert_array_equal(GraspEvaluator(*far).evaluate(poses).score, near.score)


def test_middle_is_the_midpoint_of_the_closing_regions_extent_along_the_closing_axis(box_cloud):
    """The 4 cm box grasped across its faces with the grasp 7 mm off its centre: the points between the
    fingers span 4 cm around y = −7 mm in the grasp frame; an empty region gives 0 for both."""
    points, normals = box_cloud
    evaluator = GraspEvaluator(points, normals, np.zeros(len(points), int))
    off, empty = _pose([0, 0, -1], [1, 0, 0], [0.007, 0, 0]), _pose([0, 0, -1], [1, 0, 0], [0.5, 0, 0])
    scores = evaluator.evaluate(np.stack([off, empty]))
    assert scores.middle[0] == pytest.approx(-0.007, abs=1e-3) and scores.width[0] == pytest.approx(0.04, abs=1e-3)
    assert scores.middle[1] == 0.0 and scores.width[1] == 0.0


def test_middle_follows_the_contacts_not_a_floor_that_the_pads_slide_over():
    """A 4 mm wall pinched at the grasp origin, with a floor (its normal along the approach) reaching 3 cm
    towards the right finger at the fingertips, as a mug's inner bottom does under a rim pinch: the
    closing region spans about 3 cm, but the pads meet the wall's two faces, so the middle stays at the wall."""
    rng = np.random.default_rng(0)
    faces = np.column_stack([rng.uniform(0.02, L, 2000), rng.choice([-0.002, 0.002], 2000), rng.uniform(-0.01, 0.01, 2000)])
    floor = np.column_stack([np.full(1000, L - 0.005), rng.uniform(-0.03, -0.002, 1000), rng.uniform(-0.01, 0.01, 1000)])
    normals = np.concatenate([np.column_stack([np.zeros(2000), np.sign(faces[:, 1]), np.zeros(2000)]),
                              np.tile([-1.0, 0.0, 0.0], (1000, 1))])
    scores = GraspEvaluator(np.concatenate([faces, floor]), normals, np.zeros(3000, int)).evaluate(np.eye(4)[None])
    assert scores.width[0] > 0.025, "the floor is in the closing region"
    assert scores.middle[0] == pytest.approx(0.0, abs=5e-4) and scores.antipodal[0] > 0.99


def test_occupancy_is_zero_when_empty_and_grows_with_the_points_inside():
    centre, half = GRIPPER.closing_region()
    axes = [np.arange(lo + 0.002, hi - 0.001, 0.0055) for lo, hi in zip(centre - half, centre + half)]
    inside = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    far = np.array([[1.0, 1.0, 1.0]])
    occupancy = []
    for count in (0, 1, 2, 10, 100, 500, len(inside)):
        points = np.concatenate([far, inside[:count]])
        normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
        occupancy.append(GraspEvaluator(points, normals, np.zeros(len(points), int)).evaluate(np.eye(4)[None]).occupancy[0])
    np.testing.assert_allclose(occupancy[:5], [0.0, 0.0, np.log(2), np.log(10), np.log(100)])
    assert occupancy[-1] == 6.0 and np.all(np.diff(occupancy) >= 0)



def test_no_poses_give_empty_scores():
    points = np.random.default_rng(0).uniform(-0.05, 0.05, (100, 3))
    evaluator = GraspEvaluator(points, np.tile([0.0, 0.0, 1.0], (100, 1)), np.zeros(100, int))
    for scores in (evaluator.evaluate(np.zeros((0, 4, 4))), evaluator.evaluate_robust(np.zeros((0, 4, 4)))):
        assert len(scores) == 0 and scores.score.shape == (0,)


# Robustness, symmetry, sampling


@pytest.fixture(scope="module")
def clutter_cloud():
    """A table and three boxes: points, smoothed normals, ids."""
    rng = np.random.default_rng(4)
    parts = [(_box((0.4, 0.4, 0.002), (0, 0, -0.001)), 8000, TABLE_ID)]
    for ident, (x, y) in enumerate([(-0.08, 0.0), (0.0, 0.05), (0.07, -0.03)]):
        size = rng.uniform(0.02, 0.05, 3)
        parts.append((_box(size, (x, y, size[2] / 2)), 2500, ident))
    points, normals, ids = _cloud(*parts)
    return points, smooth_normals(points, normals), ids


@pytest.fixture(scope="module")
def clutter(clutter_cloud):
    rng = np.random.default_rng(5)
    points, normals, ids = clutter_cloud
    objects = ids >= 0
    pairs = antipodal_pairs(points[objects], normals[objects])
    pairs = pairs[rng.choice(len(pairs), 60, replace=False)]
    designed = grasp_candidates(points[objects], pairs).grasps.poses
    random = _pose_batch(rng, 300, points[objects])
    return GraspEvaluator(points, normals, ids), np.concatenate([designed, random])


def _pose_batch(rng: np.random.Generator, n: int, near: np.ndarray) -> np.ndarray:
    """Random orientations, each with a random cloud point somewhere in its closing region."""
    return np.stack([_pose(rng.normal(size=3), rng.normal(size=3), near[k], rng.uniform(0, L))
                     for k in rng.integers(len(near), size=n)])


def test_robust_score_is_never_above_the_plain_score(clutter):
    evaluator, poses = clutter
    plain = evaluator.evaluate(poses)
    robust = evaluator.evaluate_robust(poses)
    assert np.all(robust.score <= plain.score)
    assert np.any(robust.score > 0) and np.any(robust.score < plain.score)
    np.testing.assert_array_equal(robust.antipodal, plain.antipodal)
    assert np.any(np.all(perturbations() == 0, axis=1))
    only_identity = evaluator.evaluate_robust(poses, np.zeros((1, 6)))
    np.testing.assert_array_equal(only_identity.score, plain.score)


def test_an_evaluator_for_another_hand_shares_the_cloud_and_judges_as_a_fresh_one(clutter, clutter_cloud):
    """`with_gripper` reuses the voxel grid; a thicker hand collides wherever the real one does, and more often."""
    from dataclasses import replace

    evaluator, poses = clutter
    thick = replace(GRIPPER, half_thickness=GRIPPER.half_thickness + 0.004, finger_length=GRIPPER.finger_length + 0.004)
    shared, fresh = evaluator.with_gripper(thick), GraspEvaluator(*clutter_cloud, thick)
    assert shared._cloud is evaluator._cloud and shared.gripper == thick and evaluator.gripper == GRIPPER
    np.testing.assert_array_equal(shared.evaluate(poses).collided, fresh.evaluate(poses).collided)
    real, grown = evaluator.evaluate(poses).collided, shared.evaluate(poses).collided
    assert np.all(grown[real]) and grown.sum() > real.sum()


def test_symmetric_grasps_score_identically(clutter):
    evaluator, poses = clutter
    plain, flipped = evaluator.evaluate(poses), evaluator.evaluate(symmetric_poses(poses))
    for field in ("antipodal", "occupancy", "collision_free", "object_id", "width", "score"):
        np.testing.assert_allclose(getattr(flipped, field), getattr(plain, field), atol=1e-6, err_msg=field)


def test_thin_plate_is_grasped_across_its_thickness():
    points, normals = _surface(_box((0.12, 0.12, 0.003)), 4000)
    grasps = sample_grasps(points, normals, np.zeros(len(points), int), np.random.default_rng(5), max_pairs=150).grasps
    assert len(grasps) > 0 and np.all(grasps.scores > 0)
    pinch = (np.abs(grasps.poses[:, 2, 1]) > 0.95) & (grasps.widths < 0.006)
    assert pinch.any()
    evaluator = GraspEvaluator(points, smooth_normals(points, normals), np.zeros(len(points), int))
    best = evaluator.evaluate(grasps.poses[pinch])
    assert np.all(best.collision_free) and np.all(best.occupancy > 0) and np.all(best.score > 0)


def test_mug_wall_is_pinched():
    outer = mf.Manifold.cylinder(0.09, 0.04, 0.04, 48)
    cavity = mf.Manifold.cylinder(0.09, 0.036, 0.036, 48).translate([0.0, 0.0, 0.004])
    solid = (outer - cavity).to_mesh()
    mesh = trimesh.Trimesh(np.asarray(solid.vert_properties)[:, :3], np.asarray(solid.tri_verts))
    points, normals = _surface(mesh, 6000)
    grasps = sample_grasps(points, normals, np.zeros(len(points), int), np.random.default_rng(6), max_pairs=300).grasps
    wall = (grasps.widths < 0.01) & (np.abs(grasps.poses[:, 2, 1]) < 0.2)
    assert wall.any(), "a thin grasp closing horizontally pinches the wall (the bottom would close vertically)"


def test_sample_grasps_rejects_an_evaluator_for_another_gripper(box_cloud):
    from s4g_drake.world.gripper import GripperGeometry

    points, normals = box_cloud
    other = GraspEvaluator(points, normals, np.zeros(len(points), int), gripper=GripperGeometry(finger_length=0.05))
    with pytest.raises(ValueError, match="gripper"):
        sample_grasps(points, normals, np.zeros(len(points), int), np.random.default_rng(0), evaluator=other)


# Bad input


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda p, n, i: smooth_normals(p.copy() * np.nan, n), "NaN"),
        (lambda p, n, i: smooth_normals(p, n * np.inf), "NaN, inf"),
        (lambda p, n, i: GraspEvaluator(p[:0], n[:0], i[:0]), "empty"),
        (lambda p, n, i: GraspEvaluator(p[:, :2], n, i), r"shape \(N, 3\)"),
        (lambda p, n, i: GraspEvaluator(p, n, i[:-1]), "ids"),
        (lambda p, n, i: GraspEvaluator(p, n, i.astype(float)), "ids"),
        (lambda p, n, i: GraspEvaluator(p, n, i).evaluate(np.eye(4)), r"\(N, 4, 4\)"),
        (lambda p, n, i: GraspEvaluator(p, n, i).evaluate(np.full((1, 4, 4), np.inf)), "NaN or inf"),
        (lambda p, n, i: estimate_normals(p, 0.01), "exactly one"),
        (lambda p, n, i: antipodal_pairs(p, n, min_score=0.0), "min_score"),
        (lambda p, n, i: grasp_candidates(p, antipodal_pairs(p, n), depths=[1.0]), "depths"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(box_cloud, call, message):
    points, normals = box_cloud
    with pytest.raises(ValueError, match=message):
        call(points, normals, np.zeros(len(points), int))


def test_a_small_cylinder_lying_on_the_table_has_fingertip_grasps():
    """Its antipodal contacts are about 21 mm up, so from above only a grasp holding them near the
    fingertips keeps the fingers off the table. With the midpoint at most 3/4 of the finger length
    down (the depths before the fingertip one) 3 top-down grasps of 400 pairs passed; now 26 do."""
    radius = 0.021
    cylinder = trimesh.creation.cylinder(radius, 0.08, sections=64)
    cylinder.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    cylinder.apply_translation([0, 0, radius])
    points, normals, ids = _cloud((cylinder, 6000, 0), (_box((0.3, 0.3, 0.002), (0, 0, -0.001)), 12000, TABLE_ID))
    grasps = sample_grasps(points, normals, ids, np.random.default_rng(3), max_pairs=400).grasps
    assert len(grasps) > 0
    down = grasps.poses[:, :3, 0] @ [0.0, 0.0, -1.0] > np.cos(np.radians(20))
    assert down.sum() >= 10
    tips = grasps.poses[down, 2, 3] - L * (grasps.poses[down, :3, 0] @ [0.0, 0.0, -1.0])
    assert np.all(tips > 0.0)
