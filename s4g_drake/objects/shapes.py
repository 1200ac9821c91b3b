"""Procedural household-like object shapes with randomised dimensions.

Every generator draws its dimensions from a ``numpy.random.Generator`` and
returns a watertight ``trimesh.Trimesh`` in metres, translated so its centre
of mass is the origin, plus the sampled dimensions. Sizes keep at least one
dimension, wall, rim or neck within a 0.06 m parallel-gripper opening. Solids of
revolution and booleans go through manifold3d so the result stays watertight.
"""

from collections.abc import Callable

import manifold3d as mf
import numpy as np
import trimesh

from s4g_drake.objects.model import ObjectError

Dims = dict[str, float | str]

FAMILIES: tuple[str, ...] = (
    "box", "cylinder", "bottle", "mug", "bowl", "plate", "fruit", "irregular",
)

# Bulk densities (kg/m^3) that give household masses for each family's mesh:
# boxes are packaged goods, cans and bottles are filled with liquid and meshed
# solid, mugs/bowls/plates are ceramic shells, fruit is slightly below water,
# irregular objects are hardwood or dense plastic toys.
FAMILY_DENSITY: dict[str, float] = {
    "box": 300.0,
    "cylinder": 1000.0,
    "bottle": 800.0,
    "mug": 2300.0,
    "bowl": 2300.0,
    "plate": 2300.0,
    "fruit": 950.0,
    "irregular": 700.0,
}

_SEGMENTS = 64
_GRIP_WIDTH = 0.06  # m: a parallel gripper with a 0.068 m opening closes on features this wide


def _to_trimesh(solid: mf.Manifold) -> trimesh.Trimesh:
    """Convert a manifold3d solid into a trimesh mesh.

    Edges under 10 micrometres left by booleans are collapsed first: welding
    their ends (as mesh readers do) would leave non-manifold edges.
    """
    out = solid.simplify(1e-5).to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))


def _revolve(profile: np.ndarray, segments: int = _SEGMENTS) -> mf.Manifold:
    """Revolve a closed (x, z) profile polygon about the z axis."""
    return mf.Manifold.revolve(mf.CrossSection([profile], mf.FillRule.NonZero), segments)


def _solid_profile(outer: np.ndarray) -> np.ndarray:
    """Close an outer (x, z) curve running bottom to top into a polygon on the axis."""
    return np.vstack([[0.0, outer[0, 1]], outer, [0.0, outer[-1, 1]]])


def _vessel(outer: np.ndarray, wall: float) -> tuple[mf.CrossSection, mf.CrossSection]:
    """Axial cross-sections of an open-top vessel: its outline and its cavity.

    ``outer`` is the outer (x, z) curve from the base to the rim. The cavity is
    the outline, extended above the rim, inset by ``wall``; so the base and the
    side walls are both ``wall`` thick (normal to the surface).
    """
    half = _solid_profile(outer)
    outline = mf.CrossSection([half, half * [-1.0, 1.0]], mf.FillRule.NonZero)
    rim_x, rim_z = outer[-1]
    lid = mf.CrossSection.square((2.0 * rim_x, 4.0 * wall)).translate((-rim_x, rim_z - wall))
    return outline, (outline + lid).offset(-wall, mf.JoinType.Round, circular_segments=16)


def _shell(outer: np.ndarray, wall: float) -> mf.Manifold:
    """Thin-walled open-top vessel of constant wall thickness (see :func:`_vessel`)."""
    outline, cavity = _vessel(outer, wall)
    return mf.Manifold.revolve(outline - cavity, _SEGMENTS)


def _rounded_corner(cx: float, cz: float, r: float, start: float, n: int = 6) -> np.ndarray:
    """Quarter arc of radius ``r`` about (cx, cz), from angle ``start`` turning +90 deg."""
    t = start + np.linspace(0.0, np.pi / 2, n)
    return np.column_stack([cx + r * np.cos(t), cz + r * np.sin(t)])


