"""The shipped S4G checkpoint: small enough for git, self-describing, and usable by the detector."""

import dataclasses
import json

import numpy as np
import torch

from s4g_drake.grasping.detector import S4GDetector
from s4g_drake.grasping.methods import CHECKPOINTS, DEFAULT_CHECKPOINT, make_proposer
from s4g_drake.grasping.selection import grasp_distance
from s4g_drake.network.config import load_network_config
from s4g_drake.network.training_data import card_hash
from s4g_drake.world.capture import capture_scene
from s4g_drake.world.cloud_ops import workspace_box
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library

REPORT = DEFAULT_CHECKPOINT.parent / "s4g_cpu_report"


def test_it_is_small_and_carries_its_settings():
    assert DEFAULT_CHECKPOINT.stat().st_size < 20e6
    detector = S4GDetector.from_checkpoint(DEFAULT_CHECKPOINT)
    # the household run's cpu config, its width head included
    expected = load_network_config("cpu")
    assert dataclasses.asdict(detector.model.config) == dataclasses.asdict(expected)
    assert len(detector.thresholds) == detector.model.config.n_classes - 2  # class 0 is "no viable grasp"
    assert detector.data_seed is not None


def test_its_report_holds_the_card_it_was_trained_on(tmp_path):
    payload = torch.load(DEFAULT_CHECKPOINT, map_location="cpu", weights_only=False)
    (tmp_path / "card.json").write_text((REPORT / "card.json").read_text())
    assert card_hash(tmp_path) == payload["card_hash"]
    assert json.loads((REPORT / "card.json").read_text())["parameters"]["seed"] == payload["data_seed"]
    readme = (REPORT / "README.md").read_text()
    assert "## Final metrics" in readme and "s4g-drake train" in readme and (REPORT / "curves.png").stat().st_size > 10_000


def test_it_detects_distinct_proper_grasps_in_a_scene():
    config = load_workcell_config()
    record = capture_scene(default_library(), 6, 11, config)
    detector = S4GDetector.from_checkpoint(DEFAULT_CHECKPOINT)
    grasps = detector.detect(record.viewed_points, np.asarray(config.camera.position), workspace_box(config.bin))
    assert 0 < len(grasps) <= detector.max_grasps
    poses = np.array([g.as_matrix() for g in grasps])
    assert np.allclose(np.linalg.det(poses[:, :3, :3]), 1.0, atol=1e-6)
    assert all(0.0 <= g.score <= 1.0 for g in grasps)
    assert [g.score for g in grasps] == sorted((g.score for g in grasps), reverse=True)
    for k in range(1, len(poses)):
        assert grasp_distance(poses[k], poses[:k]).min() >= 1.0


def test_the_shipped_baselines_load_and_share_the_training_data_seed():
    payload = torch.load(DEFAULT_CHECKPOINT, map_location="cpu", weights_only=False)
    for name in ("gpd3", "gpd12", "pointnetgpd"):
        path = CHECKPOINTS / f"{name}.pt"
        assert path.stat().st_size < 10e6
        proposer = make_proposer(name)
        assert proposer.checkpoint.data_seed == payload["data_seed"]
        assert proposer.checkpoint.card_hash == payload["card_hash"]
