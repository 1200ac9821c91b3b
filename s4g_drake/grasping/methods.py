"""The grasp methods by name, as the CLI, the evaluation and the clearing trials select them.

Every method is a proposer (`proposer.Proposer`): `propose(points_world, camera_position, workspace)`
gives its scored grasps and the cloud it used, and `min_quality` is its own threshold for the
executable set. Learned methods load a checkpoint; a missing one is a clear error before any work.
"""

from __future__ import annotations

from pathlib import Path

from s4g_drake import MODELS_DIR
from s4g_drake.grasping.baselines import AntipodalSampler
from s4g_drake.grasping.baselines.gpd import GPDGrasper
from s4g_drake.grasping.baselines.pointnet_gpd import PointNetGPDGrasper
from s4g_drake.grasping.detector import S4GDetector
from s4g_drake.grasping.oracle import LabelOracle
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.world.config import WorkcellConfig, load_workcell_config

CHECKPOINTS = MODELS_DIR / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINTS / "s4g_cpu.pt"
LEARNED = ("s4g", "gpd3", "gpd12", "pointnetgpd")
SAMPLING = ("antipodal",)
METHODS = LEARNED + SAMPLING
ORACLES = ("oracle", "oracle-plain")  # the complete scene's labels, or all its contact-model grasps (s4g_drake.grasping.oracle): clear only


def parse_methods(text: str, allowed: tuple[str, ...] = METHODS) -> list[str]:
    """Comma-separated method names, checked against `allowed`."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        hint = " (the oracles read the true scene and run in clear only)" if set(unknown) & set(ORACLES) else ""
        raise DetectorError(f"unknown method(s) {unknown or text!r}; choose from {', '.join(allowed)}{hint}")
    return names


def make_proposer(name: str, checkpoint: Path | None = None, seed: int = 0, baseline_dir: Path = CHECKPOINTS, turns: int = 1,
                  config: WorkcellConfig | None = None):
    """The proposer called `name`; `checkpoint` for a learned method (S4G: the shipped one by default;
    a learned baseline: `<baseline_dir>/<name>.pt`, made by `s4g-drake train-baseline`); `turns` for S4G
    (S4GDetector.turns: passes on the cloud turned about the vertical, pooled); `config`, the workcell, for
    the oracles (the default workcell when None)."""
    if name in ORACLES:
        return LabelOracle(config if config is not None else load_workcell_config(), seed=seed, robust=name == "oracle")
    if name == "s4g":
        return S4GDetector.from_checkpoint(Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT, seed=seed, turns=turns)
    if name in ("gpd3", "gpd12"):
        return GPDGrasper(Path(checkpoint) if checkpoint else baseline_dir / f"{name}.pt", channels=int(name[3:]), seed=seed)
    if name == "pointnetgpd":
        return PointNetGPDGrasper(Path(checkpoint) if checkpoint else baseline_dir / f"{name}.pt", seed=seed)
    if name == "antipodal":
        return AntipodalSampler(seed=seed)
    raise DetectorError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
