"""Convex decomposition of object meshes with CoACD, cached on disk.

Drake's contact is fast on few convex pieces with few vertices. A mesh whose
convex hull adds at most ``volume_budget`` of its volume is that one hull (a
can, a box, a scanned fruit); otherwise CoACD's pieces are merged greedily,
always the pair whose union's hull adds the least volume, down to
``max_pieces`` and below while the volume added stays within the budget
(:func:`merge_pieces`), so a mug's or a bowl's cavity stays open. Each piece
is then reduced to ``max_hull_vertices`` by quadric decimation and rescaled to
its hull volume, so that the reduced surface straddles the true one instead of
lying inside it. Thin walls (mugs, bowls, plates) stay thin: watertight
inputs skip CoACD's voxel remeshing (``preprocess_mode "auto"``), which would
thicken walls thinner than a voxel. Shapes built as a union of convex parts
keep those parts as their pieces (:func:`save_convex_parts`).
"""

import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

# open3d must be imported before coacd: once coacd's library is loaded, a
# later ``import open3d`` fails with std::bad_cast.
import open3d as o3d
import coacd
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from s4g_drake.world.objects.model import ObjectError, read_json, write_json, write_obj

logger = logging.getLogger(__name__)
coacd.set_log_level("error")

PIECE_GLOB = "piece_*.obj"
SUMMARY_FILE = "decomposition.json"
DEFAULT_MAX_PIECES = 16
# Volume the merging may add, as a fraction of the mesh's: 5 % makes a can, a box or a scanned fruit one piece and
# keeps a mug's or a bowl's cavity open (docs/benchmarks.md, "Convex pieces of user meshes").
DEFAULT_VOLUME_BUDGET = 0.05
_MIN_PIECE_VOLUME = 1e-10  # m^3; flatter pieces are dropped, Drake cannot hull them


@dataclass(frozen=True)
class Decomposition:
    """An object's convex pieces on disk, with how many CoACD made (1 when the mesh's hull was within the
    budget) and the volume the merging added, as a fraction of the mesh's volume (of CoACD's pieces', for
    an open mesh)."""

    pieces: tuple[Path, ...]
    decomposed: int
    volume_error: float

    def summary(self) -> str:
        """``decomposed -> kept (+volume error)``, as the loader reports it."""
        return f"{self.decomposed} -> {len(self.pieces)} (+{100 * self.volume_error:.1f} %)"


def check_merge_settings(max_pieces: int, volume_budget: float) -> None:
    """Raise ObjectError unless ``max_pieces`` is a whole number >= 1 and ``0 < volume_budget < 1``."""
    whole = isinstance(max_pieces, (int, np.integer)) and not isinstance(max_pieces, bool)
    if not (whole and max_pieces >= 1 and 0 < volume_budget < 1):
        raise ObjectError(f"expected a whole max_pieces >= 1 and 0 < volume_budget < 1 (a fraction of the mesh's "
                          f"volume), got {max_pieces!r} and {volume_budget!r}")


def decompose(mesh: trimesh.Trimesh, cache_dir: Path | str, key: str | None = None, *,
              threshold: float = 0.05, max_pieces: int = DEFAULT_MAX_PIECES,
              volume_budget: float = DEFAULT_VOLUME_BUDGET, merge: bool = True,
              max_hull_vertices: int = 64, max_input_faces: int = 20000) -> Decomposition:
    """Convex pieces of ``mesh`` as OBJ files under ``cache_dir``, computed once.

    The cache folder is named by a hash of the mesh and the parameters
    (prefixed by ``key`` for readability), so a repeated call returns the same
    paths at once. Inputs above ``max_input_faces`` are decimated first. When
    CoACD fails the mesh's convex hull is the single piece. ``max_pieces`` and
    ``volume_budget`` bound the pieces as :func:`merge_pieces` does;
    ``merge=False`` keeps CoACD's pieces as they are (to measure what merging
    saves).
    """
    if len(mesh.faces) == 0:
        raise ObjectError("cannot decompose a mesh with no faces")
    check_merge_settings(max_pieces, volume_budget)
    if not (0 < threshold <= 1 and max_hull_vertices >= 4 and max_input_faces >= 4):
        raise ObjectError(f"expected 0 < threshold <= 1, max_hull_vertices >= 4 and max_input_faces >= 4, "
                          f"got {threshold}, {max_hull_vertices}, {max_input_faces}")
    params = {"threshold": threshold, "max_pieces": max_pieces, "volume_budget": volume_budget, "merge": merge,
              "max_hull_vertices": max_hull_vertices, "max_input_faces": max_input_faces,
              "preprocess_mode": "auto", "seed": 0}
    folder = _cache_folder(cache_dir, key, _mesh_digest(mesh, params))
    if not folder.is_dir():
        pieces, decomposed, error = _convex_pieces(mesh, params)
        _write_pieces([_reduce_hull(p, max_hull_vertices) for p in pieces], folder,
                      {"decomposed": decomposed, "volume_error": error})
    summary = read_json(folder / SUMMARY_FILE)
    return Decomposition(tuple(sorted(folder.glob(PIECE_GLOB))), summary["decomposed"], summary["volume_error"])


