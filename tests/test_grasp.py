"""The Grasp value types and the SE(3) helpers: exact identities and closed forms."""

import json

import numpy as np
import pytest
import torch

from s4g_drake.world.geometry import perturbations, rotation_from_6d, se3_exp, se3_log, symmetric_poses
from s4g_drake.world.grasp import Grasp, GraspArray
from s4g_drake.world.gripper import GRIPPER


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = rotation_from_6d(rng.normal(size=(n, 6)))
    poses[:, :3, 3] = rng.normal(scale=0.3, size=(n, 3))
    return poses


def _rotation_x(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_grasp_axes_are_the_pose_columns():
    pose = _random_poses(np.random.default_rng(0), 1)[0]
    grasp = Grasp.from_matrix(pose, score=2.5, width=0.03)
    np.testing.assert_array_equal(grasp.approach, pose[:3, 0])
    np.testing.assert_array_equal(grasp.closing, pose[:3, 1])
    np.testing.assert_array_equal(grasp.rotation, pose[:3, :3])
    np.testing.assert_array_equal(grasp.translation, pose[:3, 3])
    np.testing.assert_array_equal(grasp.as_matrix(), pose)
    assert (grasp.score, grasp.width) == (2.5, 0.03)
    with pytest.raises(ValueError):
        grasp.pose[0, 0] = 2.0


def test_symmetric_grasp_turns_half_way_about_the_approach_axis():
    grasp = Grasp.from_matrix(_random_poses(np.random.default_rng(1), 1)[0])
    flipped = grasp.symmetric()
    np.testing.assert_allclose(flipped.approach, grasp.approach)
    np.testing.assert_allclose(flipped.closing, -grasp.closing)
    np.testing.assert_allclose(flipped.translation, grasp.translation)
    np.testing.assert_allclose(flipped.symmetric().pose, grasp.pose)


def test_json_holds_plain_lists_and_round_trips():
    grasp = Grasp.from_matrix(_random_poses(np.random.default_rng(2), 1)[0], score=1.5, width=0.02)
    text = json.dumps(grasp.to_json())
    plain = json.loads(text)
    assert isinstance(plain["pose"], list) and len(plain["pose"]) == 4
    back = Grasp.from_json(plain)
    np.testing.assert_array_equal(back.pose, grasp.pose)
    assert (back.score, back.width) == (grasp.score, grasp.width)


@pytest.mark.parametrize(
    "pose, message",
    [
        (np.eye(3), "shape"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "proper rotation"),
        (np.diag([1.0, 1.1, 1.0, 1.0]), "proper rotation"),
        (np.full((4, 4), np.nan), "NaN"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "bottom row"),
    ],
)
def test_invalid_poses_are_rejected(pose, message):
    with pytest.raises(ValueError, match=message):
        Grasp(pose, 0.0, 0.01)


def test_negative_width_is_rejected():
    with pytest.raises(ValueError, match="width"):
        Grasp(np.eye(4), 0.0, -0.01)


def test_grasp_array_indexes_and_round_trips_through_npz(tmp_path):
    poses = _random_poses(np.random.default_rng(3), 5)
    grasps = GraspArray(poses, np.arange(5.0), np.full(5, 0.02))
    assert len(grasps) == 5
    assert isinstance(grasps[2], Grasp) and grasps[2].score == 2.0
    assert len(grasps[grasps.scores > 1.5]) == 3
    again = GraspArray.from_grasps(grasps.to_grasps())
    np.testing.assert_array_equal(again.poses, grasps.poses)
    np.savez(tmp_path / "grasps.npz", **grasps.as_arrays())
    with np.load(tmp_path / "grasps.npz") as data:
        loaded = GraspArray(**data)
    np.testing.assert_array_equal(loaded.scores, grasps.scores)
    assert len(GraspArray.from_grasps([])) == 0
    with pytest.raises(ValueError, match="scores"):
        GraspArray(poses, np.zeros(4), np.zeros(5))


def test_exp_of_zero_is_identity_and_exp_is_rigid():
    np.testing.assert_array_equal(se3_exp(np.zeros((1, 6)))[0], np.eye(4))
    T = se3_exp(np.random.default_rng(4).normal(scale=2.0, size=(200, 6)))
    R = T[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0, 0, 0, 1.0], (200, 4)))


def test_exp_of_a_rotation_about_x_is_that_rotation():
    for theta in (1e-4, 0.3, 2.0, np.pi):
        T = se3_exp(np.array([[theta, 0, 0, 0, 0, 0]]))[0]
        np.testing.assert_allclose(T[:3, :3], _rotation_x(theta), atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], 0.0, atol=1e-15)
    np.testing.assert_allclose(se3_exp(np.array([[0, 0, 0, 0.1, -0.2, 0.3]]))[0, :3, 3], [0.1, -0.2, 0.3])


