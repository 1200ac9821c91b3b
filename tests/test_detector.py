"""S4GDetector: checkpoint round trip, the executable set's properties, and bad input."""

import dataclasses

import numpy as np
import pytest
import torch

from s4g_drake.grasping.detector import S4GDetector
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.grasping.selection import PolicyError, SelectionPolicy, grasp_distance
from s4g_drake.network.config import load_network_config
from s4g_drake.network.model import S4GNet

CAMERA = np.array([-0.15, 0.0, 0.85])


@pytest.fixture
def checkpoint(tmp_path, tiny_config):
    config = load_network_config(tiny_config)
    torch.manual_seed(0)
    model = S4GNet(config)
    path = tmp_path / "tiny.pt"
    torch.save({"model": model.state_dict(), "network_config": dataclasses.asdict(config), "thresholds": [4.0]}, path)
    return path


def _cloud(n=6000, seed=0):
    rng = np.random.default_rng(seed)
    floor = np.column_stack([rng.uniform(0.3, 0.7, n), rng.uniform(-0.15, 0.15, n), np.full(n, 0.01)])
    box = np.column_stack([rng.uniform(0.45, 0.55, n // 3), rng.uniform(-0.02, 0.02, n // 3), rng.uniform(0.01, 0.08, n // 3)])
    return np.concatenate([floor, box])


def test_checkpoint_round_trip_gives_identical_outputs(checkpoint):
    a = S4GDetector.from_checkpoint(checkpoint, min_quality=0.0)
    b = S4GDetector.from_checkpoint(checkpoint, min_quality=0.0)
    ga, _ = a.propose(_cloud(), CAMERA)
    gb, _ = b.propose(_cloud(), CAMERA)
    np.testing.assert_array_equal(ga.poses, gb.poses)
    np.testing.assert_array_equal(ga.scores, gb.scores)
    assert a.thresholds == [4.0]


def test_detections_are_sorted_distinct_grasps(checkpoint):
    detector = S4GDetector.from_checkpoint(checkpoint, min_quality=0.0, max_grasps=8)
    grasps = detector.detect(_cloud(), CAMERA)
    assert len(grasps) <= 8
    scores = [g.score for g in grasps]
    assert scores == sorted(scores, reverse=True)
    poses = np.array([g.as_matrix() for g in grasps])
    for k in range(len(poses)):
        assert len(poses) == 1 or grasp_distance(poses[k], np.delete(poses, k, axis=0)).min() >= 1.0
    assert all(0.0 <= s <= 1.0 for s in scores)
    assert set(vars(detector.timing)) == {"preprocessing", "forward", "nms"}


@pytest.mark.parametrize("cloud", [np.zeros((0, 3)), np.zeros((10, 3))])
def test_empty_or_too_small_cloud_finds_no_grasp(checkpoint, cloud):
    assert S4GDetector.from_checkpoint(checkpoint).detect(cloud, CAMERA) == []


@pytest.mark.parametrize(
    "cloud, message",
    [(np.full((100, 3), np.nan), "NaN"), (np.zeros((100, 2)), r"\(N, 3\)"), (np.array([["a", "b", "c"]]), "numeric")],
)
def test_bad_clouds_get_a_clear_error(checkpoint, cloud, message):
    with pytest.raises(DetectorError, match=message):
        S4GDetector.from_checkpoint(checkpoint).detect(cloud, CAMERA)


def test_a_bad_environment_gets_a_clear_error(checkpoint):
    with pytest.raises(DetectorError, match="environment holds NaN"):
        S4GDetector.from_checkpoint(checkpoint).detect(_cloud(), CAMERA, environment=np.full((10, 3), np.nan))
    with pytest.raises(DetectorError, match=r"environment must be a numeric \(N, 3\)"):
        S4GDetector.from_checkpoint(checkpoint).detect(_cloud(), CAMERA, environment=np.zeros(6))


def test_bad_camera_position(checkpoint):
    with pytest.raises(DetectorError, match="camera_position"):
        S4GDetector.from_checkpoint(checkpoint).detect(_cloud(), [0.0, np.inf, 1.0])


def test_missing_and_foreign_checkpoints(tmp_path):
    with pytest.raises(DetectorError, match="does not exist"):
        S4GDetector.from_checkpoint(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DetectorError, match="not an S4G checkpoint"):
        S4GDetector.from_checkpoint(tmp_path / "junk.pt")
    torch.save({"model": {}, "network_config": {"num_points": 5}, "thresholds": []}, tmp_path / "other.pt")
    with pytest.raises(DetectorError, match="not an S4G checkpoint"):
        S4GDetector.from_checkpoint(tmp_path / "other.pt")


def test_detect_cli_writes_plain_json(checkpoint, tmp_path, capsys):
    import json

    from s4g_drake.cli import main

    np.save(tmp_path / "cloud.npy", _cloud())
    out = tmp_path / "grasps.json"
    assert main(["detect", str(tmp_path / "cloud.npy"), "--checkpoint", str(checkpoint), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    for grasp in data["grasps"]:
        assert np.asarray(grasp["pose"]).shape == (4, 4) and 0 <= grasp["score"] <= 1
    assert "grasps ->" in capsys.readouterr().out


def test_the_environment_reaches_algorithm_1(checkpoint, tmp_path, monkeypatch):
    """detect() and `detect --environment` hand the environment to the collision filter
    (tests/test_selection.py shows the filter dropping grasps that reach into it)."""
    from s4g_drake.grasping import selection as module
    from s4g_drake.cli import main

    seen, real = [], module.executable_set

    def spy(*args, environment=None, **kwargs):
        seen.append(environment)
        return real(*args, environment=environment, **kwargs)

    monkeypatch.setattr(module, "executable_set", spy)
    bin_points = np.random.default_rng(1).uniform(0, 1, (50, 3))
    S4GDetector.from_checkpoint(checkpoint, min_quality=0.0).detect(_cloud(), CAMERA, environment=bin_points)
    np.testing.assert_array_equal(seen[-1], bin_points)
    np.save(tmp_path / "cloud.npy", _cloud())
    np.save(tmp_path / "bin.npy", bin_points)
    args = ["detect", str(tmp_path / "cloud.npy"), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "g.json")]
    assert main(args + ["--environment", str(tmp_path / "bin.npy")]) == 0
    np.testing.assert_allclose(seen[-1], bin_points)


def test_detect_cli_without_a_checkpoint_is_a_clear_error(tmp_path, capsys):
    from s4g_drake.cli import main

    np.save(tmp_path / "cloud.npy", _cloud())
    assert main(["detect", str(tmp_path / "cloud.npy"), "--checkpoint", str(tmp_path / "no.pt"), "--out", str(tmp_path / "g.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "g.json").exists()


def test_turned_passes_pool_their_grasps_with_the_plain_pass_first(checkpoint):
    plain, cloud = S4GDetector.from_checkpoint(checkpoint).propose(_cloud(), CAMERA)
    pooled, same_cloud = S4GDetector.from_checkpoint(checkpoint, turns=3).propose(_cloud(), CAMERA)
    np.testing.assert_array_equal(cloud, same_cloud)
    assert len(pooled) == 3 * len(plain)
    np.testing.assert_allclose(pooled.poses[:len(plain)], plain.poses, atol=1e-6)
    np.testing.assert_allclose(pooled.scores[:len(plain)], plain.scores, atol=1e-6)
    R = pooled.poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-6)
    assert not np.allclose(pooled.poses[len(plain):2 * len(plain)], plain.poses, atol=1e-3)
    with pytest.raises(DetectorError, match="turns must be >= 1"):
        S4GDetector.from_checkpoint(checkpoint, turns=0)


def test_alignment_needs_the_cone_filter(checkpoint, tmp_path, capsys):
    from s4g_drake.cli import main

    with pytest.raises(PolicyError, match="needs the cone filter"):
        SelectionPolicy(cone_filter=False, align=True)
    assert S4GDetector.from_checkpoint(checkpoint, policy=SelectionPolicy(align=True)).policy.align
    np.save(tmp_path / "cloud.npy", _cloud())
    args = ["detect", str(tmp_path / "cloud.npy"), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "g.json")]
    assert main(args + ["--no-cone-filter", "--align"]) == 2 and "needs the cone filter" in capsys.readouterr().err


def test_the_visibility_preference_reaches_algorithm_1(checkpoint, tmp_path, monkeypatch):
    """detect() hands the camera to Algorithm 1's visibility preference unless told otherwise, and so does
    `detect` unless given --no-seen-preference (tests/test_visibility.py shows what the preference does)."""
    from s4g_drake.grasping import selection as module
    from s4g_drake.cli import main

    seen, real = [], module.executable_set

    def spy(*args, seen_camera=None, **kwargs):
        seen.append(seen_camera)
        return real(*args, seen_camera=seen_camera, **kwargs)

    monkeypatch.setattr(module, "executable_set", spy)
    S4GDetector.from_checkpoint(checkpoint, min_quality=0.0).detect(_cloud(), CAMERA)
    np.testing.assert_array_equal(seen[-1], CAMERA)
    S4GDetector.from_checkpoint(checkpoint, min_quality=0.0, policy=SelectionPolicy(seen_preference=False)).detect(_cloud(), CAMERA)
    assert seen[-1] is None
    np.save(tmp_path / "cloud.npy", _cloud())
    args = ["detect", str(tmp_path / "cloud.npy"), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "g.json")]
    assert main(args) == 0 and seen[-1] is not None
    assert main(args + ["--no-seen-preference"]) == 0 and seen[-1] is None


def test_predicted_widths_gain_the_width_margin_within_the_stroke(checkpoint, tmp_path, tiny_config):
    """A width head's widths come out `width_margin` wider, never past the stroke; a head-less network's
    grasps get the full opening; a margin outside [0, stroke] is refused."""
    from s4g_drake.world.gripper import GRIPPER

    config = dataclasses.replace(load_network_config(tiny_config), width_head=True)
    torch.manual_seed(0)
    path = tmp_path / "wide.pt"
    torch.save({"model": S4GNet(config).state_dict(), "network_config": dataclasses.asdict(config), "thresholds": [4.0]}, path)
    plain, _ = S4GDetector.from_checkpoint(path, min_quality=0.0, width_margin=0.0).propose(_cloud(), CAMERA)
    wide, _ = S4GDetector.from_checkpoint(path, min_quality=0.0, width_margin=0.02).propose(_cloud(), CAMERA)
    assert S4GDetector.from_checkpoint(path).width_margin == 0.02
    np.testing.assert_array_equal(wide.poses, plain.poses)
    np.testing.assert_allclose(wide.widths, np.minimum(plain.widths + 0.02, GRIPPER.max_opening))
    assert (plain.widths < GRIPPER.max_opening - 0.02).any()
    headless, _ = S4GDetector.from_checkpoint(checkpoint, min_quality=0.0).propose(_cloud(), CAMERA)
    assert len(headless) and (headless.widths == GRIPPER.max_opening).all()
    for margin in (-0.001, GRIPPER.max_opening + 0.001):
        with pytest.raises(DetectorError, match="width_margin"):
            S4GDetector.from_checkpoint(path, width_margin=margin)