def merge_pieces(pieces: Sequence[np.ndarray], volume: float, *, max_pieces: int = DEFAULT_MAX_PIECES,
                 volume_budget: float = DEFAULT_VOLUME_BUDGET) -> tuple[list[np.ndarray], float]:
    """Merge convex pieces (their points, each spanning a volume) greedily into the hulls of their unions.

    Each step merges the pair whose union's hull adds the least volume over
    the two (any pair: two pieces apart can merge cheaply around a third);
    merging goes on while more than ``max_pieces`` remain, and then while the
    volume added in all stays within ``volume_budget`` of ``volume`` (the
    mesh's). A merge of overlapping pieces counts as adding nothing, not as a
    credit. The pairs' costs are a matrix, of which a merge recomputes one
    row. Returns the kept pieces' hull vertices and the volume added, as a
    fraction of ``volume``.
    """
    check_merge_settings(max_pieces, volume_budget)
    if not (volume > 0 and len(pieces) > 0):
        raise ObjectError(f"merging needs at least one piece and a positive volume, got {len(pieces)} and {volume}")
    hulls = [_hull_points(np.asarray(p, dtype=float)) for p in pieces]
    points, volumes = [h[0] for h in hulls], np.array([h[1] for h in hulls])
    cost = np.full((len(points), len(points)), np.inf)
    for i in range(len(points)):
        _update_costs(cost, points, volumes, i, np.arange(i + 1, len(points)))
    alive, added, budget = np.ones(len(points), bool), 0.0, volume_budget * volume
    while alive.sum() > 1:
        i, j = np.unravel_index(np.argmin(cost), cost.shape)
        step = max(float(cost[i, j]), 0.0)
        if alive.sum() <= max_pieces and added + step > budget:
            break
        points[i], volumes[i] = _hull_points(np.vstack([points[i], points[j]]))
        added += step
        alive[j] = False
        cost[j, :] = cost[:, j] = np.inf
        _update_costs(cost, points, volumes, i, np.flatnonzero(alive & (np.arange(len(points)) != i)))
    return [points[k] for k in np.flatnonzero(alive)], added / volume


