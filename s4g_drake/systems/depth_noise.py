"""DepthNoise: the paper's multiplicative depth-noise model as a Drake LeafSystem."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import Context, LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from s4g_drake.camera import apply_depth_noise


class DepthNoise(LeafSystem):
    """depth_image (ImageDepth32F) → noisy_depth_image (ImageDepth32F), D̃ = (1 + N(0, σ²))·D.

    The noise is a pure function of (seed, context time − `time_origin`): evaluating
    the output twice gives the same image, frames taken at different times differ,
    and a seed reproduces a whole run. A bin-clearing round passes its start time as
    `time_origin`, so its frames do not depend on how long the rounds before it ran.
    σ = 0 passes the image through unchanged.
    """

    def __init__(self, sigma: float = 0.003, seed: int = 0, time_origin: float = 0.0):
        super().__init__()
        if sigma < 0:
            raise ValueError(f"DepthNoise: sigma must be >= 0, got {sigma}")
        if not np.isfinite(time_origin):
            raise ValueError(f"DepthNoise: time_origin must be finite, got {time_origin}")
        self.sigma = float(sigma)
        self.seed = int(seed)
        self.time_origin = float(time_origin)
        self.DeclareAbstractInputPort("depth_image", Value(ImageDepth32F()))
        self.DeclareAbstractOutputPort("noisy_depth_image", lambda: Value(ImageDepth32F()), self._calc_noisy)

    def _calc_noisy(self, context: Context, output: Value) -> None:
        image = self.get_input_port(0).Eval(context)
        elapsed = int(round((context.get_time() - self.time_origin) * 1e6))
        if elapsed < 0:
            raise ValueError(f"DepthNoise: context time {context.get_time()} s precedes time_origin {self.time_origin} s")
        rng = np.random.default_rng([self.seed, elapsed])
        noisy = apply_depth_noise(image.data[:, :, 0], self.sigma, rng)
        out = ImageDepth32F(image.width(), image.height())
        out.mutable_data[:, :, 0] = noisy
        output.set_value(out)
