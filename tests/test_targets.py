"""Target sets for the multiple-choice pose loss: recovery of contacts, per-point sets, samples, training."""

import json

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from s4g_drake.contact.labels import ASSOCIATION_RADIUS, ObjectGrasps, object_grasps
from s4g_drake.dataset.generate import load_objects
from s4g_drake.dataset.store import DatasetError, DatasetStore
from s4g_drake.dataset.targets import SceneTargets, label_indices, point_targets, scene_targets
from s4g_drake.network.train import TrainOptions, train
from s4g_drake.network.training_data import ViewSamples, split_scenes
from s4g_drake.world.grasp import GraspArray


def _pose(translation) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = translation
    return pose


def _targets(scores, owner, contact_x) -> SceneTargets:
    """Grasps whose two contacts lie at (x, ±0.03, 0), one per entry."""
    x = np.asarray(contact_x, float)
    contacts = np.stack([np.stack([x, np.full_like(x, 0.03), 0 * x], 1), np.stack([x, np.full_like(x, -0.03), 0 * x], 1)], 1)
    poses = np.stack([_pose([xi, 0.0, 0.1]) for xi in x])
    return SceneTargets(poses, contacts, np.asarray(scores, float), np.asarray(owner))


def test_a_point_gets_its_label_then_the_near_grasps_of_its_object_by_score():
    # grasp 0 is the label; 1 and 3 qualify (3 scores higher); 2 is another object's; 4 scores too low; 5 is too far.
    targets = _targets([4.0, 3.5, 4.0, 3.9, 2.0, 4.0], [0, 0, 1, 0, 0, 0], [0.0, 0.004, 0.0, -0.005, 0.0, 0.05])
    points = np.array([[0.0, 0.03, 0.0], [0.0, 0.5, 0.0]])
    index = point_targets(points, np.array([0, 0]), np.array([0, -1]), targets, 4)
    np.testing.assert_array_equal(index, [[0, 3, 1, -1], [-1, -1, -1, -1]])
    np.testing.assert_array_equal(point_targets(points, np.array([0, 0]), np.array([0, -1]), targets, 2), [[0, 3], [-1, -1]])
    np.testing.assert_array_equal(point_targets(points, np.array([0, 0]), np.array([0, -1]), targets, 1), [[0], [-1]])


def test_contacts_are_recovered_from_the_object_caches_and_foreign_grasps_refused():
    rng = np.random.default_rng(0)
    cached = ObjectGrasps(GraspArray(np.stack([_pose(rng.normal(size=3)) for _ in range(5)]), np.ones(5), np.full(5, 0.05)),
                          rng.normal(size=(5, 2, 3)))
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix(), [0.5, 0.1, 0.05]
    viable = (X @ cached.grasps.poses)[[3, 1]]
    found = scene_targets(X[None], [cached], viable, np.array([2.0, 1.0]), np.zeros(2, int))
    np.testing.assert_allclose(found.contacts, cached.contacts[[3, 1]] @ X[:3, :3].T + X[:3, 3], atol=1e-12)
    moved = viable.copy()
    moved[0, 0, 3] += 0.001
    with pytest.raises(DatasetError, match="not in the object caches"):
        scene_targets(X[None], [cached], moved, np.array([2.0, 1.0]), np.zeros(2, int))


def test_the_contacts_of_a_swept_grasp_are_those_of_its_cached_pair():
    """A grasp the labels found by sweeping a cached pair (`ObjectGrasps.swept`) is no cached grasp; its
    contacts come from the sweep, the pair the cached grasp had."""
    rng = np.random.default_rng(1)
    cached = ObjectGrasps(GraspArray(_pose([0.0, 0.0, 0.1])[None], np.ones(1), np.full(1, 0.04)),
                          np.array([[[0.0, 0.02, 0.0], [0.0, -0.02, 0.0]]]))
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), [0.4, 0.0, 0.05]
    swept = cached.swept()
    viable = X @ swept.grasps.poses[[5, 17]]
    found = scene_targets(X[None], [cached], viable, np.array([2.0, 1.0]), np.zeros(2, int))
    np.testing.assert_allclose(found.contacts, np.tile(cached.contacts[0] @ X[:3, :3].T + X[:3, 3], (2, 1, 1)), atol=1e-12)


def test_a_label_missing_from_the_scene_is_refused():
    poses = np.stack([_pose([0.1, 0, 0]), _pose([0.2, 0, 0])])
    rotation, translation = np.tile(np.eye(3), (3, 1, 1)), np.array([[0.2, 0, 0], [0, 0, 0], [0.1, 0, 0]])
    np.testing.assert_array_equal(label_indices(poses, rotation, translation, np.array([1, 0, 2])), [1, -1, 0])
    with pytest.raises(DatasetError, match="damaged"):
        label_indices(poses, rotation, translation + 0.01, np.array([1, 0, 2]))


def test_samples_carry_target_sets_of_near_viable_grasps_with_the_label_first(small_dataset):
    train_scenes, _ = split_scenes(small_dataset)
    single = ViewSamples(small_dataset, train_scenes, 800, augment=False)
    sets = ViewSamples(small_dataset, train_scenes, 800, augment=False, targets=4)
    assert sets[0]["rotation"].shape == (800, 4, 3, 3) and sets[0]["target_mask"].shape == (800, 4)
    library = {o.name: o for o in load_objects(DatasetStore(small_dataset).params()["objects"])}
    alternatives = 0
    for k in range(len(sets)):
        a, b = single[k], sets[k]
        torch.testing.assert_close(b["rotation"][:, 0], a["rotation"])
        torch.testing.assert_close(b["translation"][:, 0], a["translation"])
        assert b["target_mask"][:, 0].all()
        scene = sets.items[k][0]
        folder = small_dataset / "scenes" / f"scene_{scene:06d}"
        with np.load(folder / "scene.npz") as data:
            names = json.loads((folder / "scene.json").read_text())["object_names"]
            targets = scene_targets(data["object_poses"], [object_grasps(library[n]) for n in names],
                                    data["grasp_poses"], data["grasp_scores"], data["grasp_owner"])
        tree = cKDTree(targets.poses[:, :3, 3])
        point, column = np.nonzero(b["target_mask"][:, 1:].numpy() & (b["score_class"] > 0).numpy()[:, None])
        for p, c in zip(point, column + 1):
            g = tree.query(b["translation"][p, c].numpy())[1]
            np.testing.assert_allclose(targets.poses[g, :3, :3], b["rotation"][p, c].numpy(), atol=1e-5)
            near = np.linalg.norm(targets.contacts[g] - b["points"][p].numpy(), axis=1).min()
            assert near <= ASSOCIATION_RADIUS + 1e-6
        alternatives += len(point)
    assert alternatives > 0, "the small dataset should give some points more than one target"


def test_training_with_target_sets_reports_the_nearest_target_errors(small_dataset, tiny_config, tmp_path):
    out = tmp_path / "model.pt"
    metrics = train(TrainOptions(small_dataset, out, tiny_config, epochs=1, batch_size=2, targets=3))
    assert np.isfinite(metrics["val/nearest_rotation_error_deg"]) and np.isfinite(metrics["val/nearest_translation_error_mm"])
    assert torch.load(out, weights_only=False)["targets"] == 3
    with pytest.raises(DatasetError, match="targets"):
        train(TrainOptions(small_dataset, tmp_path / "b.pt", tiny_config, epochs=1, targets=0))