def _hull_points(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The vertices of a point set's convex hull and its volume."""
    hull = ConvexHull(points)
    return points[hull.vertices], float(hull.volume)


def _update_costs(cost: np.ndarray, points: list[np.ndarray], volumes: np.ndarray, i: int, others: np.ndarray) -> None:
    """Set the volume that merging piece ``i`` with each of ``others`` adds (symmetric)."""
    union = np.array([_hull_points(np.vstack([points[i], points[k]]))[1] for k in others])
    cost[i, others] = cost[others, i] = union - volumes[i] - volumes[others]


def save_convex_parts(parts: list[trimesh.Trimesh], cache_dir: Path | str, key: str | None = None, *,
                      max_hull_vertices: int = 64) -> list[Path]:
    """Known convex parts (their hulls, reduced as CoACD's pieces are) as OBJ files under ``cache_dir``."""
    if not parts or any(len(p.faces) == 0 for p in parts):
        raise ObjectError("convex parts must be a non-empty list of meshes with faces")
    if max_hull_vertices < 4:
        raise ObjectError(f"expected max_hull_vertices >= 4, got {max_hull_vertices}")
    params = {"parts": len(parts), "max_hull_vertices": max_hull_vertices}
    folder = _cache_folder(cache_dir, key, _mesh_digest(trimesh.util.concatenate(parts), params))
    if not folder.is_dir():
        _write_pieces([_reduce_hull(p.convex_hull, max_hull_vertices) for p in parts], folder)
    return sorted(folder.glob(PIECE_GLOB))


def _cache_folder(cache_dir: Path | str, key: str | None, digest: str) -> Path:
    """The pieces' folder: the digest, prefixed by ``key`` for readability."""
    if key is not None and not re.fullmatch(r"[A-Za-z0-9_.-]+", key):
        raise ObjectError(f"cache key {key!r} must contain only letters, digits, '_', '-' and '.'")
    return Path(cache_dir) / (f"{key}-{digest}" if key else digest)


def _mesh_digest(mesh: trimesh.Trimesh, params: dict) -> str:
    """Hash of a mesh's vertices and faces and of the parameters applied to it."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest()[:20]


def to_open3d(mesh: trimesh.Trimesh) -> o3d.geometry.TriangleMesh:
    """Copy a trimesh mesh into an open3d (legacy) triangle mesh."""
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(mesh.faces, dtype=np.int32)))


def _simplify(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """Quadric-decimate ``mesh`` to at most ``max_faces`` faces (open3d)."""
    if len(mesh.faces) <= max_faces:
        return mesh
    source = to_open3d(mesh)
    reduced = source.simplify_quadric_decimation(max_faces)
    # Copy the arrays: numpy views of open3d buffers dangle once ``reduced`` is freed.
    return trimesh.Trimesh(np.array(reduced.vertices), np.array(reduced.triangles))


def _convex_pieces(mesh: trimesh.Trimesh, params: dict) -> tuple[list[trimesh.Trimesh], int, float]:
    """The mesh's hull when within the budget, else CoACD's pieces merged; with how many CoACD made and the
    volume error (see :class:`Decomposition`)."""
    volume = mesh.volume if mesh.is_watertight and mesh.volume > 0 else None
    if params["merge"] and volume is not None:
        hull = mesh.convex_hull
        if hull.volume <= (1 + params["volume_budget"]) * volume:
            return [hull], 1, max(hull.volume / volume - 1, 0.0)
    hulls = _coacd_hulls(mesh, params)
    if not params["merge"]:
        return hulls, len(hulls), 0.0
    kept, error = merge_pieces([h.vertices for h in hulls], volume or sum(h.volume for h in hulls),
                               max_pieces=params["max_pieces"], volume_budget=params["volume_budget"])
    return [trimesh.convex.convex_hull(p) for p in kept], len(hulls), error


def _coacd_hulls(mesh: trimesh.Trimesh, params: dict) -> list[trimesh.Trimesh]:
    """CoACD's pieces' hulls, as many as its threshold needs; the mesh's hull when CoACD fails."""
    source = _simplify(mesh, params["max_input_faces"])
    try:
        parts = coacd.run_coacd(coacd.Mesh(source.vertices, source.faces), threshold=params["threshold"],
                                preprocess_mode=params["preprocess_mode"], seed=params["seed"])
    except Exception as err:  # CoACD raises assorted errors on bad input; the hull is a safe answer
        logger.warning("coacd failed (%s); using the convex hull as the collision shape", err)
        parts = []
    return [h for h in (_hull(v) for v, _ in parts) if h is not None] or [mesh.convex_hull]


def _hull(points: np.ndarray) -> trimesh.Trimesh | None:
    """Convex hull of a CoACD piece, or None when it is flat or tiny."""
    try:
        hull = trimesh.convex.convex_hull(points)
    except QhullError:
        return None
    return hull if hull.volume > _MIN_PIECE_VOLUME else None


def _reduce_hull(hull: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """Reduce a convex piece to at most ``max_vertices`` vertices, keeping its volume."""
    if len(hull.vertices) <= max_vertices:
        return hull
    reduced = trimesh.convex.convex_hull(_simplify(hull, 2 * max_vertices - 4).vertices)
    scale = (hull.volume / reduced.volume) ** (1.0 / 3.0)
    centre = reduced.center_mass
    reduced.vertices = centre + (reduced.vertices - centre) * scale
    return reduced


def _write_pieces(pieces: list[trimesh.Trimesh], folder: Path, summary: dict | None = None) -> None:
    """Write pieces (and a decomposition's summary) into a temporary folder, then move it into place atomically."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    for k, piece in enumerate(pieces):
        write_obj(piece, tmp / f"piece_{k:03d}.obj")
    if summary is not None:
        write_json(tmp / SUMMARY_FILE, summary)
    try:
        os.replace(tmp, folder)
    except OSError:  # another process finished the same folder first
        shutil.rmtree(tmp)
        if not folder.is_dir():
            raise
