"""DepthNoise, through its ports: the paper's D̃ = (1 + N(0, σ²))·D."""

import numpy as np
import pytest
from pydrake.systems.sensors import ImageDepth32F

from s4g_drake.world.camera import apply_depth_noise
from s4g_drake.world.depth_noise import DepthNoise


def _image(depth: np.ndarray) -> ImageDepth32F:
    image = ImageDepth32F(depth.shape[1], depth.shape[0])
    image.mutable_data[:, :, 0] = depth
    return image


def _run(system: DepthNoise, depth: np.ndarray, time: float = 0.0) -> np.ndarray:
    context = system.CreateDefaultContext()
    context.SetTime(time)
    system.get_depth_image_input_port().FixValue(context, _image(depth))
    return system.get_noisy_depth_image_output_port().Eval(context).data[:, :, 0].copy()


def test_noise_ratio_has_mean_one_and_std_sigma():
    depth = np.random.default_rng(0).uniform(0.5, 2.0, (240, 320)).astype(np.float32)
    ratio = _run(DepthNoise(sigma=0.003, seed=1), depth) / depth
    assert ratio.mean() == pytest.approx(1.0, abs=3e-5)
    assert ratio.std() == pytest.approx(0.003, rel=0.02)


def test_zero_sigma_is_the_identity():
    depth = np.random.default_rng(1).uniform(0.5, 2.0, (48, 64)).astype(np.float32)
    np.testing.assert_array_equal(_run(DepthNoise(sigma=0.0), depth), depth)


def test_pixels_without_return_stay_invalid():
    depth = np.full((4, 5), 1.0, np.float32)
    depth[0, 0], depth[1, 1] = np.inf, 0.0
    noisy = _run(DepthNoise(sigma=0.01, seed=3), depth)
    assert np.isinf(noisy[0, 0]) and noisy[1, 1] == 0.0
    assert np.all(noisy[2:] != 1.0)


def test_noise_is_reproducible_per_seed_and_time():
    depth = np.ones((16, 16), np.float32)
    a = _run(DepthNoise(0.01, seed=5), depth, time=0.5)
    np.testing.assert_array_equal(a, _run(DepthNoise(0.01, seed=5), depth, time=0.5))
    assert not np.array_equal(a, _run(DepthNoise(0.01, seed=5), depth, time=1.0))
    assert not np.array_equal(a, _run(DepthNoise(0.01, seed=6), depth, time=0.5))


def test_an_input_that_is_no_depth_image_is_refused_when_fixed():
    """The ports carry a bound C++ type (ImageDepth32F), which pydrake checks itself."""
    system = DepthNoise()
    with pytest.raises(TypeError, match="kDepth32F"):
        system.get_depth_image_input_port().FixValue(system.CreateDefaultContext(), np.ones((4, 5), np.float32))


def test_negative_sigma_is_rejected():
    with pytest.raises(ValueError, match="sigma must be >= 0"):
        DepthNoise(sigma=-0.1)
    with pytest.raises(ValueError, match="sigma must be >= 0"):
        apply_depth_noise(np.ones((2, 2)), -1.0, np.random.default_rng())


def test_a_pixels_noise_does_not_depend_on_what_the_other_pixels_see():
    """The clutter's noise must not change when the camera sees more or less elsewhere (a larger drop-off
    bin shifted every later pixel's draw, and Table 1 with it)."""
    depth = np.full((40, 50), 1.5, np.float32)
    elsewhere = depth.copy()
    elsewhere[:10] = np.inf  # the top rows see nothing now
    system = DepthNoise(0.003, seed=4)
    a, b = _run(system, depth), _run(system, elsewhere)
    np.testing.assert_array_equal(a[10:], b[10:])
    assert np.isinf(b[:10]).all()
