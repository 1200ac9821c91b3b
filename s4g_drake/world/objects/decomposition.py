"""Convex decomposition of object meshes with CoACD, cached on disk.

Drake's contact is fast on few convex pieces with few vertices, so CoACD
makes at most ``max_pieces`` (merging the most alike beyond that; a convex
shape is one piece) and each piece is reduced to ``max_hull_vertices`` by
quadric decimation and rescaled to its original hull volume, so that the
reduced surface straddles the true one instead of lying inside it. Thin walls
(mugs, bowls, plates) stay thin: watertight inputs skip CoACD's voxel
remeshing (``preprocess_mode "auto"``), which would thicken walls thinner
than a voxel. Shapes built as a union of convex parts keep those parts as
their pieces (:func:`save_convex_parts`).
"""

import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

# open3d must be imported before coacd: once coacd's library is loaded, a
# later ``import open3d`` fails with std::bad_cast.
import open3d as o3d
import coacd
import numpy as np
import trimesh
from scipy.spatial import QhullError

from s4g_drake.world.objects.model import ObjectError, write_obj

logger = logging.getLogger(__name__)
coacd.set_log_level("error")

PIECE_GLOB = "piece_*.obj"
DEFAULT_MAX_PIECES = 16
_MIN_PIECE_VOLUME = 1e-10  # m^3; flatter pieces are dropped, Drake cannot hull them


def decompose(mesh: trimesh.Trimesh, cache_dir: Path | str, key: str | None = None, *,
              threshold: float = 0.05, max_pieces: int = DEFAULT_MAX_PIECES,
              max_hull_vertices: int = 64, max_input_faces: int = 20000) -> list[Path]:
    """Convex pieces of ``mesh`` as OBJ files under ``cache_dir``, computed once.

    The cache folder is named by a hash of the mesh and the parameters
    (prefixed by ``key`` for readability), so a repeated call returns the same
    paths at once. Inputs above ``max_input_faces`` are decimated first. When
    CoACD fails the mesh's convex hull is the single piece.
    """
    if len(mesh.faces) == 0:
        raise ObjectError("cannot decompose a mesh with no faces")
    if not (0 < threshold <= 1 and max_pieces >= 1 and max_hull_vertices >= 4 and max_input_faces >= 4):
        raise ObjectError(f"expected 0 < threshold <= 1, max_pieces >= 1, max_hull_vertices >= 4 and max_input_faces "
                          f">= 4, got {threshold}, {max_pieces}, {max_hull_vertices}, {max_input_faces}")
    params = {"threshold": threshold, "max_pieces": max_pieces, "max_hull_vertices": max_hull_vertices,
              "max_input_faces": max_input_faces, "preprocess_mode": "auto", "seed": 0}
    folder = _cache_folder(cache_dir, key, _mesh_digest(mesh, params))
    if not folder.is_dir():
        _write_pieces(_convex_pieces(mesh, params), folder)
    return sorted(folder.glob(PIECE_GLOB))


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


def _convex_pieces(mesh: trimesh.Trimesh, params: dict) -> list[trimesh.Trimesh]:
    """Run CoACD and reduce its pieces; fall back to the convex hull on failure."""
    source = _simplify(mesh, params["max_input_faces"])
    try:
        parts = coacd.run_coacd(coacd.Mesh(source.vertices, source.faces), threshold=params["threshold"],
                                max_convex_hull=params["max_pieces"], preprocess_mode=params["preprocess_mode"],
                                seed=params["seed"])
    except Exception as err:  # CoACD raises assorted errors on bad input; the hull is a safe answer
        logger.warning("coacd failed (%s); using the convex hull as the collision shape", err)
        parts = []
    hulls = [h for h in (_hull(v) for v, _ in parts) if h is not None] or [mesh.convex_hull]
    return [_reduce_hull(h, params["max_hull_vertices"]) for h in hulls]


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


def _write_pieces(pieces: list[trimesh.Trimesh], folder: Path) -> None:
    """Write pieces into a temporary folder, then move it into place atomically."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    for k, piece in enumerate(pieces):
        write_obj(piece, tmp / f"piece_{k:03d}.obj")
    try:
        os.replace(tmp, folder)
    except OSError:  # another process finished the same folder first
        shutil.rmtree(tmp)
        if not folder.is_dir():
            raise
