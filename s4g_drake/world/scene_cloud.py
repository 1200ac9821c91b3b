"""The complete scene point cloud: dense samples of every posed object, the bin and the table.

Grasp labels are judged against this cloud (collision, occupancy), so it covers
what the camera cannot see. Each point carries its surface normal and the id
of what it lies on (see s4g_drake.world.scene_record for the id codes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from s4g_drake.world.config import BinConfig, WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_record import BIN_ID, OTHER_ID, TABLE_ID
from s4g_drake.world.workcell import bin_slabs

TABLE_MARGIN = 0.15
COMPLETE_SPACING = 0.004  # m: the complete cloud that labels and judges grasps (training data, Table 1, the oracle)


@dataclass
class CompleteCloud:
    points: np.ndarray
    normals: np.ndarray
    ids: np.ndarray


def sample_complete_cloud(
    objects: Sequence[ObjectModel],
    poses: np.ndarray,
    config: WorkcellConfig,
    rng: np.random.Generator,
    spacing: float = 0.0025,
) -> CompleteCloud:
    """Sample surfaces at about one point per `spacing`² of area.

    The table is sampled only around the bin (TABLE_MARGIN beyond its walls),
    the region a grasp into the bin can touch.
    """
    parts = [_sample(o.load_mesh(), X, k, spacing, rng) for k, (o, X) in enumerate(zip(objects, poses))]
    return _cloud(parts + _workcell_parts(config, spacing, rng))


def sample_workcell_cloud(config: WorkcellConfig, spacing: float = 0.005, seed: int = 0) -> CompleteCloud:
    """The bin, the table around it and the drop-off bin: the static geometry a grasp must keep clear of,
    which the camera sees only in part (Algorithm 1's `environment`, s4g_drake.grasping.selection).

    The drop-off bin's wall runs beside the bin, inside the detector's workspace crop: a hand straddling
    that thin wall looks, on the observed cloud, like a grasp on an object. With the wall in the
    environment its points in the closing region reject it. Its points carry OTHER_ID, as in the
    rendered label images."""
    rng = np.random.default_rng(seed)
    parts = _workcell_parts(config, spacing, rng)
    dropoff = _bin_mesh(config.dropoff_bin)
    return _cloud(parts + ([] if dropoff is None else [_sample(dropoff, np.eye(4), OTHER_ID, spacing, rng)]))


def _workcell_parts(config: WorkcellConfig, spacing: float, rng: np.random.Generator) -> list[tuple]:
    """Samples of the table around the bin, and of the bin (none for an open area of the table)."""
    table = _sample(_table_patch(config), np.eye(4), TABLE_ID, spacing, rng)
    bin_mesh = _bin_mesh(config.bin)
    if bin_mesh is None:
        return [table]
    return [_sample(bin_mesh, np.eye(4), BIN_ID, spacing, rng), tuple(a[~_under_bin(table[0], config)] for a in table)]


def _cloud(parts: list[tuple]) -> CompleteCloud:
    points, normals, ids = (np.concatenate(arrays) for arrays in zip(*parts))
    return CompleteCloud(points.astype(np.float32), normals.astype(np.float32), ids.astype(np.int32))


def _sample(mesh: trimesh.Trimesh, X: np.ndarray, ident: int, spacing: float, rng: np.random.Generator):
    count = max(int(np.ceil(mesh.area / spacing**2)), 1)
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=rng)
    normals = mesh.face_normals[faces]
    return points @ X[:3, :3].T + X[:3, 3], normals @ X[:3, :3].T, np.full(count, ident)


def _bin_mesh(b: BinConfig) -> trimesh.Trimesh | None:
    """A bin's surface in the world (None when it has no floor and no walls)."""
    offset = np.array([*b.center_xy, 0.0])
    boxes = [trimesh.creation.box(s.size, trimesh.transformations.translation_matrix(s.centre + offset)) for s in bin_slabs(b)]
    return trimesh.boolean.union(boxes, engine="manifold") if boxes else None


def _under_bin(points: np.ndarray, config: WorkcellConfig) -> np.ndarray:
    """Mask of table points hidden under the bin's footprint."""
    b = config.bin
    half = 0.5 * np.asarray(b.inner_size) + b.wall_thickness
    return np.all(np.abs(points[:, :2] - np.asarray(b.center_xy)) < half, axis=1)


def _table_patch(config: WorkcellConfig) -> trimesh.Trimesh:
    """The table's top face around the bin, as a thin box whose top is z = 0."""
    b = config.bin
    size_xy = np.asarray(b.inner_size) + 2 * (b.wall_thickness + TABLE_MARGIN)
    top = trimesh.creation.box([*size_xy, 1e-4], trimesh.transformations.translation_matrix([*b.center_xy, -5e-5]))
    keep = top.face_normals[:, 2] > 0.5
    return trimesh.Trimesh(top.vertices, top.faces[keep])
