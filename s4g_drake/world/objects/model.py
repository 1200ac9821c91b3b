"""The ObjectModel value type: meshes and inertia of one rigid object.

Also its Drake SDF model string, atomic file writes, and the on-disk library
format: a folder with ``index.json`` listing objects by paths relative to the
folder, and one subfolder per object.
"""

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import numpy as np
import trimesh

INDEX_FILE = "index.json"
FORMAT_VERSION = 1
MU_DYNAMIC = 0.6
MU_STATIC = 0.7
HYDROELASTIC_MODULUS = 5e6  # Pa: household plastics in contact feel ~1e6–1e7; 5e6 keeps penetration < 1 mm
DEFAULT_COLOR = (0.7, 0.7, 0.7, 1.0)


class ObjectError(ValueError):
    """Invalid object input: a missing or unreadable file, or an invalid value."""


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object: visual mesh, convex collision pieces and inertia (SI units, object frame).

    ``inertia`` is about the centre of mass ``com``. ``watertight`` says whether
    the visual mesh is closed: an open user mesh's mass properties come from
    its convex hull, a procedural ``scan``'s from the closed solid it was cut
    from. ``held_out`` marks objects of a family kept out of training.
    """

    name: str
    family: str
    visual_mesh: Path
    collision_meshes: tuple[Path, ...]
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    watertight: bool
    color: tuple[float, float, float, float] = field(default=DEFAULT_COLOR)
    held_out: bool = False

    def __post_init__(self) -> None:
        """Normalise types and reject physically invalid values."""
        com = np.array(self.com, dtype=float)
        inertia = np.array(self.inertia, dtype=float)
        if com.shape != (3,) or inertia.shape != (3, 3):
            raise ObjectError(f"object {self.name!r}: com must have shape (3,) and inertia (3, 3), "
                              f"got {com.shape} and {inertia.shape}")
        if not (math.isfinite(self.mass) and self.mass > 0):
            raise ObjectError(f"object {self.name!r}: mass must be a positive number, got {self.mass}")
        if not self.collision_meshes:
            raise ObjectError(f"object {self.name!r}: needs at least one collision mesh")
        com.setflags(write=False)
        inertia.setflags(write=False)
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "visual_mesh", Path(self.visual_mesh))
        object.__setattr__(self, "collision_meshes", tuple(Path(p) for p in self.collision_meshes))
        object.__setattr__(self, "color", tuple(float(c) for c in self.color))
        object.__setattr__(self, "held_out", bool(self.held_out))

    def load_mesh(self) -> trimesh.Trimesh:
        """Load the visual mesh (metres, object frame)."""
        return trimesh.load(self.visual_mesh, file_type="obj", force="mesh")

    def sdf(self, model_name: str, *, mu_dynamic: float = MU_DYNAMIC, mu_static: float = MU_STATIC) -> str:
        """A complete SDF 1.9 model with one link ``body`` for Drake's Parser.

        Collision pieces are declared convex and rigid-hydroelastic; the
        workcell's surfaces and the gripper's pads are compliant, so an object
        resting or pinched gets a contact patch rather than one point per
        piece (object against object stays point contact). Mesh URIs are
        absolute ``file://`` URIs so the string parses from anywhere.
        """
        i = self.inertia.tolist()
        friction = (f"<drake:proximity_properties><drake:rigid_hydroelastic/>"
                    f"<drake:mu_dynamic>{mu_dynamic}</drake:mu_dynamic>"
                    f"<drake:mu_static>{mu_static}</drake:mu_static></drake:proximity_properties>")
        collisions = "\n".join(
            f'      <collision name="collision_{k:03d}"><geometry><mesh>'
            f"<uri>{escape(_uri(p))}</uri><drake:declare_convex/></mesh></geometry>{friction}</collision>"
            for k, p in enumerate(self.collision_meshes))
        return f"""<?xml version="1.0"?>
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name={quoteattr(model_name)}>
    <link name="body">
      <inertial>
        <pose>{_floats(self.com)} 0 0 0</pose>
        <mass>{self.mass!r}</mass>
        <inertia><ixx>{i[0][0]!r}</ixx><ixy>{i[0][1]!r}</ixy><ixz>{i[0][2]!r}</ixz>\
<iyy>{i[1][1]!r}</iyy><iyz>{i[1][2]!r}</iyz><izz>{i[2][2]!r}</izz></inertia>
      </inertial>
      <visual name="visual"><geometry><mesh><uri>{escape(_uri(self.visual_mesh))}</uri></mesh></geometry>\
<material><diffuse>{_floats(self.color)}</diffuse></material></visual>
{collisions}
    </link>
  </model>
