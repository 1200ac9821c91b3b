"""Load user objects from a folder of meshes, URDF/SDF files or YCB-style subfolders.

Each object's mesh is scaled to metres (by the scale given, else guessing
millimetres from its size), repaired where possible (degenerate faces, winding,
inverted normals, holes), decomposed into convex pieces and written under a
cache folder keyed by a content hash, so a second load only reads
``object.json``. Repairs and unit guesses are reported in one warning per
object, and every load reports each object's convex pieces (as decomposed,
as kept after merging, the volume merging added) in one ObjectPiecesWarning; an
object that scaling leaves under MIN_SIZE across or MIN_THICKNESS thin
vanishes, and is refused by name.
"""

import hashlib
import json
import urllib.parse
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import open3d as o3d
import numpy as np
import trimesh
from tqdm import tqdm

from s4g_drake.world.objects.decomposition import (
    DEFAULT_MAX_PIECES, DEFAULT_VOLUME_BUDGET, Decomposition, check_merge_settings, decompose, to_open3d,
)
from s4g_drake.world.objects.model import (
    INDEX_FILE, ObjectError, ObjectModel, inertial_properties, load_library, read_json, write_json, write_obj,
)

MESH_SUFFIXES = (".obj", ".stl", ".ply")
DESCRIPTION_SUFFIXES = (".urdf", ".sdf")
YCB_MESH = Path("google_16k") / "textured.obj"
DEFAULT_CACHE_DIR = Path("~/.cache/s4g_drake/objects")
DEFAULT_DENSITY = 500.0
MILLIMETRE_DIAGONAL = 3.0  # m; without a given scale, larger bounding-box diagonals are taken to be in millimetres
MIN_SIZE = 0.005  # m across: a smaller object is below the depth camera's 5 mm voxel
MIN_THICKNESS = 0.001  # m: a thinner one breaks the simulation's contact and inertia
_CACHE_VERSION = 3


class ObjectRepairWarning(UserWarning):
    """A user object was repaired or rescaled on load (it is still used)."""


class ObjectPiecesWarning(UserWarning):
    """The convex pieces of a folder's objects, reported on every load so that a slow collision shape shows;
    ``decompositions`` holds each object's name and decomposition, in the order loaded."""

    def __init__(self, decompositions: list[tuple[str, Decomposition]]) -> None:
        counts = ", ".join(f"{name} {d.summary()}" for name, d in decompositions)
        super().__init__(f"convex pieces per object (decomposed -> kept, volume added by merging): {counts}")
        self.decompositions = decompositions


@dataclass(frozen=True)
class _Source:
    """Where one object comes from: its mesh and what its URDF/SDF says about it."""

    name: str
    mesh: Path
    description: Path | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    mass: float | None = None
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    uses: frozenset[Path] = frozenset()  # every mesh file the description names (visual and collision)


@dataclass(frozen=True)
class _Settings:
    """The load's settings that change an object's outputs."""

    scale: float | None
    mass: float | None
    density: float
    max_pieces: int
    volume_budget: float


