"""The S4G network: point ops, configs, model shapes, losses, and that it can overfit one scene."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from s4g_drake.network import (
    LossConfig,
    NetworkConfig,
    S4GNet,
    S4GOutput,
    ball_query,
    blend,
    farthest_point_sample,
    gather,
    load_network_config,
    ops,
    s4g_loss,
    symmetric_rotation_error_deg,
    symmetric_rotation_loss,
    three_nn_weights,
)
from s4g_drake.network.model import fold_batch_norm
from s4g_drake.network.neighbourhoods import find_neighbourhoods
from s4g_drake.world.config import ConfigError
from s4g_drake.world.geometry import rotation_from_6d
from s4g_drake.world.gripper import GRIPPER

FLIP = torch.diag(torch.tensor([1.0, -1.0, -1.0]))


def tiny_config() -> NetworkConfig:
    """The paper's architecture shrunk to 1024-point clouds, for fast tests."""
    return NetworkConfig(
        num_points=1024,
        sa_centroids=[256, 64, 16],
        sa_radii=[0.05, 0.12, 0.3],
        sa_neighbours=[16, 16, 16],
        sa_mlps=[[16, 16, 32], [32, 32, 64], [64, 64, 128]],
        fp_mlps=[[64, 64], [32, 32], [32, 32]],
        head_mlp=[64, 32],
    )


def random_rotations(n: int, seed: int = 0) -> torch.Tensor:
    return rotation_from_6d(torch.randn(n, 6, generator=torch.Generator().manual_seed(seed)))


def axis_rotation(axis: int, angle: torch.Tensor) -> torch.Tensor:
    """(n, 3, 3) rotations by `angle` (radians) about coordinate axis 0, 1 or 2."""
    i, j = [a for a in range(3) if a != axis]
    R = torch.eye(3).repeat(len(angle), 1, 1)
    R[:, i, i], R[:, j, j] = torch.cos(angle), torch.cos(angle)
    R[:, i, j], R[:, j, i] = -torch.sin(angle), torch.sin(angle)
    return R


def clustered_cloud(n: int = 2000, seed: int = 0) -> torch.Tensor:
    """(1, n, 3): 90 % of the points in one tight cluster, the rest spread over a 1 m cube."""
    rng = np.random.default_rng(seed)
    dense = rng.normal(0.0, 0.01, (int(0.9 * n), 3))
    sparse = rng.uniform(-0.5, 0.5, (n - len(dense), 3))
    return torch.tensor(np.concatenate([dense, sparse]), dtype=torch.float32)[None]


