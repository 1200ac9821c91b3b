"""Mixed precision: the choice of bf16 or fp32, and bf16 detections that agree with fp32 ones."""

import numpy as np
import pytest
import torch

from s4g_drake.grasping.detector import S4GDetector
from s4g_drake.grasping.methods import DEFAULT_CHECKPOINT as SHIPPED
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.network import precision
from s4g_drake.network.losses import symmetric_rotation_error_deg
from s4g_drake.network.precision import autocast, resolve_precision
from s4g_drake.world.capture import capture_scene
from s4g_drake.world.cloud_ops import workspace_box
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library


def test_resolve_precision_respects_requests_and_native_support(monkeypatch):
    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    assert resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: True)
    assert resolve_precision("auto", "cpu") == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("fp16")
    with pytest.raises(DetectorError, match="precision must be one of"):
        S4GDetector.from_checkpoint(SHIPPED, precision="half")


def test_autocast_runs_products_in_bf16_only_when_asked():
    a = torch.ones(4, 4)
    with autocast("bf16"):
        assert (a @ a).dtype == torch.bfloat16
    with autocast("fp32"):
        assert (a @ a).dtype == torch.float32


def test_bf16_outputs_agree_with_fp32_on_the_shipped_model():
    config = load_workcell_config()
    record = capture_scene(default_library(), 6, 11, config)
    detector = S4GDetector.from_checkpoint(SHIPPED, precision="fp32")
    cloud = detector._preprocess(record.viewed_points, np.asarray(config.camera.position), workspace_box(config.bin))
    points = torch.from_numpy(cloud[None].astype(np.float32))
    points = points - points.mean(1, keepdim=True)
    with torch.inference_mode():
        exact = detector.model(points)
        with autocast("bf16"):
            fast = detector.model(points)
    assert fast.logits.dtype == torch.float32
    probability_gap = (fast.logits.softmax(-1) - exact.logits.softmax(-1)).abs().amax(-1)
    rotation_gap = symmetric_rotation_error_deg(fast.rotation[0], exact.rotation[0])
    translation_gap = (fast.translation[0] - exact.translation[0]).norm(dim=-1)
    # Measured on this scene: medians 0.0002, 0.8° and 0.6 mm; 95th percentiles 0.011, 4.2° and 2.6 mm.
    assert probability_gap.median() < 0.002 and probability_gap.quantile(0.95) < 0.03
    assert rotation_gap.median() < 2.0 and rotation_gap.quantile(0.95) < 8.0
    assert translation_gap.median() < 0.0015 and translation_gap.quantile(0.95) < 0.005


def test_the_detector_proposes_in_bf16_with_turns_like_in_fp32():
    config = load_workcell_config()
    record = capture_scene(default_library(), 6, 11, config)
    camera, workspace = np.asarray(config.camera.position), workspace_box(config.bin)
    exact, _ = S4GDetector.from_checkpoint(SHIPPED, precision="fp32", turns=2).propose(record.viewed_points, camera, workspace)
    fast, _ = S4GDetector.from_checkpoint(SHIPPED, precision="bf16", turns=2).propose(record.viewed_points, camera, workspace)
    assert len(fast) == len(exact) and np.isfinite(fast.poses).all()
    assert np.median(np.abs(np.sort(fast.scores) - np.sort(exact.scores))) < 0.01
