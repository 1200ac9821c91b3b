"""Merging convex pieces: convex shapes are one piece, cavities stay open, the cap and the volume budget
hold, the loader reports the counts, and a merged object settles where its raw pieces do."""

import dataclasses
import warnings

import manifold3d as mf
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects import (
    ObjectError, ObjectPiecesWarning, decompose, load_object_folder, make_shape, merge_pieces,
)
from s4g_drake.world.objects.decomposition import DEFAULT_MAX_PIECES, DEFAULT_VOLUME_BUDGET
from s4g_drake.world.scenes import synthesize_scene

U_CAVITY = [0.0, 0.0, 0.05]  # between the U's arms, above its base
BAD_SETTINGS = [(0, 0.05), (-1, 0.05), (2.5, 0.05), (True, 0.05), (16, 0.0), (16, 1.0), (16, -0.1), (16, float("nan"))]


def _u_parts() -> list[mf.Manifold]:
    """A U 10 cm wide and 8 cm tall, 2 cm thick: its base and the two arms standing on it."""
    boxes = [((0.10, 0.04, 0.02), (0.0, 0.0, 0.01)), ((0.02, 0.04, 0.06), (-0.04, 0.0, 0.05)),
             ((0.02, 0.04, 0.06), (0.04, 0.0, 0.05))]
    return [mf.Manifold.cube(size, center=True).translate(centre) for size, centre in boxes]


def _mesh(solid: mf.Manifold) -> trimesh.Trimesh:
    """A manifold as a trimesh mesh."""
    out = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))


def _u() -> trimesh.Trimesh:
    """The U as one watertight mesh: a block with the cavity cut out."""
    block = mf.Manifold.cube((0.10, 0.04, 0.08), center=True).translate((0.0, 0.0, 0.04))
    return _mesh(block - mf.Manifold.cube((0.06, 0.05, 0.06), center=True).translate((0.0, 0.0, 0.05)))


def _scanned_can() -> trimesh.Trimesh:
    """A can with 0.4 mm of scan noise along its normals: no longer convex, its hull 3 % larger than it."""
    can = trimesh.creation.cylinder(radius=0.033, height=0.1, sections=48).subdivide()
    can.vertices += can.vertex_normals * np.random.default_rng(0).normal(0.0, 0.0004, (len(can.vertices), 1))
    return can


def _wedges(can: trimesh.Trimesh, sections: int, parts: int) -> list[np.ndarray]:
    """The points of a ``sections``-sided can cut along its axis into ``parts`` equal wedges."""
    radius = np.hypot(can.vertices[:, 0], can.vertices[:, 1])
    axis, rim = can.vertices[radius < 1e-9], can.vertices[radius >= 1e-9]
    index = np.round(np.arctan2(rim[:, 1], rim[:, 0]) / (2 * np.pi / sections)).astype(int) % sections
    per = sections // parts
    return [np.vstack([axis, rim[(index - k * per) % sections <= per]]) for k in range(parts)]


def _inside(piece: trimesh.Trimesh, points) -> np.ndarray:
    """Which of the points lie inside a piece."""
    return piece.contains(np.atleast_2d(points))


def test_convex_meshes_and_a_scanned_can_are_one_piece(tmp_path):
    meshes = {"can": trimesh.creation.cylinder(radius=0.033, height=0.1, sections=64),
              "box": trimesh.creation.box((0.05, 0.06, 0.1)), "scanned": _scanned_can()}
    for name, mesh in meshes.items():
        result = decompose(mesh, tmp_path, key=name)
        assert (len(result.pieces), result.decomposed) == (1, 1), name
        assert 0.0 <= result.volume_error <= DEFAULT_VOLUME_BUDGET, name
    assert decompose(meshes["scanned"], tmp_path, key="scanned").volume_error == pytest.approx(0.03, abs=0.01)


def test_a_can_or_a_box_cut_into_pieces_merges_back_into_one():
    can = trimesh.creation.cylinder(radius=0.033, height=0.1, sections=48)
    kept, error = merge_pieces(_wedges(can, 48, 8), can.volume)
    assert len(kept) == 1 and error == pytest.approx(0.0, abs=1e-9)
    assert trimesh.convex.convex_hull(kept[0]).volume == pytest.approx(can.volume, rel=1e-9)
    edges = np.linspace(0.0, 0.2, 5)
    slabs = [np.array([[x, y, z] for x in (a, b) for y in (0.0, 0.05) for z in (0.0, 0.03)])
             for a, b in zip(edges[:-1], edges[1:])]
    kept, error = merge_pieces(slabs, 0.2 * 0.05 * 0.03)
    assert len(kept) == 1 and error == pytest.approx(0.0, abs=1e-9)


def test_a_u_keeps_its_arms_apart_and_its_cavity_open(tmp_path):
    mesh = _u()
    result = decompose(mesh, tmp_path)
    pieces = [trimesh.load(p, force="mesh") for p in result.pieces]
    assert 2 <= len(pieces) <= DEFAULT_MAX_PIECES
    assert not any(_inside(p, U_CAVITY)[0] for p in pieces)
    assert result.volume_error <= DEFAULT_VOLUME_BUDGET
    kept, error = merge_pieces([_mesh(p).vertices for p in _u_parts()], mesh.volume)
    assert len(kept) == 3 and error == 0.0


