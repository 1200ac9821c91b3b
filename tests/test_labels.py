"""Scene analysis and association: analytic scenes with known grasps."""

import numpy as np
import pytest
import trimesh

from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.evaluate import lowest_hand_point
from s4g_drake.contact.labels import GROUND_MARGIN, ObjectGrasps, SceneGrasps, analyse_scene, associate, class_thresholds, object_grasps, score_classes
from s4g_drake.world.geometry import perturbations
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, named_gripper
from tests.conftest import make_box_object

BOX = np.array([0.05, 0.04, 0.06])


def _top_down_grasp(centre: np.ndarray) -> np.ndarray:
    """Approach straight down (x = −z), closing along world y, fingers reaching 3 cm down the box."""
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]])
    pose[:3, 3] = centre + np.array([0, 0, BOX[2] / 2 + GRIPPER.finger_length - 0.03])
    return pose


def _cloud(boxes: list[np.ndarray], ids: list[int]):
    parts = []
    for centre, ident in zip(boxes, ids):
        mesh = trimesh.creation.box(BOX, trimesh.transformations.translation_matrix(centre))
        points, faces = trimesh.sample.sample_surface(mesh, 6000, seed=ident + 7)
        parts.append((points, mesh.face_normals[faces], np.full(len(points), ident)))
    return [np.concatenate(a) for a in zip(*parts)]


def _box_cache() -> ObjectGrasps:
    pose = _top_down_grasp(np.zeros(3))
    contacts = np.array([[[0, BOX[1] / 2, BOX[2] / 2 - 0.015], [0, -BOX[1] / 2, BOX[2] / 2 - 0.015]]])
    return ObjectGrasps(GraspArray(pose[None], np.array([4.0]), np.array([BOX[1]])), contacts)


def test_grasp_survives_alone_and_dies_when_a_neighbour_blocks_a_finger():
    centre = np.array([0.5, 0.0, 0.03])
    poses = np.array([np.eye(4)])
    poses[0, :3, 3] = centre
    alone = analyse_scene(poses, [_box_cache()], GraspEvaluator(*_cloud([centre], [0])))
    assert len(alone.grasps) == 1 and alone.grasps.scores[0] > 0
    neighbour = centre + [0, BOX[1] + 0.01, 0]
    blocked = analyse_scene(poses, [_box_cache()], GraspEvaluator(*_cloud([centre, neighbour], [0, 1])))
    assert len(blocked.grasps) == 0


def test_lowest_hand_point_is_the_fingertip_or_palm_corner():
    down = _top_down_grasp(np.zeros(3))
    assert lowest_hand_point(down[None])[0] == pytest.approx(down[2, 3] - GRIPPER.finger_length)
    sideways = np.eye(4)
    sideways[2, 3] = 0.1
    assert lowest_hand_point(sideways[None])[0] == pytest.approx(0.1 - GRIPPER.half_thickness)


def test_grasps_reaching_below_the_ground_are_dropped_before_scoring():
    """The ground test removes only grasps the full judge rejects too, and keeps the others' scores."""
    centre = np.array([0.5, 0.0, BOX[2] / 2])
    poses = np.array([np.eye(4)])
    poses[0, :3, 3] = centre
    deep = _top_down_grasp(np.zeros(3))
    deep[2, 3] -= 0.03 + GROUND_MARGIN  # the same grasp pushed down until its fingertips are in the table
    cache = _box_cache()
    cache = ObjectGrasps(GraspArray(np.concatenate([cache.grasps.poses, deep[None]]), np.array([4.0, 4.0]), np.full(2, BOX[1])),
                         np.concatenate([cache.contacts, cache.contacts]))
    points, normals, ids = _cloud([centre], [0])
    table = np.column_stack([np.random.default_rng(1).uniform([0.35, -0.15], [0.65, 0.15], (20000, 2)), np.zeros(20000)])
    judge = GraspEvaluator(np.concatenate([points, table]), np.concatenate([normals, np.tile([0, 0, 1.0], (len(table), 1))]),
                           np.concatenate([ids, np.full(len(table), -1)]))
    assert lowest_hand_point((poses[0] @ deep)[None])[0] < -GROUND_MARGIN
    plain, pruned = analyse_scene(poses, [cache], judge), analyse_scene(poses, [cache], judge, ground_z=0.0)
    assert len(pruned.grasps) == len(plain.grasps) == 1
    np.testing.assert_allclose(pruned.grasps.poses, plain.grasps.poses)
    np.testing.assert_allclose(pruned.grasps.scores, plain.grasps.scores)
    assert len(analyse_scene(poses, [ObjectGrasps(GraspArray(deep[None], [4.0], [BOX[1]]), cache.contacts[:1])], judge, ground_z=0.0,
                             sweep=False).grasps) == 0