def test_small_angle_series_agrees_with_first_order_and_with_closed_form():
    xi = np.random.default_rng(5).normal(size=(50, 6))
    tiny = 1e-6 * xi
    T = se3_exp(tiny)
    first_order = np.tile(np.eye(4), (50, 1, 1))
    first_order[:, :3, :3] += np.cross(np.eye(3)[None], tiny[:, None, :3])
    first_order[:, :3, 3] += tiny[:, 3:]
    np.testing.assert_allclose(T, first_order, atol=1e-11)
    axis = xi[:, :3] / np.linalg.norm(xi[:, :3], axis=1, keepdims=True)
    below, above = (se3_exp(np.concatenate([axis * angle, xi[:, 3:]], axis=1)) for angle in (0.01 - 1e-9, 0.01 + 1e-9))
    np.testing.assert_allclose(below, above, atol=1e-8)


def test_log_inverts_exp():
    rng = np.random.default_rng(6)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi - 1e-3, 296), [0.0, 1e-7, 5e-3, np.pi - 1e-6]])
    xi = np.concatenate([axes * angles[:, None], rng.normal(size=(300, 3))], axis=1)
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-8)


def test_perturbations_are_the_identity_the_width_height_grid_and_small_turns():
    twists = perturbations(0.005, 5.0)
    assert twists.shape == (15, 6)
    np.testing.assert_array_equal(twists[0], 0.0)
    assert (np.abs(twists).sum(axis=1) == 0).sum() == 1
    shifts = twists[np.all(twists[:, :3] == 0, axis=1)]
    assert len(shifts) == 9 and np.all(shifts[:, 3] == 0)
    assert {tuple(s) for s in np.round(shifts[:, 4:] / 0.005).astype(int)} == {(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)}
    turns = twists[np.any(twists[:, :3] != 0, axis=1)]
    np.testing.assert_allclose(np.sort(np.abs(turns[:, :3]).sum(axis=1)), np.deg2rad(5.0))
    assert np.all(turns[:, 3:] == 0) and len(turns) == 6
    assert perturbations(0.0, 0.0).shape == (1, 6)


def test_perturbations_act_in_the_grasp_frame():
    pose = _random_poses(np.random.default_rng(7), 1)[0]
    shift = np.array([[0, 0, 0, 0, 0.005, 0]])
    moved = pose @ se3_exp(shift)[0]
    np.testing.assert_allclose(moved[:3, 3] - pose[:3, 3], 0.005 * pose[:3, 1])
    adjoint = np.zeros((6, 6))
    R, t = pose[:3, :3], pose[:3, 3]
    adjoint[:3, :3] = adjoint[3:, 3:] = R
    adjoint[3:, :3] = np.cross(np.eye(3), t) @ R
    twist = np.array([[0.02, -0.05, 0.03, 0.004, 0.005, -0.002]])
    np.testing.assert_allclose(pose @ se3_exp(twist)[0], se3_exp(twist @ adjoint.T)[0] @ pose, atol=1e-12)


def test_gram_schmidt_gives_proper_rotations_for_numpy_and_torch():
    a = np.random.default_rng(8).normal(size=(500, 6))
    R = rotation_from_6d(a)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[:, :, 0], a[:, :3] / np.linalg.norm(a[:, :3], axis=1, keepdims=True))
    np.testing.assert_allclose(rotation_from_6d(np.concatenate([R[:, :, 0], R[:, :, 1]], axis=1)), R, atol=1e-10)
    tensor = torch.tensor(a, requires_grad=True)
    R_torch = rotation_from_6d(tensor)
    np.testing.assert_allclose(R_torch.detach().numpy(), R, atol=1e-10)
    R_torch.sum().backward()
    assert torch.isfinite(tensor.grad).all()
    with pytest.raises(ValueError, match="6"):
        rotation_from_6d(np.zeros((3, 5)))


def test_symmetric_poses_is_an_involution():
    poses = _random_poses(np.random.default_rng(9), 10)
    np.testing.assert_allclose(symmetric_poses(symmetric_poses(poses)), poses)


def test_a_grasp_file_reads_back_and_a_width_outside_the_hand_is_refused(tmp_path):
    from s4g_drake.grasping.detector import grasps_to_json
    from s4g_drake.world.grasp import read_grasps_json

    grasps = [Grasp(np.eye(4), 0.5, 0.03), Grasp(np.eye(4), 0.4, GRIPPER.max_opening)]
    path = tmp_path / "grasps.json"
    path.write_text(json.dumps(grasps_to_json(grasps)))
    np.testing.assert_allclose(read_grasps_json(path).widths, [0.03, GRIPPER.max_opening])
    wide = grasps_to_json([Grasp(np.eye(4), 0.5, 0.12)])
    path.write_text(json.dumps(wide))
    with pytest.raises(ValueError, match=r"grasps.json: width 0.1200 m is outside the hand's range \[0, 0.0850\] m"):
        read_grasps_json(path)
    path.write_text('{"grasps": [{"pose": [[1, 0], [0, 1]], "score": 1, "width": 0.01}]}')
    with pytest.raises(ValueError, match="not a grasp file"):
        read_grasps_json(path)


def test_grasp_arrays_concatenate_in_order():
    first = GraspArray(np.stack([np.eye(4)] * 2), [1.0, 2.0], [0.01, 0.02])
    second = GraspArray(np.eye(4)[None], [3.0], [0.03])
    both = GraspArray.concatenate([first, second])
    assert both.scores.tolist() == [1.0, 2.0, 3.0] and both.widths.tolist() == [0.01, 0.02, 0.03] and both.poses.shape == (3, 4, 4)