def test_the_cap_holds_even_past_the_budget():
    mesh = _u()
    parts = [_mesh(p).vertices for p in _u_parts()]
    kept, error = merge_pieces(parts, mesh.volume, max_pieces=2)
    assert len(kept) == 2 and error > DEFAULT_VOLUME_BUDGET  # an arm merged with the base: a corner filled
    kept, error = merge_pieces(parts, mesh.volume, max_pieces=1)
    assert len(kept) == 1 and error == pytest.approx(mesh.convex_hull.volume / mesh.volume - 1)
    assert len(merge_pieces(parts, mesh.volume, volume_budget=0.99)[0]) == 1


@pytest.mark.parametrize("max_pieces, volume_budget", BAD_SETTINGS)
def test_bad_merge_settings_are_one_clear_error(max_pieces, volume_budget, tmp_path):
    message = r"expected a whole max_pieces >= 1 and 0 < volume_budget < 1"
    mesh = trimesh.creation.box((0.05, 0.05, 0.05))
    with pytest.raises(ObjectError, match=message):
        decompose(mesh, tmp_path, max_pieces=max_pieces, volume_budget=volume_budget)
    with pytest.raises(ObjectError, match=message):
        merge_pieces([mesh.vertices], mesh.volume, max_pieces=max_pieces, volume_budget=volume_budget)
    with pytest.raises(ObjectError, match=message):
        load_object_folder(tmp_path, max_pieces=max_pieces, volume_budget=volume_budget)
    assert not list(tmp_path.iterdir())


def _load_with_report(folder, cache):
    """The folder's models and the pieces report of the load."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models = load_object_folder(folder, cache_dir=cache)
    reports = [w.message for w in caught if issubclass(w.category, ObjectPiecesWarning)]
    assert len(reports) == 1
    return models, reports[0]


def test_the_loader_reports_each_objects_pieces_on_every_load(tmp_path):
    folder = tmp_path / "objects"
    folder.mkdir()
    trimesh.creation.box((0.05, 0.04, 0.1)).export(folder / "carton.stl")
    _u().export(folder / "u.obj")
    first, report = _load_with_report(folder, tmp_path / "cache")
    names = [name for name, _ in report.decompositions]
    carton, u = (d for _, d in report.decompositions)
    assert names == ["carton", "u"] and carton.pieces == first[0].collision_meshes and len(u.pieces) >= 2
    assert str(report).startswith("convex pieces per object (decomposed -> kept, volume added by merging): ")
    assert "carton 1 -> 1 (+0.0 %)" in str(report) and f"u {u.decomposed} -> {len(u.pieces)} (+" in str(report)
    again, cached = _load_with_report(folder, tmp_path / "cache")
    assert str(cached) == str(report) and [m.collision_meshes for m in again] == [m.collision_meshes for m in first]


def _axis_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Degrees between two poses' z axes (a can's axis; its spin about it is arbitrary)."""
    return float(np.degrees(np.arccos(np.clip(a[:3, 2] @ b[:3, 2], -1.0, 1.0))))


def test_a_merged_can_settles_where_its_raw_pieces_do(tmp_path):
    folder = tmp_path / "objects"
    folder.mkdir()
    _scanned_can().export(folder / "can.obj")
    merged, _ = _load_with_report(folder, tmp_path / "cache")
    coacd_pieces = decompose(merged[0].load_mesh(), tmp_path, merge=False).pieces
    raw = [dataclasses.replace(merged[0], collision_meshes=coacd_pieces)]
    assert len(merged[0].collision_meshes) == 1 < len(raw[0].collision_meshes)
    config = WorkcellConfig()
    for seed in (0, 1):  # it lands on an end, then on its side
        one, other = (synthesize_scene(models, 1, seed, config) for models in (merged, raw))
        assert one.report.settled and other.report.settled
        assert np.linalg.norm(one.poses[0, :3, 3] - other.poses[0, :3, 3]) < 0.003
        assert _axis_angle(one.poses[0], other.poses[0]) < 2.0


def _cavity(mesh: trimesh.Trimesh, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random points inside the hull but outside the mesh (the cavity), and the one farthest from the surface."""
    points = rng.uniform(*mesh.bounds, (20000, 3))
    hull = ConvexHull(mesh.vertices).equations
    points = points[np.all(points @ hull[:, :3].T + hull[:, 3] <= 0.0, axis=1)]
    cavity = points[~mesh.contains(points)]
    depth = trimesh.proximity.closest_point(mesh, cavity)[1]
    return cavity, cavity[np.argmax(depth)]


@pytest.mark.slow
@pytest.mark.parametrize("family", ["bowl", "mug"])
def test_a_bowl_and_a_mug_keep_their_cavities_open(family, tmp_path):
    mesh = make_shape(family, np.random.default_rng(0)).solid
    pieces = [trimesh.load(p, force="mesh") for p in decompose(mesh, tmp_path).pieces]
    assert 4 <= len(pieces) <= DEFAULT_MAX_PIECES
    cavity, deepest = _cavity(mesh, np.random.default_rng(0))
    assert not any(_inside(p, deepest)[0] for p in pieces)
    filled = np.any([_inside(p, cavity) for p in pieces], axis=0).mean()
    assert filled < 0.25, filled