def test_an_object_whose_cached_grasps_a_neighbour_blocks_is_swept_over_its_pairs_other_approaches():
    """A box under another (a slab across its top) loses its one cached grasp, from above; the same contact
    pair approached from the side is free, and the sweep finds it, with the pair's contacts. Without the
    sweep the box keeps no label; an object the cached grasps cover is not swept."""
    centre = np.array([0.5, 0.0, 0.03])
    poses = np.array([np.eye(4)])
    poses[0, :3, 3] = centre
    points, normals, ids = _cloud([centre, centre + [0, 0, BOX[2] + 0.005]], [0, 1])
    judge = GraspEvaluator(points, normals, ids)
    assert len(analyse_scene(poses, [_box_cache()], judge, sweep=False).grasps) == 0
    swept = analyse_scene(poses, [_box_cache()], judge)
    assert len(swept.grasps) > 0 and set(swept.owner.tolist()) == {0}
    assert np.all(swept.grasps.poses[:, 2, 0] > -0.9), "none comes from straight above"
    np.testing.assert_allclose(np.sort(swept.contacts[:, :, 1], axis=1), np.tile([-BOX[1] / 2, BOX[1] / 2], (len(swept.grasps), 1)))
    alone = analyse_scene(poses, [_box_cache()], GraspEvaluator(*_cloud([centre], [0])))
    assert len(alone.grasps) == 1, "covered by its cached grasp: no sweep"
    candidates = _box_cache().swept().grasps
    assert len(candidates) == 12 * 4, "its one pair at 12 approaches and 4 depths"
    np.testing.assert_allclose(np.abs(candidates.poses[:, :3, 1] @ [0, 1.0, 0]), 1.0, err_msg="all close along the pair's axis")


def test_association_gives_each_point_its_own_objects_grasp():
    a, b = np.array([0.45, 0.0, 0.03]), np.array([0.45, BOX[1] + 0.004, 0.03])
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[0, :3, 3], poses[1, :3, 3] = a, b
    cache = _box_cache()
    world = GraspArray(np.array([p @ cache.grasps.poses[0] for p in poses]), np.array([5.0, 1.0]), np.full(2, BOX[1]))
    contacts = np.array([cache.contacts[0] + p[:3, 3] for p in poses])
    scene = SceneGrasps(world, contacts, np.array([0, 1]))
    # Points on the facing sides: object 0's +y face and object 1's −y face, 4 mm apart, both near both grasps' contacts.
    points = np.array([a + [0, BOX[1] / 2, BOX[2] / 2 - 0.015], b - [0, BOX[1] / 2, -BOX[2] / 2 + 0.015]])
    labels = associate(points, np.array([0, 1]), scene, thresholds=np.array([3.0]))
    np.testing.assert_array_equal(labels.grasp_index, [0, 1])
    np.testing.assert_allclose(labels.score, [5.0, 1.0])
    np.testing.assert_array_equal(labels.score_class, [2, 1])
    np.testing.assert_allclose(labels.translation[1], world.poses[1, :3, 3])


def test_points_near_only_another_objects_grasps_are_negatives():
    cache = _box_cache()
    scene = SceneGrasps(cache.grasps, cache.contacts, np.array([0]))
    labels = associate(cache.contacts[0], np.array([1, 1]), scene, thresholds=np.array([3.0]))
    np.testing.assert_array_equal(labels.grasp_index, [-1, -1])
    np.testing.assert_array_equal(labels.score_class, [0, 0])


def test_points_with_no_grasp_nearby_are_negatives():
    scene = SceneGrasps(GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), np.zeros((0, 2, 3)), np.zeros(0, int))
    labels = associate(np.random.default_rng(0).uniform(size=(5, 3)), np.zeros(5, int), scene, np.array([2.0]))
    assert np.all(labels.score == 0) and np.all(labels.score_class == 0) and np.all(labels.grasp_index == -1)


def test_score_classes_and_thresholds():
    np.testing.assert_array_equal(score_classes(np.array([0.0, 0.5, 2.0, 2.5, 6.0]), np.array([2.0])), [0, 1, 2, 2, 2])
    caches = [ObjectGrasps(GraspArray(np.tile(np.eye(4), (4, 1, 1)), np.array([1.0, 2.0, 3.0, 4.0]), np.ones(4)), np.zeros((4, 2, 3)))]
    np.testing.assert_allclose(class_thresholds(caches), [2.5])
    with pytest.raises(ValueError, match="no viable grasp"):
        class_thresholds([ObjectGrasps(GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), np.zeros((0, 2, 3)))])


def test_object_cache_is_built_once_then_read_from_disk(tmp_path, monkeypatch):
    import s4g_drake.contact.labels as labels

    box = make_box_object(tmp_path, (0.05, 0.04, 0.06))
    built = object_grasps(box)
    assert len(built.grasps) > 0 and (tmp_path / "grasps.npz").is_file()
    # Every cached grasp pinches the box: its closing axis runs across two opposite faces.
    widths = built.grasps.widths
    assert np.all(widths <= 0.068 + 1e-9) and np.all(widths > 0.03)
    monkeypatch.setattr(labels, "build_object_grasps", lambda *a, **k: pytest.fail("cache was rebuilt"))
    again = object_grasps(box)
    np.testing.assert_array_equal(again.grasps.poses, built.grasps.poses)


