"""Procedural household-like object shapes with randomised dimensions.

Every generator draws its dimensions from a ``numpy.random.Generator``. The
sizes suit a parallel gripper whose fingers open 10 mm beyond each side of an
85 mm stroke: in each common resting pose every object offers a grasp at most
GRASP_WIDTH (65 mm) wide that closes horizontally (s4g_drake.world.objects.fit),
except the RIM_FAMILIES, which are graspable only at their rim and so stay a
minority of the library. Families whose outline is random are scaled down
where needed, until the widest of their common poses' grasps is HAND_FIT.
Solids of revolution and booleans go through manifold3d so the result stays
watertight.

``scan`` objects imitate a real scan: their surface has holes, while the
watertight solid they were cut from gives the mass properties and the
convex pieces. HELD_OUT_FAMILIES are kept out of training, to measure how the
grasping stack does on kinds of objects it has not seen.
"""

from collections.abc import Callable
from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import trimesh

from s4g_drake.world.objects.fit import pose_grasp_widths
from s4g_drake.world.objects.model import ObjectError

Dims = dict[str, float | str]

FAMILIES: tuple[str, ...] = (
    "box", "cylinder", "bottle", "mug", "bowl", "plate", "fruit", "irregular",
    "tool", "toy", "pitcher", "flat", "blob", "scan",
)
HELD_OUT_FAMILIES: tuple[str, ...] = ("pitcher", "toy", "scan")
RIM_FAMILIES: tuple[str, ...] = ("bowl", "plate")  # graspable only at the rim, and not upside down
OPEN_FAMILIES: tuple[str, ...] = ("scan",)  # surfaces with holes

# Bulk densities (kg/m^3) that give household masses for each family's mesh:
# boxes are packaged goods, cans and bottles are filled with liquid and meshed
# solid, mugs/bowls/plates are ceramic shells, pitchers plastic shells, fruit
# is slightly below water, irregular objects are hardwood or dense plastic,
# tools wood and metal, toys solid vinyl, scanned objects hollow plastic meshed
# solid, flat items (books, remotes, phones) and blobs (soft rubbery shapes) in between.
FAMILY_DENSITY: dict[str, float] = {
    "box": 300.0,
    "cylinder": 1000.0,
    "bottle": 800.0,
    "mug": 2300.0,
    "bowl": 2300.0,
    "plate": 2300.0,
    "fruit": 950.0,
    "irregular": 700.0,
    "tool": 900.0,
    "toy": 1000.0,
    "pitcher": 1200.0,
    "flat": 700.0,
    "blob": 900.0,
    "scan": 500.0,
}

HAND_FIT = 0.06  # m: widest grasp a random outline is scaled to, 5 mm inside GRASP_WIDTH
_SEGMENTS = 64


@dataclass(frozen=True, eq=False)
class Shape:
    """One sampled object (metres, centre of mass at the origin).

    ``surface`` is what is seen and labelled; ``solid`` is watertight and gives
    the mass properties and the convex pieces. They are the same mesh except
    for OPEN_FAMILIES, whose surface is the solid with holes cut in it.
    ``parts`` are convex solids whose union is ``solid``, where the shape was
    built from them (its collision pieces then), else empty.
    """

    surface: trimesh.Trimesh
    solid: trimesh.Trimesh
    dims: Dims
    parts: tuple[trimesh.Trimesh, ...] = ()

    def scaled(self, factor: float) -> "Shape":
        """This shape scaled uniformly about its centre of mass (``dims`` unchanged)."""
        solid = self.solid.copy().apply_scale(factor)
        surface = solid if self.surface is self.solid else self.surface.copy().apply_scale(factor)
        return Shape(surface, solid, self.dims, tuple(p.copy().apply_scale(factor) for p in self.parts))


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


def _rounded_box(size: np.ndarray, radius: float) -> mf.Manifold:
    """Centred box of extents ``size`` whose edges are rounded with ``radius``."""
    half = size / 2 - radius
    corners = np.stack(np.meshgrid(*[[-h, h] for h in half], indexing="ij"), -1).reshape(-1, 3)
    sphere = mf.Manifold.sphere(radius, 40)
    return mf.Manifold.batch_hull([sphere.translate(tuple(c)) for c in corners])