def load_object_folder(path: Path | str, *, scale: float | None = None, mass: float | None = None,
                       density: float = DEFAULT_DENSITY, cache_dir: Path | str | None = None,
                       max_pieces: int = DEFAULT_MAX_PIECES, volume_budget: float = DEFAULT_VOLUME_BUDGET,
                       ) -> list[ObjectModel]:
    """Load every object in a folder.

    A library folder (an ``index.json``, as ``python -m s4g_drake.world.objects.library`` builds) loads as
    that library, its objects as built: ``scale`` and ``mass`` are for meshes and refused there.
    Otherwise objects are top-level OBJ/STL/PLY files, top-level URDF/SDF files (their
    first visual mesh, its scale and the link mass), and subfolders holding
    one object each (a URDF/SDF, else ``google_16k/textured.obj``, else their
    only mesh). ``scale`` multiplies every mesh and is obeyed as given; without
    it, a mesh whose bounding-box diagonal exceeds MILLIMETRE_DIAGONAL is taken
    to be in millimetres. ``mass`` overrides every object's mass, otherwise a
    declared mass or ``density`` (kg/m^3) is used. ``max_pieces`` and
    ``volume_budget`` bound each object's convex pieces (decomposition.decompose).
    """
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise ObjectError(f"object folder not found: {folder}")
    if (scale is not None and not scale > 0) or not density > 0 or (mass is not None and not mass > 0):
        raise ObjectError(f"scale, density and mass must be positive, got {scale}, {density}, {mass}")
    check_merge_settings(max_pieces, volume_budget)
    if (folder / INDEX_FILE).is_file():
        if scale not in (None, 1.0) or mass is not None:
            raise ObjectError(f"{folder} is a built object library: its objects keep their sizes and masses "
                              f"(rebuild it with --scale instead of scaling or weighing it on load)")
        return load_library(folder)
    sources = _find_sources(folder)
    if not sources:
        raise ObjectError(f"no meshes ({', '.join(MESH_SUFFIXES + DESCRIPTION_SUFFIXES)}) found in {folder}")
    cache = Path(cache_dir if cache_dir is not None else DEFAULT_CACHE_DIR).expanduser().resolve()
    settings = _Settings(scale, mass, density, max_pieces, volume_budget)
    models, decompositions = [], []
    for source in tqdm(sources, desc="objects", unit="object", leave=False, disable=None):  # a bar on terminals only
        model, repairs, decomposition = _load_source(source, settings, cache)
        if repairs:
            warnings.warn(f"object {source.name!r} ({source.mesh}): {'; '.join(repairs)}",
                          ObjectRepairWarning, stacklevel=2)
        models.append(model)
        decompositions.append((source.name, decomposition))
    warnings.warn(ObjectPiecesWarning(decompositions), stacklevel=2)
    return models


def _visible(path: Path) -> bool:
    """Whether a path is not hidden (no leading dot)."""
    return not path.name.startswith(".")


def _find_sources(folder: Path) -> list[_Source]:
    """Objects of a folder: its URDF/SDF files, loose meshes and object subfolders.

    A folder that is itself one YCB object (``google_16k/textured.obj``) is that object.
    """
    if (folder / YCB_MESH).is_file():
        return [_Source(folder.resolve().name, folder / YCB_MESH)]
    entries = sorted(p for p in folder.iterdir() if _visible(p))
    files = [p for p in entries if p.is_file()]
    sources = [_parse_description(p, p.stem) for p in files if p.suffix.lower() in DESCRIPTION_SUFFIXES]
    used = {p for s in sources for p in s.uses | {s.mesh.resolve()}}
    sources += [_Source(p.stem, p) for p in files
                if p.suffix.lower() in MESH_SUFFIXES and p.resolve() not in used]
    for sub in (p for p in entries if p.is_dir()):
        source = _subfolder_source(sub, used)
        if source is not None:
            sources.append(source)
    return sources


def _subfolder_source(folder: Path, used: set[Path]) -> _Source | None:
    """The one object of a subfolder, or None when it holds no mesh (e.g. textures)."""
    descriptions = sorted(p for p in folder.iterdir()
                          if p.is_file() and _visible(p) and p.suffix.lower() in DESCRIPTION_SUFFIXES)
    if len(descriptions) > 1:
        names = ", ".join(p.name for p in descriptions)
        raise ObjectError(f"{folder} holds several URDF/SDF files ({names}); "
                          f"expected one object per subfolder")
    if descriptions:
        return _parse_description(descriptions[0], folder.name)
    if (folder / YCB_MESH).is_file():
        return _Source(folder.name, folder / YCB_MESH)
    meshes = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
                    and p.resolve() not in used
                    and not any(part.startswith(".") for part in p.relative_to(folder).parts))
    if len(meshes) > 1:
        names = ", ".join(str(p.relative_to(folder)) for p in meshes)
        raise ObjectError(f"{folder} holds several meshes ({names}); expected one object per subfolder "
                          f"(keep one mesh, or add {YCB_MESH.as_posix()})")
    return _Source(folder.name, meshes[0]) if meshes else None


