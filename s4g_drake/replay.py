"""Meshcat: live view of a run, point-cloud overlays, and self-contained HTML replays."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, Rgba
from pydrake.perception import BaseField, Fields, PointCloud


WORKCELL_VIEW = ((-0.6, -0.9, 1.0), (0.45, 0.0, 0.1))


def start_meshcat() -> Meshcat:
    """A Meshcat server on a free local port (no browser needed), looking at the workcell's bin."""
    meshcat = Meshcat()
    eye, target = WORKCELL_VIEW
    meshcat.SetCameraPose(list(eye), list(target))
    return meshcat


def show_cloud(meshcat: Meshcat, path: str, points: np.ndarray, rgb: np.ndarray | None = None, size: float = 0.003) -> None:
    """Draw an (N, 3) cloud; `rgb` is (N, 3) in [0, 1], or one grey if None."""
    cloud = PointCloud(len(points), Fields(BaseField.kXYZs | BaseField.kRGBs))
    cloud.mutable_xyzs()[:] = np.asarray(points, float).T
    colors = np.full((len(points), 3), 0.6) if rgb is None else np.asarray(rgb)
    cloud.mutable_rgbs()[:] = (np.clip(colors, 0, 1) * 255).astype(np.uint8).T
    meshcat.SetObject(path, cloud, size, Rgba(1, 1, 1, 1))


def save_html(meshcat: Meshcat, path: Path) -> Path:
    """Write meshcat's current scene (and any published recording) as one HTML file, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(meshcat.StaticHtml())
    os.replace(tmp, path)
    return path