def scene_cloud(n: int, seed: int = 0) -> torch.Tensor:
    """(1, n, 3) points on a table patch with two boxes on it, centred on their mean."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.2, 0.2, (n // 2, 2)), np.zeros(n // 2)]
    m = n - len(table)
    box = rng.uniform([-0.05, -0.04, 0.0], [0.05, 0.04, 0.08], (m, 3))
    box[: m // 2, 0] += 0.1
    box[m // 2 :, 0] -= 0.1
    cloud = np.concatenate([table, box])
    return torch.tensor(cloud - cloud.mean(0), dtype=torch.float32)[None]


def assert_proper_rotations(R: torch.Tensor) -> None:
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    assert torch.allclose(R.transpose(-2, -1) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[:-2]), atol=1e-5)


# --- rotations and losses -------------------------------------------------------------------


def test_gram_schmidt_gives_proper_rotations_that_follow_the_6d_input() -> None:
    a = torch.randn(4000, 6, generator=torch.Generator().manual_seed(1)) * 3
    R = rotation_from_6d(a)
    assert_proper_rotations(R)
    first = a[:, :3] / a[:, :3].norm(dim=1, keepdim=True)
    assert torch.allclose(R[:, :, 0], first, atol=1e-6)
    assert torch.all((R[:, :, 1] * a[:, 3:]).sum(1) >= 0)


def test_symmetric_rotation_loss_is_zero_for_both_symmetric_ground_truths() -> None:
    R = random_rotations(500)
    assert torch.allclose(symmetric_rotation_loss(R, R), torch.zeros(500), atol=1e-10)
    assert torch.allclose(symmetric_rotation_loss(R @ FLIP, R), torch.zeros(500), atol=1e-10)
    tilted = R @ axis_rotation(1, torch.full((500,), 0.3))
    assert torch.all(symmetric_rotation_loss(tilted, R) > 0.1)
    assert torch.all(symmetric_rotation_loss(random_rotations(500, seed=1), R) > 0)


def test_symmetric_rotation_error_measures_the_angle_to_the_nearer_twin() -> None:
    R = random_rotations(300)
    angle = torch.linspace(0.0, np.pi, 300)
    assert torch.allclose(symmetric_rotation_error_deg(R, R), torch.zeros(300), atol=1e-2)
    assert torch.allclose(symmetric_rotation_error_deg(R @ FLIP, R), torch.zeros(300), atol=1e-2)
    about_y = symmetric_rotation_error_deg(R @ axis_rotation(1, angle), R)
    assert torch.allclose(about_y, torch.rad2deg(angle), atol=1e-2)
    about_x = symmetric_rotation_error_deg(R @ axis_rotation(0, angle), R)
    assert torch.allclose(about_x, torch.rad2deg(torch.minimum(angle, np.pi - angle)), atol=1e-2)


def fake_output(logits: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> S4GOutput:
    return S4GOutput(logits.requires_grad_(), rotation.requires_grad_(), translation.requires_grad_())


def test_the_width_term_is_the_mean_absolute_width_error_at_viable_points() -> None:
    B, N = 1, 40
    g = torch.Generator().manual_seed(1)
    labels = torch.randint(0, 3, (B, N), generator=g)
    R, t = random_rotations(B * N).view(B, N, 3, 3), torch.randn(B, N, 3, generator=g)
    width, predicted = torch.rand(B, N, generator=g) * 0.08, torch.rand(B, N, generator=g) * 0.08
    out = S4GOutput(torch.randn(B, N, 3, generator=g), R, t, predicted)
    terms = s4g_loss(out, labels, R, t, width=width)
    viable = labels > 0
    assert torch.isclose(terms.width, (predicted - width).abs()[viable].mean())
    assert torch.isclose(terms.total, terms.score + 20 * terms.width, atol=1e-4)
    with pytest.raises(ValueError, match="no width labels"):
        s4g_loss(out, labels, R, t)


def test_the_width_head_predicts_within_the_hands_stroke() -> None:
    model = S4GNet(dataclasses.replace(tiny_config(), width_head=True)).eval()
    points = torch.randn(1, 1024, 3) * 0.1
    with torch.no_grad():
        out = model(points)
    assert out.width.shape == (1, 1024) and bool(((out.width > 0) & (out.width < GRIPPER.max_opening)).all())
    assert S4GNet(tiny_config()).eval()(points).width is None


def test_loss_weights_its_terms_and_supervises_poses_only_at_viable_points() -> None:
    B, N = 2, 50
    g = torch.Generator().manual_seed(0)
    labels = torch.randint(0, 3, (B, N), generator=g)
    gt_R, gt_t = random_rotations(B * N).view(B, N, 3, 3), torch.randn(B, N, 3, generator=g)
    out = fake_output(
        torch.randn(B, N, 3, generator=g),
        random_rotations(B * N, seed=2).view(B, N, 3, 3),
        torch.randn(B, N, 3, generator=g),
    )
    terms = s4g_loss(out, labels, gt_R, gt_t)
    viable = labels > 0
    expected_rot = symmetric_rotation_loss(out.rotation, gt_R)[viable].mean()
    expected_t = (out.translation - gt_t).norm(dim=-1)[viable].mean()
    weights = torch.tensor([0.5, 1.0, 1.0])[labels]
    nll = -torch.log_softmax(out.logits, -1).gather(-1, labels[..., None])[..., 0]
    expected_score = (weights * nll).sum() / weights.sum()
    assert torch.isclose(terms.rotation, expected_rot) and torch.isclose(terms.translation, expected_t)
    assert torch.isclose(terms.score, expected_score)
    assert torch.isclose(terms.total, 5 * expected_rot + 20 * expected_t + expected_score)
    assert set(terms.as_floats()) == {"total", "rotation", "translation", "score", "width"} and terms.width == 0

    gt_R[~viable], gt_t[~viable] = gt_R[~viable] * 0 + FLIP, gt_t[~viable] + 100
    assert torch.isclose(s4g_loss(out, labels, gt_R, gt_t).total, terms.total)


def test_target_sets_take_each_points_nearest_target_and_ignore_masked_ones() -> None:
    B, N, K = 1, 40, 3
    g = torch.Generator().manual_seed(1)
    labels = torch.ones(B, N, dtype=torch.long)
    out = fake_output(torch.randn(B, N, 3, generator=g), random_rotations(N, seed=3).view(B, N, 3, 3), torch.randn(B, N, 3, generator=g))
    R = random_rotations(B * N * K, seed=4).view(B, N, K, 3, 3).clone()
    t = torch.randn(B, N, K, 3, generator=g)
    hit = torch.randint(0, K, (B, N), generator=g)
    rows = torch.arange(B)[:, None], torch.arange(N)[None]
    R[(*rows, hit)], t[(*rows, hit)] = out.rotation, out.translation
    mask = torch.ones(B, N, K, dtype=torch.bool)
    exact = s4g_loss(out, labels, R, t, target_mask=mask)
    assert exact.rotation < 1e-6 and exact.translation < 1e-5
    mask[(*rows, hit)] = False
    mask[..., 0] |= ~mask.any(-1)
    assert s4g_loss(out, labels, R, t, target_mask=mask).rotation > 0.1
    single = s4g_loss(out, labels, R[:, :, 0], t[:, :, 0])
    one_set = s4g_loss(out, labels, R[:, :, :1], t[:, :, :1], target_mask=torch.ones(B, N, 1, dtype=torch.bool))
    assert torch.isclose(single.total, one_set.total)
    with pytest.raises(ValueError, match="at least one target"):
        s4g_loss(out, labels, R, t, target_mask=torch.zeros(B, N, K, dtype=torch.bool))


def _turned_about_closing_axis(R: torch.Tensor, angle: float) -> torch.Tensor:
    c, s = np.cos(angle), np.sin(angle)
    return R @ torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=R.dtype)


def test_the_translation_term_compares_anchor_points() -> None:
    """Two grasps of one contact pair, approaches 60° apart about the closing axis, share the anchor point
    half a finger length ahead of the base: no translation loss at that anchor, a large one at the base."""
    R = random_rotations(10).view(1, 10, 3, 3)
    t, anchor = torch.randn(1, 10, 3) * 0.1, 0.045
    turned = _turned_about_closing_axis(R, np.pi / 3)
    same_anchor = t + anchor * (R[..., :, 0] - turned[..., :, 0])
    out = fake_output(torch.randn(1, 10, 3), turned, same_anchor)
    classes = torch.ones(1, 10, dtype=torch.long)
    assert s4g_loss(out, classes, R, t, anchor=anchor).translation < 1e-5
    assert s4g_loss(out, classes, R, t).translation == pytest.approx(anchor, rel=1e-4)


def test_poses_at_turns_the_predicted_anchor_into_the_grasp_origin() -> None:
    torch.manual_seed(0)
    anchored = S4GNet(dataclasses.replace(tiny_config(), translation_anchor=0.5)).eval()
    base = S4GNet(tiny_config()).eval()
    base.load_state_dict(anchored.state_dict())
    features, points = torch.randn(7, base.fp[-1].mlp.out_channels), torch.randn(7, 3)
    R, t = anchored.poses_at(features, points)
    R0, t0 = base.poses_at(features, points)
    torch.testing.assert_close(R, R0)
    torch.testing.assert_close(t + anchored.anchor * R[:, :, 0], t0)
    assert anchored.anchor == pytest.approx(0.5 * GRIPPER.finger_length)


def test_loss_pose_terms_vanish_without_viable_points() -> None:
    out = fake_output(torch.randn(1, 20, 3), random_rotations(20).view(1, 20, 3, 3), torch.randn(1, 20, 3))
    terms = s4g_loss(
        out,
        torch.zeros(1, 20, dtype=torch.long),
        torch.eye(3).expand(1, 20, 3, 3),
        torch.zeros(1, 20, 3),
        LossConfig(class_weights=[0.5, 1.0, 1.0]),
    )
    assert terms.rotation == 0 and terms.translation == 0
    terms.total.backward()
    assert torch.isfinite(out.logits.grad).all() and torch.all(out.translation.grad == 0)


# --- point ops ---------------------------------------------------------------------------------


@pytest.mark.parametrize("n_points", [2000, 200], ids=["quickfps", "vanilla"])
def test_fps_picks_distinct_points_that_cover_a_clustered_cloud(n_points: int) -> None:
    cloud = clustered_cloud(n_points)
    picks = farthest_point_sample(cloud, 100)
    assert picks.shape == (1, 100) and picks.dtype == torch.long
    assert len(picks.unique()) == 100
    assert torch.equal(picks, farthest_point_sample(cloud.clone(), 100))

    def coverage(index: np.ndarray) -> float:
        return cKDTree(cloud[0, index].numpy()).query(cloud[0].numpy())[0].max()

    random = [coverage(np.random.default_rng(s).choice(n_points, 100, replace=False)) for s in range(5)]
    assert coverage(picks[0].numpy()) < 0.5 * min(random)


@pytest.mark.parametrize("backend", [ops._ball_query_kdtree, ops._ball_query_dense], ids=["kdtree", "dense"])
def test_ball_query_returns_the_first_k_in_ball_points_padded_with_the_first(backend: Callable) -> None:
    cloud = scene_cloud(3000).double()[0]
    centres = cloud[::37]
    radius, k = 0.03, 24
    got = backend(cloud, centres, radius, k).numpy()
    distance = np.linalg.norm(centres.numpy()[:, None] - cloud.numpy()[None], axis=-1)
    assert got.shape == (len(centres), k)
    assert np.all(distance[np.arange(len(centres))[:, None], got] <= radius)
    for row, found in zip(distance <= radius, got):
        inside = np.flatnonzero(row)[:k]
        assert np.array_equal(found[: len(inside)], inside)
        assert np.all(found[len(inside) :] == inside[0])
    assert (distance <= radius).sum(1).max() > k > (distance <= radius).sum(1).min()


def test_ball_query_batches_and_falls_back_to_the_nearest_point_for_an_empty_ball() -> None:
    cloud = scene_cloud(500).repeat(2, 1, 1)
    centres = torch.tensor([[[5.0, 0.0, 0.0]], [[0.0, 0.0, 5.0]]])
    got = ball_query(cloud, centres, 0.01, 4)
    nearest = (cloud - centres).norm(dim=-1).argmin(-1)
    assert torch.equal(got, nearest[:, None, None].expand(2, 1, 4))
    assert torch.equal(ops._ball_query_dense(cloud[0], centres[0], 0.01, 4), got[0])


SPACING = 0.01
LINEAR = np.array([[1.0, -2.0], [0.5, 3.0], [2.0, 0.0]]), np.array([0.3, -0.1])


def triangular_lattice(size: int = 20) -> np.ndarray:
    """(size², 3) points of a triangular lattice of side SPACING in the z = 0.2 plane, index i·size + j."""
    i, j = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    x = SPACING * (i + 0.5 * j)
    y = SPACING * np.sqrt(3) / 2 * j
    return np.c_[x.ravel(), y.ravel(), np.full(x.size, 0.2)]


def as_cloud(a: np.ndarray) -> torch.Tensor:
    return torch.tensor(a, dtype=torch.float64)[None]


@pytest.mark.parametrize("on_cpu", [True, False], ids=["kdtree", "dense"])
def test_three_nn_interpolation_is_exact_for_a_linear_field_at_equidistant_points(
    on_cpu: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Inverse-distance weighting reproduces a linear field wherever the 3 neighbours are
    equidistant (here: centroids of lattice triangles), and any field at the known points."""
    monkeypatch.setattr(ops, "_on_cpu", lambda xyz: on_cpu)
    known = triangular_lattice()
    field = known @ LINEAR[0] + LINEAR[1]
    centroids = (
        known[5 * 20 + 5] + np.c_[SPACING * (np.arange(8) + 0.5), np.full(8, SPACING * np.sqrt(3) / 6), np.zeros(8)]
    )
    at_centroids = blend(as_cloud(field), *three_nn_weights(as_cloud(known), as_cloud(centroids)))[0].numpy()
    assert np.allclose(at_centroids, centroids @ LINEAR[0] + LINEAR[1], atol=1e-9)
    at_known = blend(as_cloud(field), *three_nn_weights(as_cloud(known), as_cloud(known[::7])))[0].numpy()
    assert np.allclose(at_known, field[::7], atol=1e-6)