def _box(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Packaged-goods box with slightly rounded edges; one side 3-6 cm."""
    dims = {
        "width": rng.uniform(0.05, 0.16),
        "depth": rng.uniform(0.03, 0.06),
        "height": rng.uniform(0.06, 0.22),
        "edge_radius": rng.uniform(0.002, 0.005),
    }
    size = np.array([dims["width"], dims["depth"], dims["height"]])
    return _rounded_box(size, dims["edge_radius"]), dims


def _rounded_box(size: np.ndarray, radius: float) -> mf.Manifold:
    """Centred box of extents ``size`` whose edges are rounded with ``radius``."""
    half = size / 2 - radius
    corners = np.stack(np.meshgrid(*[[-h, h] for h in half], indexing="ij"), -1).reshape(-1, 3)
    sphere = mf.Manifold.sphere(radius, 40)
    return mf.Manifold.batch_hull([sphere.translate(tuple(c)) for c in corners])


def _cylinder(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Can: a cylinder 4-6 cm across with rounded rims."""
    dims = {"radius": rng.uniform(0.02, 0.03), "height": rng.uniform(0.06, 0.16),
            "rim_radius": rng.uniform(0.002, 0.004)}
    return _rounded_cylinder(dims["radius"], dims["height"], dims["rim_radius"]), dims


def _rounded_cylinder(radius: float, height: float, rim: float) -> mf.Manifold:
    """Cylinder standing on z = 0 whose two rims are rounded with radius ``rim``."""
    outer = np.vstack([
        _rounded_corner(radius - rim, rim, rim, -np.pi / 2),
        _rounded_corner(radius - rim, height - rim, rim, 0.0),
    ])
    return _revolve(_solid_profile(outer))


def _bottle(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Bottle: body, a smooth shoulder and a narrow neck with a cap lip."""
    dims = {
        "body_radius": rng.uniform(0.025, 0.04),
        "body_height": rng.uniform(0.08, 0.16),
        "shoulder_height": rng.uniform(0.02, 0.05),
        "neck_radius": rng.uniform(0.011, 0.016),
        "neck_height": rng.uniform(0.02, 0.05),
    }
    rb, hb = dims["body_radius"], dims["body_height"]
    hs, rn, hn = dims["shoulder_height"], dims["neck_radius"], dims["neck_height"]
    s = np.linspace(0.0, 1.0, 14)[1:-1]
    shoulder = np.column_stack([rn + (rb - rn) * (1 + np.cos(np.pi * s)) / 2, hb + hs * s])
    lip = rn + 0.0015
    top = hb + hs + hn
    outer = np.vstack([
        _rounded_corner(rb - 0.004, 0.004, 0.004, -np.pi / 2),
        [[rb, hb]],
        shoulder,
        [[rn, hb + hs], [rn, top - 0.012], [lip, top - 0.012], [lip, top]],
    ])
    return _revolve(_solid_profile(outer)), dims


def _mug(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Mug: thin-walled cup (3-5 mm) with a torus handle, unioned watertight."""
    dims = {
        "radius": rng.uniform(0.035, 0.045),
        "height": rng.uniform(0.08, 0.11),
        "wall": rng.uniform(0.003, 0.005),
        "handle_tube_radius": rng.uniform(0.005, 0.007),
    }
    radius, height, wall, c = dims["radius"], dims["height"], dims["wall"], dims["handle_tube_radius"]
    dims["handle_radius"] = rng.uniform(0.02, min(0.03, 0.4 * height - c))
    outline, cavity = _vessel(np.array([[radius, 0.0], [radius, height]]), wall)
    ring = mf.CrossSection.circle(c, 16).translate((dims["handle_radius"], 0.0))
    handle = mf.Manifold.revolve(ring, 48).rotate((90.0, 0.0, 0.0)).translate((radius, 0.0, height / 2))
    # Turn the cup half a segment so its seam does not graze the handle's plane.
    turn = (0.0, 0.0, 180.0 / _SEGMENTS)
    body = mf.Manifold.revolve(outline, _SEGMENTS).rotate(turn) + handle
    return body - mf.Manifold.revolve(cavity, _SEGMENTS).rotate(turn), dims


def _bowl(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Bowl: flat foot and an elliptic thin wall (3-5 mm) rising to a vertical rim."""
    dims = {
        "rim_radius": rng.uniform(0.06, 0.1),
        "height": rng.uniform(0.04, 0.07),
        "base_fraction": rng.uniform(0.3, 0.5),
        "wall": rng.uniform(0.003, 0.005),
    }
    radius, height = dims["rim_radius"], dims["height"]
    base = dims["base_fraction"] * radius
    s = np.linspace(0.0, np.pi / 2, 12)
    outer = np.column_stack([base + (radius - base) * np.sin(s), height * (1 - np.cos(s))])
    return _shell(outer, dims["wall"]), dims


def _plate(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Plate: wide flat base and a shallow flared rim, 3-6 mm thick."""
    dims = {
        "rim_radius": rng.uniform(0.08, 0.12),
        "height": rng.uniform(0.015, 0.03),
        "base_fraction": rng.uniform(0.55, 0.7),
        "thickness": rng.uniform(0.003, 0.006),
    }
    radius, height = dims["rim_radius"], dims["height"]
    base = dims["base_fraction"] * radius
    t = np.linspace(0.0, 1.0, 10)
    outer = np.column_stack([base + (radius - base) * t, height * t**2])
    return _shell(outer, dims["thickness"]), dims


def _blob(rng: np.random.Generator, semi_axes: np.ndarray, amplitude: float,
          frequency: tuple[float, float], waves: int) -> trimesh.Trimesh:
    """Ellipsoid icosphere whose radius is modulated by random plane waves."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    unit = sphere.vertices
    directions = rng.normal(size=(waves, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    freq = rng.uniform(*frequency, size=waves)
    phase = rng.uniform(0.0, 2 * np.pi, size=waves)
    amp = rng.uniform(0.3, 1.0, size=waves) * amplitude / waves
    radial = 1.0 + np.sin((unit @ directions.T) * freq + phase) @ amp
    return trimesh.Trimesh(unit * radial[:, None] * semi_axes, sphere.faces)


def _fruit(rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Fruit: smooth ellipsoid blob with low-frequency radial noise, 4-5.5 cm thin axis."""
    a = rng.uniform(0.022, 0.027)
    dims = {"semi_axis_x": a, "semi_axis_y": rng.uniform(a, 0.045), "semi_axis_z": rng.uniform(a, 0.05)}
    semi = np.array([dims["semi_axis_x"], dims["semi_axis_y"], dims["semi_axis_z"]])
    return _blob(rng, semi, amplitude=0.08, frequency=(1.0, 2.5), waves=4), dims


def _rock(rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Rock: flattened blob with stronger, higher-frequency radial noise."""
    a = rng.uniform(0.016, 0.022)
    dims = {"kind": "rock", "semi_axis_x": a, "semi_axis_y": rng.uniform(0.035, 0.05),
            "semi_axis_z": rng.uniform(0.035, 0.06)}
    semi = np.array([dims["semi_axis_x"], dims["semi_axis_y"], dims["semi_axis_z"]])
    return _blob(rng, semi, amplitude=0.35, frequency=(2.0, 4.5), waves=6), dims


def _random_primitive(rng: np.random.Generator) -> mf.Manifold:
    """A box, cylinder or sphere at most 5 cm across, randomly rotated."""
    kind = rng.integers(3)
    if kind == 0:
        solid = _rounded_box(rng.uniform(0.02, 0.05, size=3), rng.uniform(0.002, 0.004))
    elif kind == 1:
        height = rng.uniform(0.03, 0.05)
        solid = _rounded_cylinder(rng.uniform(0.01, 0.022), height, 0.002).translate((0.0, 0.0, -height / 2))
    else:
        solid = mf.Manifold.sphere(rng.uniform(0.012, 0.025), 40)
    return solid.rotate(tuple(rng.uniform(-180.0, 180.0, size=3)))


def _compound(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Union of 2-3 random primitives (toy-like), each within 5 cm.

    Each new part is centred on a random surface vertex of the union so far,
    so the parts always overlap and stick out into an irregular shape. The
    union is shrunk if needed so its thinnest side fits the gripper.
    """
    count = int(rng.integers(2, 4))
    union = _random_primitive(rng)
    for _ in range(count - 1):
        vertices = np.asarray(union.to_mesh().vert_properties)[:, :3]
        anchor = vertices[rng.integers(len(vertices))]
        union = union + _random_primitive(rng).translate(tuple(anchor))
    lo, hi = np.reshape(union.bounding_box(), (2, 3))
    union = union.scale((min(1.0, _GRIP_WIDTH / (hi - lo).min()),) * 3)
    return union, {"kind": "compound", "parts": float(count)}


def _irregular(rng: np.random.Generator) -> tuple[mf.Manifold | trimesh.Trimesh, Dims]:
    """Irregular object: a union of primitives or a noisy rock, chosen at random."""
    return _compound(rng) if rng.random() < 0.5 else _rock(rng)


_GENERATORS: dict[str, Callable[[np.random.Generator], tuple[mf.Manifold | trimesh.Trimesh, Dims]]] = {
    "box": _box, "cylinder": _cylinder, "bottle": _bottle, "mug": _mug,
    "bowl": _bowl, "plate": _plate, "fruit": _fruit, "irregular": _irregular,
}


def make_shape(family: str, rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Sample one object of ``family``: a watertight mesh centred on its COM, and its dimensions."""
    if family not in _GENERATORS:
        raise ObjectError(f"unknown shape family {family!r}; expected one of {', '.join(FAMILIES)}")
    solid, dims = _GENERATORS[family](rng)
    mesh = solid if isinstance(solid, trimesh.Trimesh) else _to_trimesh(solid)
    mesh.apply_translation(-mesh.center_mass)
    return mesh, {k: (v if isinstance(v, str) else float(v)) for k, v in dims.items()}