def _parse_description(path: Path, name: str) -> _Source:
    """Read the first visual mesh, its scale and pose, and the mass from a URDF or SDF file."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as err:
        raise ObjectError(f"cannot read {path}: {err}") from err
    visual = next((v for v in root.iter("visual") if v.find("geometry/mesh") is not None), None)
    if visual is None:
        raise ObjectError(f"{path} has no visual <mesh>; expected a visual mesh to load")
    mesh = visual.find("geometry/mesh")
    if path.suffix.lower() == ".urdf":
        uri, scale_text = mesh.get("filename"), mesh.get("scale")
        origin = visual.find("origin")
        pose_text = "" if origin is None else f"{origin.get('xyz', '0 0 0')} {origin.get('rpy', '0 0 0')}"
        mass_el = root.find(".//inertial/mass")
        mass_text = mass_el.get("value") if mass_el is not None else None
    else:
        uri, scale_text = mesh.findtext("uri"), mesh.findtext("scale")
        pose_text = visual.findtext("pose") or ""
        mass_text = root.findtext(".//inertial/mass")
    if not uri:
        raise ObjectError(f"{path}: the visual <mesh> names no file")
    return _Source(
        name=name,
        mesh=_resolve_uri(uri.strip(), path),
        description=path,
        uses=_referenced_meshes(root, path),
        scale=tuple(_numbers(scale_text, 3, path, "mesh scale")) if scale_text else (1.0, 1.0, 1.0),
        mass=_numbers(mass_text, 1, path, "mass")[0] if mass_text else None,
        pose=_pose_matrix(_numbers(pose_text, 6, path, "visual pose")) if pose_text.strip() else np.eye(4),
    )


def _referenced_meshes(root: ET.Element, path: Path) -> frozenset[Path]:
    """Existing mesh files named anywhere in a URDF/SDF, so they are not loaded as objects too."""
    found = set()
    for mesh in root.iter("mesh"):
        uri = (mesh.get("filename") or mesh.findtext("uri") or "").strip()
        try:
            found.add(_resolve_uri(uri, path).resolve())
        except ObjectError:
            continue
    return frozenset(found)


def _numbers(text: str, count: int, path: Path, what: str) -> list[float]:
    """Parse ``count`` whitespace-separated numbers (a single value is broadcast)."""
    try:
        values = [float(v) for v in text.split()]
    except ValueError as err:
        raise ObjectError(f"{path}: invalid {what} {text!r}") from err
    if len(values) == 1 and count == 3:
        values *= 3
    if len(values) != count:
        raise ObjectError(f"{path}: {what} needs {count} numbers, got {text!r}")
    return values


def _pose_matrix(xyz_rpy: list[float]) -> np.ndarray:
    """4x4 transform of a URDF/SDF pose (translation, then fixed-axis roll-pitch-yaw)."""
    pose = trimesh.transformations.euler_matrix(*xyz_rpy[3:], axes="sxyz")
    pose[:3, 3] = xyz_rpy[:3]
    return pose


def _resolve_uri(uri: str, description: Path) -> Path:
    """Mesh path of a URDF/SDF uri: relative to the file, absolute, or file://."""
    parsed = urllib.parse.urlparse(uri)
    if parsed.scheme == "file":
        path = Path(urllib.parse.unquote(parsed.netloc + parsed.path))
    elif parsed.scheme:
        raise ObjectError(f"{description}: {parsed.scheme}:// URIs are not supported ({uri}); "
                          f"use a path relative to the file or a file:// URI")
    else:
        path = Path(uri)
    path = path if path.is_absolute() else description.parent / path
    if not path.is_file():
        raise ObjectError(f"{description}: mesh file not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ObjectError(f"{description}: unsupported mesh {path.name}; expected {', '.join(MESH_SUFFIXES)}")
    return path


def _source_digest(source: _Source, settings: _Settings) -> str:
    """Hash of an object's files and of every setting that changes its outputs."""
    h = hashlib.sha256()
    for path in (source.mesh, source.description):
        if path is not None:
            h.update(path.read_bytes())
    values = [_CACHE_VERSION, source.scale, source.mass, source.pose.tolist(), settings.scale, settings.mass,
              settings.density, settings.max_pieces, settings.volume_budget]
    h.update(json.dumps(values).encode())
    return h.hexdigest()[:20]


def _load_source(source: _Source, settings: _Settings, cache: Path) -> tuple[ObjectModel, list[str], Decomposition]:
    """Build an object's cached files, or read them back; returns the model, its repairs and its decomposition."""
    folder = cache / f"{source.name}-{_source_digest(source, settings)}"
    meta = folder / "object.json"
    if meta.is_file():
        data = read_json(meta)
        model = ObjectModel.from_json(data, folder, meta)
        return model, list(data["repairs"]), Decomposition(model.collision_meshes, **data["pieces"])
    mesh, notes = _prepare_mesh(source, settings.scale)
    solid = mesh if mesh.is_watertight else mesh.convex_hull
    mass = settings.mass if settings.mass is not None else source.mass
    total, com, inertia = inertial_properties(solid, settings.density, mass)
    write_obj(mesh, folder / "visual.obj", normals=True)
    decomposition = decompose(mesh, folder, key="convex", max_pieces=settings.max_pieces,
                              volume_budget=settings.volume_budget)
    model = ObjectModel(name=source.name, family="user", visual_mesh=folder / "visual.obj",
                        collision_meshes=decomposition.pieces, mass=total, com=com, inertia=inertia,
                        watertight=mesh.is_watertight)
    pieces = {"decomposed": decomposition.decomposed, "volume_error": decomposition.volume_error}
    write_json(meta, {**model.to_json(folder), "source": str(source.mesh), "repairs": notes, "pieces": pieces})
    return model, notes, decomposition


def _prepare_mesh(source: _Source, scale: float | None) -> tuple[trimesh.Trimesh, list[str]]:
    """Read, scale to metres, place in the object frame and repair a source mesh."""
    mesh = _read_mesh(source.mesh)
    if not mesh.nondegenerate_faces().any():
        raise ObjectError(f"mesh file {source.mesh} has only degenerate (zero-area) faces")
    mesh.apply_scale(np.asarray(source.scale) * (1.0 if scale is None else scale))
    notes = []
    diagonal = float(np.linalg.norm(mesh.extents))
    if scale is None and diagonal > MILLIMETRE_DIAGONAL:
        mesh.apply_scale(0.001)
        notes.append(f"bounding-box diagonal {diagonal:.3g} m > {MILLIMETRE_DIAGONAL:g} m: "
                     f"assumed millimetres, scaled by 0.001 (give --objects-scale to set the units)")
    if mesh.extents.max() < MIN_SIZE or mesh.extents.min() < MIN_THICKNESS:
        sides = " x ".join(f"{1000 * v:.3g}" for v in mesh.extents)
        raise ObjectError(f"object {source.name!r} ({source.mesh}) vanishes once scaled: {sides} mm, under "
                          f"{1000 * MIN_SIZE:g} mm across or {1000 * MIN_THICKNESS:g} mm thin; check its units and --objects-scale")
    mesh.apply_transform(source.pose)
    mesh, repairs = repair_mesh(mesh)
    return mesh, notes + repairs


def _read_mesh(path: Path) -> trimesh.Trimesh:
    """Read a mesh file's geometry (textures dropped) or raise a clear ObjectError."""
    try:
        loaded = trimesh.load(path, process=False, skip_materials=True)
    except Exception as err:  # trimesh raises many types on malformed files
        raise ObjectError(f"cannot read mesh file {path}: {err}") from err
    parts = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [p for p in parts if isinstance(p, trimesh.Trimesh) and len(p.faces)]
    if not meshes:
        if not any(len(getattr(p, "vertices", ())) for p in parts):
            raise ObjectError(f"cannot read mesh file {path}: no geometry found (corrupt or not a "
                              f"{path.suffix.lstrip('.').upper()} file?)")
        raise ObjectError(f"mesh file {path} has no faces (only vertices); expected a triangle mesh")
    return trimesh.util.concatenate(meshes)


def repair_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, list[str]]:
    """Weld vertices, drop degenerate and duplicate faces, fix winding and normals, fill holes.

    Returns the repaired mesh and a description of each repair made (welding
    duplicated vertices, as every STL needs, is not reported).
    """
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    mesh.merge_vertices()
    notes = []
    count = len(mesh.faces)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) < count:
        notes.append(f"removed {count - len(mesh.faces)} degenerate or duplicate faces")
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
        notes.append("made face winding consistent")
    if not mesh.is_watertight:
        filled = _fill_holes(mesh)
        if filled.is_watertight:
            notes.append(f"filled holes with {len(filled.faces) - len(mesh.faces)} faces")
            mesh = filled
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
        notes.append("flipped inward-facing normals")
    if not mesh.is_watertight:
        notes.append("still not watertight: mass and inertia come from its convex hull")
    return mesh, notes


def _fill_holes(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Close boundary loops with open3d's hole filling, orienting the new faces consistently."""
    # Keep every open3d mesh referenced while in use and copy the arrays out:
    # open3d outputs may view their inputs' buffers, which dangle once freed.
    source = o3d.t.geometry.TriangleMesh.from_legacy(to_open3d(mesh))
    filled = source.fill_holes().to_legacy()
    result = trimesh.Trimesh(np.array(filled.vertices), np.array(filled.triangles))
    trimesh.repair.fix_winding(result)
    return result
