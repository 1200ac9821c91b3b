"""The grasp methods by name, as the CLI, the evaluation and the clearing trials select them.

Every method is a proposer (`evaluation.Proposer`): `propose(points_world, camera_position, workspace)`
gives its scored grasps and the cloud it used, and `min_quality` is its own threshold for the
executable set. Learned methods load a checkpoint; a missing one is a clear error before any work.
"""

from __future__ import annotations

from pathlib import Path

from s4g_drake import MODELS_DIR
from s4g_drake.baselines import AntipodalSampler
from s4g_drake.detector import DetectorError, S4GDetector

DEFAULT_CHECKPOINT = MODELS_DIR / "checkpoints" / "s4g_cpu.pt"
LEARNED = ("s4g",)
SAMPLING = ("antipodal",)
METHODS = LEARNED + SAMPLING


def parse_methods(text: str) -> list[str]:
    """Comma-separated method names, checked against METHODS."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in METHODS]
    if unknown or not names:
        raise DetectorError(f"unknown method(s) {unknown or text!r}; choose from {', '.join(METHODS)}")
    return names


def make_proposer(name: str, checkpoint: Path | None = None, seed: int = 0):
    """The proposer called `name`; `checkpoint` (default: the shipped one) for learned methods."""
    if name == "s4g":
        return S4GDetector.from_checkpoint(Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT, seed=seed)
    if name == "antipodal":
        return AntipodalSampler(seed=seed)
    raise DetectorError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