def test_the_cache_key_covers_the_robustness_set(tmp_path, monkeypatch):
    import s4g_drake.contact.labels as labels

    box = make_box_object(tmp_path, (0.05, 0.04, 0.06))
    key = labels.cache_key(box)
    monkeypatch.setattr(labels, "perturbations", lambda: perturbations(0.005, 5.0))
    assert labels.cache_key(box) != key


def test_an_empty_scene_has_no_grasps_and_only_negatives():
    points, normals, ids = _cloud([np.array([0.5, 0.0, 0.03])], [-2])
    scene = analyse_scene(np.zeros((0, 4, 4)), [], GraspEvaluator(points, normals, ids))
    assert len(scene.grasps) == 0
    labels = associate(points[:50], ids[:50], scene, np.array([2.0]))
    assert np.all(labels.score_class == 0)


def test_a_cloud_with_nan_is_refused():
    points, normals, ids = _cloud([np.array([0.5, 0.0, 0.03])], [0])
    points[3] = np.nan
    with pytest.raises(ValueError, match="NaN|finite"):
        GraspEvaluator(points, normals, ids)


def _pose_with_approach(approach: np.ndarray, origin: np.ndarray) -> np.ndarray:
    x = approach / np.linalg.norm(approach)
    y = np.cross(x, [0.0, 1.0, 0.0]) if abs(x[1]) < 0.9 else np.cross(x, [1.0, 0.0, 0.0])
    y /= np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = origin
    return pose


def test_the_view_rule_takes_the_near_best_grasp_approaching_along_the_camera_ray():
    point = np.array([0.5, 0.0, 0.05])
    camera = np.array([0.0, 0.0, 1.0])
    ray = (point - camera) / np.linalg.norm(point - camera)
    approaches = {"far side, best": ([-1.0, 0.0, 0.0], 5.0), "top-down, near-best": ([0.0, 0.0, -1.0], 4.5),
                  "along the ray, poor": (ray, 3.0)}
    poses = np.array([_pose_with_approach(np.asarray(a), point) for a, _ in approaches.values()])
    scores = np.array([s for _, s in approaches.values()])
    contacts = np.tile(point + [0.0, 0.003, 0.0], (3, 2, 1))
    scene = SceneGrasps(GraspArray(poses, scores, np.full(3, 0.03)), contacts, np.zeros(3, int))
    best = associate(point[None], np.zeros(1, int), scene, np.array([4.0]))
    view = associate(point[None], np.zeros(1, int), scene, np.array([4.0]), camera=camera)
    assert best.grasp_index.tolist() == [0] and view.grasp_index.tolist() == [1]
    np.testing.assert_allclose(view.score, [4.5])
    np.testing.assert_allclose(view.rotation[0], poses[1, :3, :3])
    loose = associate(point[None], np.zeros(1, int), scene, np.array([4.0]), camera=camera, tolerance=0.5)
    assert loose.grasp_index.tolist() == [2]


def test_a_cylinder_lying_near_the_opening_keeps_its_deep_grasp_under_the_robustness_set():
    """A 58 mm cylinder on its side, 5 mm from each open finger of the S4G paper's 68 mm hand, grasped at the
    fingertips to clear the floor: the default set (±2.5 mm, ±1.5°) and the project's former one (±5 mm,
    ±2.5°) keep it; ±5° turns about the finger base push a fingertip 7 mm into it."""
    paper = named_gripper("s4g")
    radius = 0.029
    cylinder = trimesh.creation.cylinder(radius, 0.12, sections=96, transform=trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    cylinder.apply_translation([0.0, 0.0, radius])
    floor = trimesh.creation.box([0.3, 0.3, 0.01], trimesh.transformations.translation_matrix([0, 0, -0.005]))
    parts = []
    for mesh, ident in ((cylinder, 0), (floor, -1)):
        points, faces = trimesh.sample.sample_surface_even(mesh, 40000 if ident < 0 else 12000, seed=3)
        parts.append((points, mesh.face_normals[faces], np.full(len(points), ident)))
    evaluator = GraspEvaluator(*[np.concatenate(a) for a in zip(*parts)], gripper=paper)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]])
    pose[:3, 3] = [0.0, 0.0, radius + 8 / 9 * paper.finger_length]
    assert lowest_hand_point(pose[None], paper)[0] > 0
    assert evaluator.evaluate(pose[None]).score[0] > 0.9
    assert evaluator.evaluate_robust(pose[None]).score[0] > 0.9
    assert evaluator.evaluate_robust(pose[None], perturbations(0.005, 2.5)).score[0] > 0.9
    assert evaluator.evaluate_robust(pose[None], perturbations(0.005, 5.0)).score[0] == 0