def test_three_nn_interpolation_backends_agree_and_propagate_gradients() -> None:
    g = torch.Generator().manual_seed(0)
    known, query = (
        torch.rand(2, 200, 3, generator=g, dtype=torch.float64),
        torch.rand(2, 700, 3, generator=g, dtype=torch.float64),
    )
    feats = torch.randn(2, 200, 5, generator=g, dtype=torch.float64, requires_grad=True)
    d_tree, i_tree = ops._three_nn_kdtree(known[1], query[1])
    d_dense, i_dense = ops._three_nn_dense(known[1], query[1])
    assert torch.equal(i_tree, i_dense) and torch.allclose(d_tree, d_dense, atol=1e-12)
    constant = blend(torch.ones(2, 200, 1, dtype=torch.float64), *three_nn_weights(known, query))
    assert torch.allclose(constant, torch.ones_like(constant))
    out = blend(feats, *three_nn_weights(known, query))
    out.sum().backward()
    assert torch.allclose(feats.grad.sum(1), torch.full((2, 5), 700.0, dtype=torch.float64))


def test_gather_picks_points_per_cloud() -> None:
    values = torch.arange(2 * 4 * 2, dtype=torch.float32).view(2, 4, 2)
    index = torch.tensor([[[3, 0]], [[1, 1]]])
    assert torch.equal(gather(values, index), torch.stack([values[0, [3, 0]], values[1, [1, 1]]])[:, None])