def _rounded_cylinder(radius: float, height: float, rim: float) -> mf.Manifold:
    """Cylinder standing on z = 0 whose two rims are rounded with radius ``rim``."""
    outer = np.vstack([
        _rounded_corner(radius - rim, rim, rim, -np.pi / 2),
        _rounded_corner(radius - rim, height - rim, rim, 0.0),
    ])
    return _revolve(_solid_profile(outer))



def _ellipsoid(semi_axes: np.ndarray, segments: int = 32) -> mf.Manifold:
    """Ellipsoid centred on the origin with the given semi-axes."""
    return mf.Manifold.sphere(1.0, segments).scale(tuple(semi_axes))


def _capsule(start: np.ndarray, end: np.ndarray, radius: float) -> mf.Manifold:
    """Segment from ``start`` to ``end`` swept by a sphere of ``radius``."""
    sphere = mf.Manifold.sphere(radius, 24)
    return mf.Manifold.batch_hull([sphere.translate(tuple(start)), sphere.translate(tuple(end))])


def _slab(size: np.ndarray, corner: float, rim: float) -> mf.Manifold:
    """Centred slab of extents ``size`` (thickness along z): vertical edges of radius
    ``corner``, top and bottom edges rounded with ``rim``."""
    post = _rounded_cylinder(corner, size[2], rim).translate((0.0, 0.0, -size[2] / 2))
    half = size[:2] / 2 - corner
    return mf.Manifold.batch_hull([post.translate((x, y, 0.0)) for x in (-half[0], half[0])
                                   for y in (-half[1], half[1])])