</sdf>
"""

    def to_json(self, base: Path) -> dict[str, Any]:
        """JSON-ready description with mesh paths relative to ``base``."""
        return {
            "name": self.name,
            "family": self.family,
            "visual_mesh": _relative(self.visual_mesh, base),
            "collision_meshes": [_relative(p, base) for p in self.collision_meshes],
            "mass": self.mass,
            "com": self.com.tolist(),
            "inertia": self.inertia.tolist(),
            "watertight": self.watertight,
            "color": list(self.color),
            "held_out": self.held_out,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], base: Path, source: Path) -> "ObjectModel":
        """Rebuild from :meth:`to_json` output; ``source`` names the file in errors."""
        if not isinstance(data, dict):
            raise ObjectError(f"{source}: expected each object entry to be a JSON object, got {data!r:.60}")
        keys = ("name", "family", "visual_mesh", "collision_meshes", "mass", "com", "inertia", "watertight")
        missing = [k for k in keys if k not in data]
        if missing:
            raise ObjectError(f"{source}: object entry lacks {', '.join(missing)}")
        meshes = [base / data["visual_mesh"], *(base / p for p in data["collision_meshes"])]
        absent = [str(p) for p in meshes if not p.is_file()]
        if absent:
            raise ObjectError(f"{source}: mesh file not found: {', '.join(absent)}")
        if not isinstance(data.get("held_out", False), bool):
            raise ObjectError(f"{source}: 'held_out' of {data.get('name')!r} must be true or false, "
                              f"got {data['held_out']!r}")
        try:
            return cls(name=str(data["name"]), family=str(data["family"]), visual_mesh=meshes[0],
                       collision_meshes=tuple(meshes[1:]), mass=float(data["mass"]), com=data["com"],
                       inertia=data["inertia"], watertight=bool(data["watertight"]),
                       color=tuple(data.get("color", DEFAULT_COLOR)), held_out=data.get("held_out", False))
        except (TypeError, ValueError) as err:
            raise ObjectError(f"{source}: invalid object entry {data.get('name')!r}: {err}") from err


def _relative(path: Path, base: Path) -> str:
    """``path`` relative to ``base`` in POSIX form; library meshes must live inside it."""
    try:
        return path.resolve().relative_to(Path(base).resolve()).as_posix()
    except ValueError as err:
        raise ObjectError(f"mesh {path} is not inside the folder {base} it is saved with") from err


def _uri(path: Path) -> str:
    """Absolute file:// URI of a path."""
    return Path(path).resolve().as_uri()


def _floats(values: Any) -> str:
    """Space-separated full-precision floats."""
    return " ".join(repr(float(v)) for v in values)


def inertial_properties(mesh: trimesh.Trimesh, density: float,
                        mass: float | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia about it of a closed mesh.

    The mass is ``density * volume`` unless ``mass`` is given, in which case
    the inertia is scaled to that mass (uniform density assumed).
    """
    if not mesh.is_watertight or mesh.volume <= 0:
        raise ObjectError("mass properties need a watertight, outward-facing mesh with positive volume")
    if mass is None:
        if not density > 0:
            raise ObjectError(f"density must be positive, got {density}")
        mass = density * mesh.volume
    elif not mass > 0:
        raise ObjectError(f"mass must be positive, got {mass}")
    props = mesh.mass_properties
    return float(mass), np.asarray(props.center_mass), np.asarray(props.inertia) * (mass / props.mass)


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, prefix=f".{path.name}.", suffix=".tmp",
                                     delete=False) as tmp:
        tmp.write(text)
    os.replace(tmp.name, path)


def write_obj(mesh: trimesh.Trimesh, path: Path, *, normals: bool = False) -> None:
    """Write an OBJ atomically, at 10 nm precision so no vertices weld when read.

    Visual meshes need `normals`: Drake's VTK renderer refuses an OBJ without them.
    """
    text = trimesh.exchange.obj.export_obj(mesh, include_normals=normals, include_color=False,
                                           include_texture=False, digits=8, header=None)
    write_text_atomic(path, text)


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically."""
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")


def read_json(path: Path) -> Any:
    """Read a JSON file, raising ObjectError when it is missing or corrupt."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ObjectError(f"file not found: {path}") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ObjectError(f"cannot read {path}: {err}") from err


def save_library(folder: Path, models: list[ObjectModel]) -> Path:
    """Write the library ``index.json`` (paths relative to ``folder``), atomically."""
    folder = Path(folder).resolve()
    index = folder / INDEX_FILE
    write_json(index, {"version": FORMAT_VERSION, "objects": [m.to_json(folder) for m in models]})
    return index


def load_library(folder: Path | str) -> list[ObjectModel]:
    """Load every object listed in ``folder/index.json``, checking that all mesh files exist."""
    folder = Path(folder).expanduser().resolve()
    if not folder.is_dir():
        raise ObjectError(f"object library folder not found: {folder}")
    index = folder / INDEX_FILE
    if not index.is_file():
        raise ObjectError(f"object library index not found: {index} (build one with "
                          f"python -m s4g_drake.world.objects.library)")
    data = read_json(index)
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list):
        raise ObjectError(f"{index}: expected a JSON object with an 'objects' list")
    if data.get("version") != FORMAT_VERSION:
        raise ObjectError(f"{index}: unsupported format version {data.get('version')!r}, "
                          f"expected {FORMAT_VERSION}")
    return [ObjectModel.from_json(entry, folder, index) for entry in data["objects"]]
