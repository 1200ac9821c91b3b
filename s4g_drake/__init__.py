"""s4g_drake: S4G single-shot SE(3) grasp detection in clutter, on Drake."""

from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_ROOT.parent
MODELS_DIR = REPO_ROOT / "models"
SIMS_DIR = REPO_ROOT / "sims"

__version__ = "0.1.0"