def _box(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Packaged-goods box: depth 25-60 mm, width up to 65 mm, height 80-180 mm."""
    depth = rng.uniform(0.025, 0.06)
    width = rng.uniform(max(depth, 0.04), 0.065)
    dims = {"width": width, "depth": depth, "height": rng.uniform(0.08, 0.18),
            "edge_radius": rng.uniform(0.002, 0.005)}
    size = np.array([dims["width"], dims["depth"], dims["height"]])
    return _rounded_box(size, dims["edge_radius"]), dims


def _cylinder(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Can: a cylinder 40-65 mm across and 50-150 mm tall with rounded rims."""
    dims = {"radius": rng.uniform(0.02, 0.0325), "height": rng.uniform(0.05, 0.15),
            "rim_radius": rng.uniform(0.002, 0.004)}
    return _rounded_cylinder(dims["radius"], dims["height"], dims["rim_radius"]), dims


def _bottle(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Bottle: a body 44-64 mm across, a smooth shoulder and a narrow neck with a cap lip."""
    dims = {
        "body_radius": rng.uniform(0.022, 0.032),
        "body_height": rng.uniform(0.08, 0.15),
        "shoulder_height": rng.uniform(0.02, 0.045),
        "neck_radius": rng.uniform(0.011, 0.015),
        "neck_height": rng.uniform(0.02, 0.04),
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


def _torus_handle(radius: float, tube: float, x: float, z: float) -> mf.Manifold:
    """Ring of ``radius`` and tube ``tube`` in the xz plane, centred at (x, 0, z)."""
    ring = mf.CrossSection.circle(tube, 16).translate((radius, 0.0))
    return mf.Manifold.revolve(ring, 48).rotate((90.0, 0.0, 0.0)).translate((x, 0.0, z))


def _mug(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Mug: thin-walled cup (3-5 mm) 54-60 mm across with a torus handle, unioned watertight."""
    dims = {
        "radius": rng.uniform(0.027, 0.03),
        "height": rng.uniform(0.075, 0.10),
        "wall": rng.uniform(0.003, 0.005),
        "handle_tube_radius": rng.uniform(0.005, 0.007),
    }
    radius, height, wall, c = dims["radius"], dims["height"], dims["wall"], dims["handle_tube_radius"]
    dims["handle_radius"] = rng.uniform(0.018, min(0.026, 0.4 * height - c))
    outline, cavity = _vessel(np.array([[radius, 0.0], [radius, height]]), wall)
    handle = _torus_handle(dims["handle_radius"], c, radius, height / 2)
    # Turn the cup half a segment so its seam does not graze the handle's plane.
    turn = (0.0, 0.0, 180.0 / _SEGMENTS)
    body = mf.Manifold.revolve(outline, _SEGMENTS).rotate(turn) + handle
    return body - mf.Manifold.revolve(cavity, _SEGMENTS).rotate(turn), dims


def _pitcher(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Pitcher: thin-walled (3-4 mm) vessel 100-150 mm tall narrowing from a base 52-62 mm
    across, a D handle on one side and a spout pulled out of the rim on the other."""
    dims = {
        "base_radius": rng.uniform(0.026, 0.031),
        "height": rng.uniform(0.10, 0.15),
        "wall": rng.uniform(0.003, 0.004),
        "handle_tube_radius": rng.uniform(0.005, 0.007),
        "spout": rng.uniform(0.012, 0.02),
    }
    rb, h, wall, c, spout = (dims[k] for k in ("base_radius", "height", "wall", "handle_tube_radius", "spout"))
    dims["rim_radius"] = rng.uniform(0.8, 0.95) * rb
    z = h * (1 - (1 - np.linspace(0.0, 1.0, 12)) ** 2)  # denser towards the rim, where the spout bends the wall
    taper = np.clip(z / (h - 2.0 * wall), 0.0, 1.0) ** 1.5  # the top 2 walls rise vertically
    outer = np.column_stack([rb + (dims["rim_radius"] - rb) * taper, z])
    outline, cavity = _vessel(outer, wall)
    pull = _spout_warp(h, dims["rim_radius"], spout)
    turn = (0.0, 0.0, 180.0 / _SEGMENTS)  # keep the revolved seams off the handle's plane
    body, hollow = (mf.Manifold.revolve(x, _SEGMENTS).rotate(turn).warp_batch(pull) for x in (outline, cavity))
    dims["handle_radius"] = rng.uniform(0.022, min(0.03, 0.3 * h))
    handle = _torus_handle(dims["handle_radius"], c, -rb + (rb - dims["rim_radius"]) * 0.5, 0.55 * h)
    return body + handle - hollow, dims


def _spout_warp(height: float, rim_radius: float, size: float) -> Callable[[np.ndarray], np.ndarray]:
    """Vertex warp pulling a vessel's rim out along +x and up into a spout ``size`` long.

    The pull fades below the top ``2 size`` of the wall, away from the +x side
    and towards the axis, so the vessel's base and far side stay as they are.
    """
    def pull(points: np.ndarray) -> np.ndarray:
        x, y, z = points.T
        rise = np.clip((z - (height - 2.0 * size)) / (2.0 * size), 0.0, 1.0) ** 2
        side = np.exp(-(y / (0.45 * rim_radius)) ** 2) * np.clip(x / rim_radius, 0.0, 1.0) ** 2
        amount = size * rise * side
        outward = amount / np.maximum(np.hypot(x, y), 1e-9)
        return np.column_stack([x * (1.0 + outward), y * (1.0 + outward), z + 0.4 * amount])
    return pull


def _bowl(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Bowl 100-150 mm across: flat foot and an elliptic thin wall (3-5 mm) rising to a vertical rim."""
    dims = {
        "rim_radius": rng.uniform(0.05, 0.075),
        "height": rng.uniform(0.035, 0.06),
        "base_fraction": rng.uniform(0.35, 0.5),
        "wall": rng.uniform(0.003, 0.005),
    }
    radius, height = dims["rim_radius"], dims["height"]
    base = dims["base_fraction"] * radius
    s = np.linspace(0.0, np.pi / 2, 12)
    outer = np.column_stack([base + (radius - base) * np.sin(s), height * (1 - np.cos(s))])
    return _shell(outer, dims["wall"]), dims


def _plate(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Plate 140-180 mm across: wide flat base and a shallow flared rim, 3-6 mm thick."""
    dims = {
        "rim_radius": rng.uniform(0.07, 0.09),
        "height": rng.uniform(0.015, 0.025),
        "base_fraction": rng.uniform(0.55, 0.7),
        "thickness": rng.uniform(0.003, 0.006),
    }
    radius, height = dims["rim_radius"], dims["height"]
    base = dims["base_fraction"] * radius
    t = np.linspace(0.0, 1.0, 10)
    outer = np.column_stack([base + (radius - base) * t, height * t**2])
    return _shell(outer, dims["thickness"]), dims


def _plane_waves(rng: np.random.Generator, unit: np.ndarray, amplitude: float,
                 frequency: tuple[float, float], waves: int) -> np.ndarray:
    """Radial factor 1 + a sum of random plane waves over unit directions ``unit`` (N, 3)."""
    directions = rng.normal(size=(waves, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    freq = rng.uniform(*frequency, size=waves)
    phase = rng.uniform(0.0, 2 * np.pi, size=waves)
    amp = rng.uniform(0.3, 1.0, size=waves) * amplitude / waves
    return 1.0 + np.sin((unit @ directions.T) * freq + phase) @ amp


def _wavy_ellipsoid(rng: np.random.Generator, semi_axes: np.ndarray, amplitude: float,
                    frequency: tuple[float, float], waves: int) -> trimesh.Trimesh:
    """Ellipsoid icosphere whose radius is modulated by random plane waves."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    radial = _plane_waves(rng, sphere.vertices, amplitude, frequency, waves)
    return trimesh.Trimesh(sphere.vertices * radial[:, None] * semi_axes, sphere.faces)


def _fruit(rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Fruit: smooth ellipsoid blob with low-frequency radial noise; resting flat it is
    at most 60 mm (before noise) across its middle axis."""
    a = rng.uniform(0.02, 0.028)
    b = rng.uniform(a, 0.03)
    dims = {"semi_axis_x": a, "semi_axis_y": b, "semi_axis_z": rng.uniform(b, 0.045)}
    semi = np.array([dims["semi_axis_x"], dims["semi_axis_y"], dims["semi_axis_z"]])
    return _wavy_ellipsoid(rng, semi, amplitude=0.08, frequency=(1.0, 2.5), waves=4), dims


def _rock(rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Rock: flattened blob with stronger, higher-frequency radial noise."""
    a = rng.uniform(0.016, 0.022)
    dims = {"kind": "rock", "semi_axis_x": a, "semi_axis_y": rng.uniform(0.025, 0.035),
            "semi_axis_z": rng.uniform(0.035, 0.06)}
    semi = np.array([dims["semi_axis_x"], dims["semi_axis_y"], dims["semi_axis_z"]])
    return _wavy_ellipsoid(rng, semi, amplitude=0.35, frequency=(2.0, 4.5), waves=6), dims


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


def _compound(rng: np.random.Generator) -> tuple[list[mf.Manifold], Dims]:
    """2-3 random primitives (toy-like), each within 5 cm.

    Each new part is centred on a random surface vertex of the union so far,
    so the parts always overlap and stick out into an irregular shape.
    """
    count = int(rng.integers(2, 4))
    parts = [_random_primitive(rng)]
    for _ in range(count - 1):
        vertices = np.asarray(mf.Manifold.batch_boolean(parts, mf.OpType.Add).to_mesh().vert_properties)[:, :3]
        anchor = vertices[rng.integers(len(vertices))]
        parts.append(_random_primitive(rng).translate(tuple(anchor)))
    return parts, {"kind": "compound", "parts": float(count)}


def _irregular(rng: np.random.Generator) -> tuple[list[mf.Manifold] | trimesh.Trimesh, Dims]:
    """Irregular object: a union of primitives or a noisy rock, chosen at random."""
    return _compound(rng) if rng.random() < 0.5 else _rock(rng)


def _tool(rng: np.random.Generator) -> tuple[list[mf.Manifold], Dims]:
    """Hand tool: a round handle 18-28 mm thick and 90-130 mm long, with a spatula blade,
    a brush head with bristles or a hammer head at one end."""
    kind = ("spatula", "brush", "hammer")[int(rng.integers(3))]
    dims = {"kind": kind, "handle_radius": rng.uniform(0.009, 0.014), "handle_length": rng.uniform(0.09, 0.13)}
    length, radius = dims["handle_length"], dims["handle_radius"]
    handle = _capsule(np.zeros(3), np.array([length, 0.0, 0.0]), radius)
    if kind == "spatula":
        size = np.array([rng.uniform(0.05, 0.08), rng.uniform(0.04, 0.06), rng.uniform(0.003, 0.005)])
        head = [_rounded_box(size, 0.0012).translate((length + size[0] / 2 - radius, 0.0, 0.0))]
    elif kind == "brush":
        size = np.array([rng.uniform(0.05, 0.07), rng.uniform(0.03, 0.045), rng.uniform(0.018, 0.025)])
        bristles = np.array([size[0] - 0.008, size[1] - 0.008, rng.uniform(0.012, 0.02)])
        centre = length + size[0] / 2 - radius
        head = [_rounded_box(size, 0.004).translate((centre, 0.0, 0.0)),
                _rounded_box(bristles, 0.002).translate((centre, 0.0, -(size[2] + bristles[2]) / 2 + 0.002))]
    else:
        head_radius, head_length = rng.uniform(0.012, 0.017), rng.uniform(0.06, 0.085)
        size = np.array([2 * head_radius, head_length, 2 * head_radius])
        head = [_rounded_cylinder(head_radius, head_length, 0.002).translate((0.0, 0.0, -head_length / 2))
                .rotate((90.0, 0.0, 0.0)).translate((length + head_radius - radius, 0.0, 0.0))]
    dims.update(head_x=size[0], head_y=size[1], head_z=size[2])
    return [handle, *head], dims


def _toy(rng: np.random.Generator) -> tuple[list[mf.Manifold], Dims]:
    """Toy figure: an ellipsoid body, a head and 3-5 capsule limbs sticking out at random."""
    body = np.array([rng.uniform(0.016, 0.024), rng.uniform(0.014, 0.02), rng.uniform(0.02, 0.03)])
    head = rng.uniform(0.011, 0.016)
    limbs = int(rng.integers(3, 6))
    parts = [_ellipsoid(body), mf.Manifold.sphere(head, 32).translate((0.0, 0.0, body[2] + 0.6 * head))]
    for _ in range(limbs):
        direction = rng.normal(size=3) * [1.0, 1.0, 0.6]
        direction /= np.linalg.norm(direction)
        start = 0.7 * direction / np.linalg.norm(direction / body)  # inside the body's surface
        end = start + rng.uniform(0.02, 0.04) * direction
        parts.append(_capsule(start, end, rng.uniform(0.005, 0.009)))
    return parts, {
        "body_x": body[0], "body_y": body[1], "body_z": body[2], "head_radius": head, "limbs": float(limbs)}


def _flat(rng: np.random.Generator) -> tuple[mf.Manifold, Dims]:
    """Flat item 15-30 mm thick and at most 65 mm wide: a book, a remote or a phone-like slab."""
    kind = ("book", "remote", "phone")[int(rng.integers(3))]
    if kind == "book":
        size = [rng.uniform(0.045, 0.065), rng.uniform(0.10, 0.17), rng.uniform(0.015, 0.03)]
        corner = rim = rng.uniform(0.001, 0.002)
    elif kind == "remote":
        size = [rng.uniform(0.035, 0.05), rng.uniform(0.13, 0.19), rng.uniform(0.015, 0.025)]
        corner, rim = 0.4 * size[0], rng.uniform(0.004, 0.006)
    else:
        size = [rng.uniform(0.055, 0.065), rng.uniform(0.11, 0.15), rng.uniform(0.015, 0.02)]
        corner, rim = rng.uniform(0.008, 0.012), rng.uniform(0.003, 0.005)
    dims = {"kind": kind, "width": size[0], "length": size[1], "thickness": size[2],
            "corner_radius": corner, "rim_radius": rim}
    return _slab(np.array(size), corner, rim), dims


def _blob(rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Blob: a smooth organic concave shape, an elongated ellipsoid pinched at its middle and bent
    about its thin axis by random amounts, from peanut- to kidney-bean-like."""
    dims = {"semi_axis_x": rng.uniform(0.02, 0.028), "semi_axis_y": rng.uniform(0.016, 0.024),
            "semi_axis_z": rng.uniform(0.035, 0.06), "waist": rng.uniform(0.0, 0.4)}
    dims["bend_radius"] = dims["semi_axis_z"] * rng.uniform(1.0, 2.2)  # > semi_axis_x: the inner side never folds
    sphere = trimesh.creation.icosphere(subdivisions=3)
    unit = sphere.vertices
    pinch = 1.0 - dims["waist"] * np.exp(-(unit[:, 2] / 0.4) ** 2)
    radial = _plane_waves(rng, unit, amplitude=0.05, frequency=(1.0, 2.5), waves=3)
    semi = np.array([dims["semi_axis_x"], dims["semi_axis_y"], dims["semi_axis_z"]])
    x, y, z = (unit * semi * np.column_stack([pinch, pinch, np.ones(len(unit))]) * radial[:, None]).T
    bend = dims["bend_radius"]
    theta = z / bend
    vertices = np.column_stack([(bend + x) * np.cos(theta) - bend, y, (bend + x) * np.sin(theta)])
    return trimesh.Trimesh(vertices, sphere.faces), dims


def _scan(rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """Scanned organic object: a dense ellipsoid with random lumps and dents (gaussian bumps).

    Its holes are cut afterwards (:func:`_punch_holes`); this is the watertight solid.
    """
    semi = np.sort(rng.uniform([0.02, 0.025, 0.035], [0.028, 0.032, 0.06]))
    bumps = int(rng.integers(4, 8))
    sphere = trimesh.creation.icosphere(subdivisions=4)
    unit = sphere.vertices
    centres = rng.normal(size=(bumps, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    heights = rng.uniform(-0.2, 0.25, size=bumps)
    widths = rng.uniform(0.3, 0.6, size=bumps)
    radial = 1.0 + np.exp(-(1.0 - unit @ centres.T) / widths**2) @ heights
    mesh = trimesh.Trimesh(unit * np.maximum(radial, 0.5)[:, None] * semi, sphere.faces)
    return mesh, {"semi_axis_x": semi[0], "semi_axis_y": semi[1], "semi_axis_z": semi[2], "bumps": float(bumps)}


def _punch_holes(mesh: trimesh.Trimesh, rng: np.random.Generator) -> tuple[trimesh.Trimesh, Dims]:
    """The mesh with 3-6 holes 8-16 mm across, where a scanner saw nothing: faces near random vertices dropped."""
    count = int(rng.integers(3, 7))
    centres = mesh.vertices[rng.choice(len(mesh.vertices), count, replace=False)]
    radii = rng.uniform(0.004, 0.008, size=count)
    near = (np.linalg.norm(mesh.vertices[:, None] - centres[None], axis=2) < radii).any(axis=1)
    open_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[~near[mesh.faces].any(axis=1)])
    open_mesh.remove_unreferenced_vertices()
    return open_mesh, {"holes": float(count)}


_Solid = mf.Manifold | trimesh.Trimesh | list[mf.Manifold]  # a list: convex parts to unite
_GENERATORS: dict[str, Callable[[np.random.Generator], tuple[_Solid, Dims]]] = {
    "box": _box, "cylinder": _cylinder, "bottle": _bottle, "mug": _mug,
    "bowl": _bowl, "plate": _plate, "fruit": _fruit, "irregular": _irregular,
    "tool": _tool, "toy": _toy, "pitcher": _pitcher, "flat": _flat, "blob": _blob, "scan": _scan,
}
_FITTED = ("irregular", "toy", "blob", "scan")  # random outlines, scaled down to HAND_FIT


def _fit_scale(mesh: trimesh.Trimesh) -> float:
    """Uniform scale (at most 1) that brings the widest grasp over the common resting poses to HAND_FIT."""
    _, widths = pose_grasp_widths(mesh)
    if not np.all(np.isfinite(widths)):
        raise ObjectError("a sampled shape offers no grasp in one of its common resting poses")
    return min(1.0, HAND_FIT / float(widths.max()))


def make_shape(family: str, rng: np.random.Generator) -> Shape:
    """Sample one object of ``family``: its surface, its watertight solid, its dimensions and any convex parts."""
    if family not in _GENERATORS:
        raise ObjectError(f"unknown shape family {family!r}; expected one of {', '.join(FAMILIES)}")
    made, dims = _GENERATORS[family](rng)
    parts = []
    if isinstance(made, list):
        parts, made = [_to_trimesh(p) for p in made], mf.Manifold.batch_boolean(made, mf.OpType.Add)
    solid = made if isinstance(made, trimesh.Trimesh) else _to_trimesh(made)
    place = trimesh.transformations.translation_matrix(-solid.center_mass)
    if family in _FITTED:
        dims["fit_scale"] = _fit_scale(solid.copy().apply_transform(place))
        place = trimesh.transformations.scale_matrix(dims["fit_scale"]) @ place
    for mesh in (solid, *parts):
        mesh.apply_transform(place)
    surface = solid
    if family in OPEN_FAMILIES:
        surface, holes = _punch_holes(solid, rng)
        dims.update(holes)
    return Shape(surface, solid, {k: (v if isinstance(v, str) else float(v)) for k, v in dims.items()}, tuple(parts))