# --- configs and the network ---------------------------------------------------------------


def test_named_configs_load_and_the_paper_one_is_the_default() -> None:
    assert load_network_config("paper") == NetworkConfig(width_head=True)
    cpu = load_network_config("cpu")
    assert cpu.num_points == 8192 and cpu.sa_centroids == [2048, 512, 128] and cpu.sa_radii == [0.02, 0.08, 0.32]


def test_config_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="neither"):
        load_network_config("nonexistent")
    bad = tmp_path / "bad.yaml"
    bad.write_text("sa_radii: [0.02, 0.08]\n")
    with pytest.raises(ConfigError, match="sa_radii"):
        load_network_config(bad)
    bad.write_text("num_pionts: 10\n")
    with pytest.raises(ConfigError, match="num_pionts"):
        load_network_config(bad)
    with pytest.raises(ConfigError, match="class_weights"):
        S4GNet(dataclasses.replace(tiny_config(), loss=LossConfig(class_weights=[1.0])))
    with pytest.raises(ConfigError, match="translation_anchor must be in"):
        S4GNet(dataclasses.replace(tiny_config(), translation_anchor=1.5))


@pytest.mark.parametrize("name", ["cpu", "paper"])
def test_network_outputs_per_point_grasps(name: str) -> None:
    """Both named configs at their own cloud size (the paper's: 25600 points, a few seconds)."""
    config = load_network_config(name)
    torch.manual_seed(0)
    net = S4GNet(config).eval()
    points = scene_cloud(config.num_points)
    with torch.inference_mode():
        out = net(points)
    n = config.num_points
    assert out.logits.shape == (1, n, config.n_classes)
    assert out.rotation.shape == (1, n, 3, 3) and out.translation.shape == (1, n, 3)
    assert_proper_rotations(out.rotation)
    assert torch.equal(out.translation, points)


