"""Shared fixtures: small hand-made objects with known geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from s4g_drake.config import WorkcellConfig
from s4g_drake.objects.model import ObjectModel
from s4g_drake.sdf_writer import box_inertia


def make_box_object(folder: Path, size: tuple[float, float, float], name: str = "test_box", mass: float = 0.2) -> ObjectModel:
    """A box ObjectModel centred on its COM, its own mesh as the single convex piece."""
    mesh = trimesh.creation.box(size)
    path = folder / f"{name}.obj"
    mesh.export(path, include_normals=True)
    return ObjectModel(name, "box", path, (path,), mass, np.zeros(3), box_inertia(mass, np.asarray(size)), True)


@pytest.fixture
def box_object(tmp_path: Path) -> ObjectModel:
    return make_box_object(tmp_path, (0.08, 0.06, 0.05))


@pytest.fixture
def config() -> WorkcellConfig:
    return WorkcellConfig()
