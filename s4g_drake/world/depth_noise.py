"""DepthNoise: the paper's multiplicative depth-noise model as a Drake LeafSystem."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import Context, InputPort, LeafSystem, OutputPort
from pydrake.systems.sensors import ImageDepth32F

from s4g_drake.world.camera import apply_depth_noise


class DepthNoise(LeafSystem):
    """depth_image (ImageDepth32F) → noisy_depth_image (ImageDepth32F), D̃ = (1 + N(0, σ²))·D.

    The noise is a pure function of (seed, context time): evaluating the output
    twice gives the same image, frames taken at different times differ, and a
    seed reproduces a whole run. σ = 0 passes the image through unchanged. Both ports carry a bound C++
    type, which pydrake checks itself.
    """

    def __init__(self, sigma: float = 0.003, seed: int = 0):
        super().__init__()
        if sigma < 0:
            raise ValueError(f"DepthNoise: sigma must be >= 0, got {sigma}")
        self.sigma = float(sigma)
        self.seed = int(seed)
        self.DeclareAbstractInputPort("depth_image", Value(ImageDepth32F()))
        self.DeclareAbstractOutputPort("noisy_depth_image", lambda: Value(ImageDepth32F()), self._calc_noisy)

    def get_depth_image_input_port(self) -> InputPort:
        return self.GetInputPort("depth_image")

    def get_noisy_depth_image_output_port(self) -> OutputPort:
        return self.GetOutputPort("noisy_depth_image")

    def _calc_noisy(self, context: Context, output: Value) -> None:
        image = self.get_depth_image_input_port().Eval(context)
        rng = np.random.default_rng([self.seed, int(round(context.get_time() * 1e6))])
        noisy = apply_depth_noise(image.data[:, :, 0], self.sigma, rng)
        out = ImageDepth32F(image.width(), image.height())
        out.mutable_data[:, :, 0] = noisy
        output.set_value(out)