def test_network_gives_the_same_output_on_the_dense_back_end(monkeypatch: pytest.MonkeyPatch) -> None:
    """The accelerator path (chunked dense neighbour search), forced on the CPU, matches the k-d tree path."""
    torch.manual_seed(0)
    net = S4GNet(tiny_config()).double().eval()
    points = scene_cloud(1024).double()
    with torch.no_grad():
        tree = net(points)
        monkeypatch.setattr(ops, "_on_cpu", lambda xyz: False)
        dense = net(points)
    for a, b in [(tree.logits, dense.logits), (tree.rotation, dense.rotation), (tree.translation, dense.translation)]:
        assert torch.allclose(a, b, atol=1e-9)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_network_runs_on_cuda_like_on_the_cpu() -> None:
    torch.manual_seed(0)
    config = tiny_config()
    net = S4GNet(config).eval()
    points = scene_cloud(config.num_points)
    with torch.no_grad():
        cpu = net(points)
        gpu = net.cuda()(points.cuda())
    assert torch.allclose(cpu.logits, gpu.logits.cpu(), atol=1e-4)
    assert torch.allclose(cpu.translation, gpu.translation.cpu(), atol=1e-5)
    classes, R, t = synthetic_labels(points)
    net.train()
    s4g_loss(net(points.cuda()), classes.cuda(), R.cuda(), t.cuda()).total.backward()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_network_rejects_bad_input() -> None:
    net = S4GNet(tiny_config()).eval()
    points = scene_cloud(1024)
    for bad, message in [
        (points[0], "shape"),
        (points[..., :2], "shape"),
        (points.double(), "float32"),
        (points.long(), "float32"),
        (points[:, :100], "at least 256"),
        (points.numpy(), "tensor"),
    ]:
        with pytest.raises(ValueError, match=message):
            net(bad)
    points[0, 5, 1] = torch.nan
    with pytest.raises(ValueError, match="NaN"):
        net(points)
    with pytest.raises(ValueError, match="shape"):
        farthest_point_sample(torch.zeros(10, 3), 2)
    with pytest.raises(ValueError, match="cannot sample"):
        farthest_point_sample(torch.zeros(1, 10, 3), 11)
    with pytest.raises(ValueError, match="batch size"):
        ball_query(torch.zeros(2, 10, 3), torch.zeros(1, 2, 3), 0.1, 4)
    points = scene_cloud(1024)
    other = find_neighbourhoods(points[:, :512], net.config)
    with pytest.raises(ValueError, match=r"neighbourhoods do not fit points \(B, N\) = \(1, 1024\)"):
        net(points, other)
    with pytest.raises(ValueError, match="either `at` or precomputed neighbourhoods"):
        net.features(points, torch.zeros(1, 3, dtype=torch.long), find_neighbourhoods(points, net.config))


