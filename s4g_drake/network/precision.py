"""Mixed precision for inference: bf16 autocast where the hardware multiplies bf16 natively.

On CPUs with AVX512-BF16 or AMX (Intel Sapphire Rapids and later) and on CUDA
GPUs with bf16 support, autocast runs the network's matrix products in
bfloat16 with float32 weights: on this project's 2-vCPU Sapphire Rapids
machine a 65536×256×256 product goes from 90 to 23 ms, and the paper
config's pass from about 1.0 to 0.65 s (docs/benchmarks.md). Elsewhere bf16
is emulated and slower, so "auto" falls back to float32. The model returns
float32 outputs either way (S4GNet.forward). Training stays float32
(s4g_drake.network.train says why).
"""

from __future__ import annotations

import contextlib
from functools import cache
from pathlib import Path

import torch

PRECISIONS = ("auto", "bf16", "fp32")
_NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU reports bf16 arithmetic (AVX512-BF16 or AMX-BF16) in /proc/cpuinfo."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False
    return any(flag in flags for flag in _NATIVE_BF16_FLAGS)


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """"bf16" or "fp32" for a requested precision on `device`; "auto" picks bf16 only where it is native."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and cpu_has_native_bf16() else "fp32"


def autocast(precision: str, device: torch.device | str = "cpu") -> contextlib.AbstractContextManager:
    """A bf16 autocast context for a resolved "bf16", a no-op for "fp32"."""
    if resolve_precision(precision, device) == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