def test_loss_rejects_mismatched_labels() -> None:
    out = fake_output(torch.randn(1, 10, 3), random_rotations(10).view(1, 10, 3, 3), torch.zeros(1, 10, 3))
    R, t = torch.eye(3).expand(1, 10, 3, 3), torch.zeros(1, 10, 3)
    with pytest.raises(ValueError, match="integer"):
        s4g_loss(out, torch.zeros(1, 10), R, t)
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        s4g_loss(out, torch.full((1, 10), 3), R, t)
    with pytest.raises(ValueError, match="shapes"):
        s4g_loss(out, torch.zeros(1, 10, dtype=torch.long), R[:, :5], t)
    with pytest.raises(ValueError, match="NaN"):
        s4g_loss(out, torch.zeros(1, 10, dtype=torch.long), R, t + torch.nan)


def synthetic_labels(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Made-up labels that depend on the geometry: box points are viable (class by side),
    with a rotation turning with x and a grasp centre 2 cm above the point."""
    p = points[0]
    viable = p[:, 2] > p[:, 2].min() + 0.005
    classes = torch.where(viable, 1 + (p[:, 0] > 0).long(), 0)
    R = axis_rotation(2, 3.0 * p[:, 0]) @ axis_rotation(1, torch.full((len(p),), np.pi / 2))
    t = p + torch.tensor([0.0, 0.0, 0.02])
    return classes[None], R[None], t[None]


@pytest.fixture
def one_thread():
    """Run a test on one torch thread: the tiny network gains nothing from more, and
    on a shared, oversubscribed CPU every extra thread stalls each parallel op."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_network_overfits_one_scene(one_thread: None) -> None:
    torch.manual_seed(0)
    config = tiny_config()
    net = S4GNet(config)
    points = scene_cloud(config.num_points)
    classes, R, t = synthetic_labels(points)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    history = []
    for _ in range(300):
        terms = s4g_loss(net(points), classes, R, t, config.loss)
        optimiser.zero_grad()
        terms.total.backward()
        optimiser.step()
        history.append(terms.as_floats())
    first, last = history[0], {k: np.mean([h[k] for h in history[-10:]]) for k in history[0]}
    assert last["total"] < 0.05 * first["total"]
    assert last["rotation"] < 0.05 * first["rotation"] and last["translation"] < 0.2 * first["translation"]
    net.eval()
    with torch.no_grad():
        out = net(points)
    viable = classes[0] > 0
    assert (out.logits[0].argmax(-1) == classes[0]).float().mean() > 0.95
    assert symmetric_rotation_error_deg(out.rotation[0, viable], R[0, viable]).median() < 5.0
    assert (out.translation[0, viable] - t[0, viable]).norm(dim=-1).median() < 0.005


def test_training_max_pool_gives_the_weights_the_gradients_of_amax_over_repeated_members() -> None:
    torch.manual_seed(7)
    model = S4GNet(tiny_config()).double().train()
    base = scene_cloud(model.config.num_points // 2, seed=8).double()
    points = base[:, torch.from_numpy(np.random.default_rng(1).choice(base.shape[1], model.config.num_points))]
    found = find_neighbourhoods(points, model.config)
    layer, sample, ball = model.sa[0], found.samples[0], found.balls[0]
    assert (ball.sort(-1).values.diff(dim=-1) == 0).any(), "the balls should repeat members (padding, points drawn twice)"
    weights = list(layer.parameters())
    centres, pooled = layer(points, None, sample, ball)
    grouped = (gather(points, ball) - centres[:, :, None]) / layer.radius
    reference = layer.mlp(grouped).amax(2)
    torch.testing.assert_close(pooled, reference, rtol=0, atol=0)
    probe = torch.randn_like(pooled)
    for got, want in zip(torch.autograd.grad((pooled * probe).sum(), weights), torch.autograd.grad((reference * probe).sum(), weights)):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_folded_batch_norm_and_pose_heads_on_chosen_points_match_the_full_pass() -> None:
    torch.manual_seed(3)
    model = S4GNet(tiny_config())
    points = scene_cloud(model.config.num_points, seed=4)
    model.train()
    model(points)  # one training pass gives the batch norms non-trivial running statistics
    model.eval()
    with torch.no_grad():
        reference = model(points)
        fold_batch_norm(model)
        assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in model.modules())
        folded = model(points)
        chosen = torch.tensor([5, 0, 17])
        features = model.features(points)[0, chosen]
        rotation, translation = model.poses_at(features, points[0, chosen])
    for a, b in [(reference.logits, folded.logits), (reference.rotation, folded.rotation), (reference.translation, folded.translation)]:
        assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(rotation, folded.rotation[0, chosen], atol=1e-6)
    assert torch.allclose(translation, folded.translation[0, chosen], atol=1e-6)


def test_eval_pooling_over_distinct_members_and_features_at_points_match_the_plain_pass() -> None:
    torch.manual_seed(5)
    model = S4GNet(tiny_config())
    base = scene_cloud(model.config.num_points // 2, seed=6)
    rng = np.random.default_rng(0)
    draws = [torch.from_numpy(rng.choice(base.shape[1], model.config.num_points)) for _ in range(2)]
    points = torch.cat([base[:, d] for d in draws])  # two clouds drawn with replacement, as the detector's input
    model.train()
    model(points)
    model.eval()
    with torch.no_grad():
        distinct = model.features(points)
        for layer in model.sa:
            layer.training = True  # the plain gather-and-pool path; the MLPs' batch norms stay in eval mode
        plain = model.features(points)
        for layer in model.sa:
            layer.training = False
        at = torch.tensor([[3, 0, 11, 3], [5, 5, 1, 2]])
        restricted = model.features(points, at)
    torch.testing.assert_close(distinct, plain, atol=1e-5, rtol=0)
    torch.testing.assert_close(restricted, torch.stack([plain[i, at[i]] for i in range(2)]), atol=1e-5, rtol=0)
