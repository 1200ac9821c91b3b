"""Tests for s4g_drake.world.objects: shapes, mass properties, SDF, decomposition cache, loader."""

import json
import warnings

import manifold3d as mf
import numpy as np
import pytest
import trimesh
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from s4g_drake.world.objects import (
    FAMILIES, ObjectError, ObjectModel, ObjectRepairWarning, decompose, default_library, inertial_properties,
    load_library, load_object_folder, make_shape,
)
from s4g_drake.world.objects import decomposition, library as library_module, loader
from s4g_drake.world.objects.model import write_obj
from s4g_drake.world.objects.shapes import OPEN_FAMILIES

THIN_WALLED = ("mug", "bowl", "plate")


@pytest.fixture(scope="module")
def library():
    """The shipped default library (models/objects)."""
    return default_library()


def _dims(model) -> dict:
    """Sampled dimensions stored next to a library object."""
    return json.loads((model.visual_mesh.parent / "object.json").read_text())["dims"]


def _hits(mesh: trimesh.Trimesh, origin, direction) -> np.ndarray:
    """Sorted distances along a ray to every surface crossing."""
    locations, _, _ = mesh.ray.intersects_location([origin], [direction], multiple_hits=True)
    return np.sort(np.linalg.norm(locations - np.asarray(origin), axis=1))


def _vessel_axis(mesh: trimesh.Trimesh, family: str, dims: dict) -> np.ndarray:
    """(x, y) of a vessel's axis; a mug's handle shifts its COM off the axis."""
    if family == "mug":
        return np.array([mesh.bounds[0, 0] + dims["radius"], 0.0])
    return np.zeros(2)


def _wall(dims: dict) -> float:
    """Wall thickness parameter of a thin-walled family."""
    return dims.get("wall", dims.get("thickness"))


# --- shapes -----------------------------------------------------------------

@pytest.mark.parametrize("family", FAMILIES)
def test_family_mesh_is_valid_household_object(family, tmp_path):
    for seed in range(3):
        shape = make_shape(family, np.random.default_rng(seed))
        mesh = shape.solid
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert shape.surface.is_watertight == (family not in OPEN_FAMILIES)
        write_obj(mesh, tmp_path / "mesh.obj")
        assert trimesh.load(tmp_path / "mesh.obj", force="mesh").is_watertight
        assert mesh.volume > 0
        np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-6)
        assert 0.04 <= mesh.extents.max() <= 0.25, mesh.extents
        assert 800 <= len(mesh.faces) <= 5200
        assert all(p.is_watertight for p in shape.parts)


@pytest.mark.parametrize("family", THIN_WALLED)
def test_thin_walled_families_have_thin_walls(family):
    for seed in range(2):
        shape = make_shape(family, np.random.default_rng(seed))
        mesh, dims = shape.solid, shape.dims
        wall = _wall(dims)
        assert 0.003 <= wall <= 0.006
        axis = _vessel_axis(mesh, family, dims)
        top = mesh.bounds[1, 2] + 0.1
        base = _hits(mesh, [*axis, top], [0, 0, -1])
        assert len(base) == 2 and base[1] - base[0] == pytest.approx(wall, abs=3e-4)
        if family != "plate":
            z = mesh.bounds[0, 2] + 0.7 * mesh.extents[2]
            side = _hits(mesh, [axis[0] - 0.5, axis[1], z], [1, 0, 0])
            assert side[1] - side[0] == pytest.approx(wall, abs=1e-3)


def test_same_seed_same_mesh_and_other_seed_other_dims():
    for family in FAMILIES:
        a = make_shape(family, np.random.default_rng(7))
        b = make_shape(family, np.random.default_rng(7))
        c = make_shape(family, np.random.default_rng(8))
        for x, y in [(a.surface, b.surface), (a.solid, b.solid), *zip(a.parts, b.parts)]:
            np.testing.assert_array_equal(x.vertices, y.vertices)
            np.testing.assert_array_equal(x.faces, y.faces)
        assert a.dims == b.dims and a.dims != c.dims and len(a.parts) == len(b.parts)


def test_unknown_family_is_rejected():
    with pytest.raises(ObjectError, match="unknown shape family 'teapot'"):
        make_shape("teapot", np.random.default_rng(0))


# --- mass properties -------------------------------------------------------

def test_box_inertia_matches_analytic_formula():
    a, b, c = 0.1, 0.06, 0.2
    mass, com, inertia = inertial_properties(trimesh.creation.box(extents=(a, b, c)), density=500.0)
    assert mass == pytest.approx(500.0 * a * b * c)
    np.testing.assert_allclose(com, 0.0, atol=1e-12)
    expected = mass / 12 * np.diag([b**2 + c**2, a**2 + c**2, a**2 + b**2])
    np.testing.assert_allclose(inertia, expected, rtol=1e-9, atol=1e-15)
    heavy, _, heavy_inertia = inertial_properties(trimesh.creation.box(extents=(a, b, c)), 500.0, mass=2.0)
    assert heavy == 2.0
    np.testing.assert_allclose(heavy_inertia, expected * 2.0 / mass, rtol=1e-9)


def test_procedural_box_inertia_is_close_to_its_dimensions():
    shape = make_shape("box", np.random.default_rng(3))
    mesh, (a, b, c) = shape.solid, (shape.dims[k] for k in ("width", "depth", "height"))
    mass, _, inertia = inertial_properties(mesh, density=300.0)
    expected = mass / 12 * np.diag([b**2 + c**2, a**2 + c**2, a**2 + b**2])
    np.testing.assert_allclose(inertia, expected, rtol=0.04, atol=1e-9)


def test_mass_properties_reject_open_meshes():
    open_box = trimesh.creation.box()
    open_box.update_faces(np.arange(10))
    with pytest.raises(ObjectError, match="watertight"):
        inertial_properties(open_box, 500.0)


# --- library and SDF --------------------------------------------------------

def test_default_library_has_household_objects(library):
    assert len(library) == sum(library_module.family_count(f, 4) for f in FAMILIES)
    assert sorted({m.family for m in library}) == sorted(FAMILIES)
    for model in library:
        closed = model.family not in OPEN_FAMILIES
        assert 0.05 <= model.mass <= 1.0 and model.watertight == closed
        assert model.visual_mesh.is_file() and all(p.is_file() for p in model.collision_meshes)
        np.testing.assert_allclose(model.com, 0.0, atol=1e-6)
        assert np.all(np.linalg.eigvalsh(model.inertia) > 0)
        mesh = model.load_mesh()
        volume = mesh.volume if closed else mesh.convex_hull.volume
        assert mesh.is_watertight == closed and 100.0 < model.mass / volume < 2500.0


def test_library_sdf_parses_in_drake_with_matching_mass(library):
    plant = MultibodyPlant(time_step=0.001)
    chosen = {m.family: m for m in library}.values()
    instances = [Parser(plant).AddModelsFromString(m.sdf(f"object_{k}"), "sdf")[0]
                 for k, m in enumerate(chosen)]
    plant.Finalize()
    for model, instance in zip(chosen, instances):
        body = plant.GetBodyByName("body", instance)
        assert body.default_mass() == pytest.approx(model.mass)
        np.testing.assert_allclose(body.default_com(), model.com, atol=1e-12)
        unit_inertia = body.default_unit_inertia().CopyToFullMatrix3()
        np.testing.assert_allclose(unit_inertia * model.mass, model.inertia, rtol=1e-9, atol=1e-15)
    sdf = next(iter(chosen)).sdf("x")
    assert "<drake:declare_convex/>" in sdf and "<drake:mu_static>0.7</drake:mu_static>" in sdf


@pytest.mark.parametrize("family", THIN_WALLED)
def test_thin_walled_decomposition_follows_the_wall(library, family):
    model = next(m for m in library if m.family == family)
    mesh, dims = model.load_mesh(), _dims(model)
    pieces = [trimesh.load(p, force="mesh") for p in model.collision_meshes]
    union = trimesh.boolean.union(pieces, engine="manifold")
    assert len(pieces) > 3
    assert union.volume < 2.0 * mesh.volume < 0.6 * mesh.convex_hull.volume
    axis = _vessel_axis(mesh, family, dims)
    inside_cavity = [*axis, mesh.bounds[0, 2] + _wall(dims) + 0.3 * (mesh.extents[2] - _wall(dims))]
    assert not any(p.contains([inside_cavity])[0] for p in pieces)
    assert max(len(p.vertices) for p in pieces) <= 64


def _hull_only_coacd(coacd_mesh, **kwargs):
    """Stand-in for coacd.run_coacd: the input's convex hull, instantly."""
    hull = trimesh.convex.convex_hull(coacd_mesh.vertices)
    return [(hull.vertices, hull.faces)]


def test_build_library_is_deterministic_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setattr(decomposition.coacd, "run_coacd", _hull_only_coacd)
    first = library_module.build_procedural_library(tmp_path / "a", per_family=1, seed=3)
    second = library_module.build_procedural_library(tmp_path / "b", per_family=1, seed=3)
    assert [m.name for m in first] == [f"{f}_000" for f in FAMILIES]
    for a, b in zip(first, second):
        assert a.visual_mesh.read_bytes() == b.visual_mesh.read_bytes() and a.mass == b.mass
    assert [m.name for m in load_library(tmp_path / "a")] == [m.name for m in first]

    monkeypatch.setattr(library_module, "make_shape", lambda *a: pytest.fail("rebuilt a finished object"))
    (tmp_path / "a" / "index.json").unlink()
    resumed = library_module.build_procedural_library(tmp_path / "a", per_family=1, seed=3)
    assert [m.collision_meshes for m in resumed] == [m.collision_meshes for m in first]
    with pytest.raises(ObjectError, match="built with seed 3 and scale 1.0, not 4 and 1.0"):
        library_module.build_procedural_library(tmp_path / "a", per_family=1, seed=4)
    with pytest.raises(ObjectError, match="per_family must be a positive integer"):
        library_module.build_procedural_library(tmp_path / "c", per_family=0, seed=0)


def test_scaled_library_halves_every_shape(tmp_path, monkeypatch):
    monkeypatch.setattr(decomposition.coacd, "run_coacd", _hull_only_coacd)
    full = library_module.build_procedural_library(tmp_path / "full", per_family=1, seed=3)
    half = library_module.build_procedural_library(tmp_path / "half", per_family=1, seed=3, scale=0.5)
    for a, b in zip(full, half):
        np.testing.assert_allclose(b.load_mesh().extents, 0.5 * a.load_mesh().extents, rtol=1e-6)
        assert b.mass <= a.mass
    loaded = load_object_folder(tmp_path / "half")
    assert [(m.name, m.family) for m in loaded] == [(m.name, m.family) for m in half]
    with pytest.raises(ObjectError, match="is a built object library"):
        load_object_folder(tmp_path / "half", scale=2.0)
    with pytest.raises(ObjectError, match="scale 0.5, not 3 and 1.0"):
        library_module.build_procedural_library(tmp_path / "half", per_family=1, seed=3)
    with pytest.raises(ObjectError, match=r"scale must be a number in \[0.1, 10\]"):
        library_module.build_procedural_library(tmp_path / "other", per_family=1, seed=3, scale=0.0)


def test_object_model_rejects_invalid_values(library):
    fields = dict(name="x", family="box", visual_mesh=library[0].visual_mesh,
                  collision_meshes=library[0].collision_meshes, mass=0.1, com=np.zeros(3),
                  inertia=np.eye(3) * 1e-4, watertight=True)
    with pytest.raises(ObjectError, match="mass must be a positive number"):
        ObjectModel(**{**fields, "mass": -1.0})
    with pytest.raises(ObjectError, match=r"inertia \(3, 3\)"):
        ObjectModel(**{**fields, "inertia": np.eye(2)})
    with pytest.raises(ObjectError, match="at least one collision mesh"):
        ObjectModel(**{**fields, "collision_meshes": ()})
    assert not ObjectModel(**fields).com.flags.writeable


def test_load_library_errors_name_the_problem(tmp_path, library):
    with pytest.raises(ObjectError, match="library folder not found"):
        load_library(tmp_path / "nope")
    with pytest.raises(ObjectError, match="index not found"):
        load_library(tmp_path)
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(ObjectError, match="cannot read .*index.json"):
        load_library(tmp_path)
    entry = library[0].to_json(library[0].visual_mesh.parent)
    (tmp_path / "index.json").write_text(json.dumps({"version": 1, "objects": [entry]}))
    with pytest.raises(ObjectError, match="mesh file not found: .*visual.obj"):
        load_library(tmp_path)


# --- decomposition ----------------------------------------------------------

def _l_shape() -> trimesh.Trimesh:
    """A bar with a post on one end: concave, two convex parts."""
    out = (mf.Manifold.cube((0.12, 0.03, 0.03)) + mf.Manifold.cube((0.03, 0.03, 0.12))).to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))


def test_decomposition_is_cached_on_disk(tmp_path, monkeypatch):
    mesh = _l_shape()
    calls = []

    def fake_coacd(coacd_mesh, **kwargs):
        calls.append(kwargs)
        return [(mesh.vertices, mesh.faces)]

    monkeypatch.setattr(decomposition.coacd, "run_coacd", fake_coacd)
    first = decompose(mesh, tmp_path, key="bar")
    assert len(calls) == 1 and len(first.pieces) == 1 and first.pieces[0].is_file()
    assert first.pieces[0].parent.name.startswith("bar-") and first.decomposed == 1

    def must_not_run(*args, **kwargs):
        raise AssertionError("cache miss: coacd ran again")

    monkeypatch.setattr(decomposition.coacd, "run_coacd", must_not_run)
    assert decompose(mesh, tmp_path, key="bar") == first
    assert not list(tmp_path.glob(".*")), "temporary folders left behind"
    with pytest.raises(ObjectError, match="cache key"):
        decompose(mesh, tmp_path, key="../escape")
    with pytest.raises(ObjectError, match="no faces"):
        decompose(trimesh.Trimesh(), tmp_path)


def test_decomposition_falls_back_to_convex_hull(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(decomposition.coacd, "run_coacd", broken)
    mesh = _l_shape()
    pieces = decompose(mesh, tmp_path).pieces
    assert len(pieces) == 1
    hull = trimesh.load(pieces[0], force="mesh")
    assert len(hull.vertices) <= 64
    assert hull.volume == pytest.approx(mesh.convex_hull.volume, rel=1e-3)


def test_large_meshes_are_decimated_before_coacd(tmp_path, monkeypatch):
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=0.05)
    seen = []

    def record(coacd_mesh, **kwargs):
        seen.append(len(coacd_mesh.indices))
        return [(coacd_mesh.vertices, coacd_mesh.indices)]

    monkeypatch.setattr(decomposition.coacd, "run_coacd", record)
    pieces = decompose(sphere, tmp_path, merge=False, max_input_faces=5000).pieces
    assert len(sphere.faces) > 80000 and 4000 < seen[0] <= 5000
    hull = trimesh.load(pieces[0], force="mesh")
    assert len(hull.vertices) <= 64 and hull.volume == pytest.approx(sphere.volume, rel=0.02)


def test_decomposition_splits_a_concave_shape(tmp_path):
    mesh = _l_shape()
    pieces = [trimesh.load(p, force="mesh") for p in decompose(mesh, tmp_path).pieces]
    assert len(pieces) >= 2
    union = trimesh.boolean.union(pieces, engine="manifold")
    assert union.volume == pytest.approx(mesh.volume, rel=0.1)


# --- user folder loader -----------------------------------------------------

def _load_quietly(path, **kwargs):
    """Load a folder, returning the models and the repair warnings raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models = load_object_folder(path, **kwargs)
    return models, [w for w in caught if issubclass(w.category, ObjectRepairWarning)]


def test_flat_folder_of_obj_stl_ply_and_second_load_hits_cache(tmp_path, monkeypatch):
    folder, cache = tmp_path / "objects", tmp_path / "cache"
    folder.mkdir()
    trimesh.creation.box(extents=(0.05, 0.04, 0.1)).export(folder / "carton.obj")
    trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48).export(folder / "can.stl")
    trimesh.creation.icosphere(subdivisions=2, radius=0.03).export(folder / "ball.ply")
    (folder / "notes.txt").write_text("not a mesh")
    models, repairs = _load_quietly(folder, cache_dir=cache, density=1000.0)
    assert [m.name for m in models] == ["ball", "can", "carton"]
    assert repairs == []
    carton = models[2]
    assert carton.mass == pytest.approx(1000.0 * 0.05 * 0.04 * 0.1)
    assert carton.watertight and carton.family == "user"
    assert carton.load_mesh().extents == pytest.approx([0.05, 0.04, 0.1])
    assert str(carton.visual_mesh).startswith(str(cache))

    with_mass, _ = _load_quietly(folder, cache_dir=cache, mass=0.25, scale=2.0)
    assert all(m.mass == 0.25 for m in with_mass)
    assert with_mass[2].load_mesh().extents == pytest.approx([0.1, 0.08, 0.2])

    monkeypatch.setattr(loader, "decompose", lambda *a, **k: pytest.fail("cache miss"))
    again, _ = _load_quietly(folder, cache_dir=cache, density=1000.0)
    assert [m.collision_meshes for m in again] == [m.collision_meshes for m in models]


def test_ycb_layout_prefers_google_16k(tmp_path):
    cracker = tmp_path / "ycb" / "003_cracker_box"
    (cracker / "google_16k").mkdir(parents=True)
    (cracker / "poisson").mkdir()
    trimesh.creation.box(extents=(0.16, 0.06, 0.21)).export(cracker / "google_16k" / "textured.obj")
    trimesh.creation.icosphere(radius=0.5).export(cracker / "poisson" / "textured.ply")
    tomato = tmp_path / "ycb" / "005_tomato_soup_can" / "meshes"
    tomato.mkdir(parents=True)
    trimesh.creation.cylinder(radius=0.033, height=0.1).export(tomato / "can.stl")
    (tmp_path / "ycb" / "empty_textures").mkdir()
    models, _ = _load_quietly(tmp_path / "ycb", cache_dir=tmp_path / "cache")
    assert [m.name for m in models] == ["003_cracker_box", "005_tomato_soup_can"]
    assert models[0].load_mesh().extents == pytest.approx([0.16, 0.06, 0.21])
    single, _ = _load_quietly(cracker, cache_dir=tmp_path / "cache")
    assert [m.name for m in single] == ["003_cracker_box"]
    assert single[0].collision_meshes == models[0].collision_meshes


def test_urdf_and_sdf_with_scale_and_mass(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.box(extents=(1.0, 1.0, 2.0)).export(tmp_path / "meshes" / "block.obj")
    trimesh.creation.box(extents=(1.0, 1.0, 2.0)).export(tmp_path / "meshes" / "block_collision.stl")
    (tmp_path / "block.urdf").write_text("""<robot name="block"><link name="block">
      <inertial><mass value="0.3"/></inertial>
      <visual><origin xyz="0 0 0.05"/><geometry><mesh filename="meshes/block.obj" scale="0.05 0.05 0.05"/>
      </geometry></visual>
      <collision><geometry><mesh filename="meshes/block_collision.stl"/></geometry></collision>
      </link></robot>""")
    uri = (tmp_path / "meshes" / "block.obj").as_uri()
    (tmp_path / "tall.sdf").write_text(f"""<sdf version="1.9"><model name="tall"><link name="l">
      <inertial><mass>0.2</mass></inertial><visual name="v"><geometry><mesh><uri>{uri}</uri>
      <scale>0.02 0.02 0.04</scale></mesh></geometry></visual></link></model></sdf>""")
    models, repairs = _load_quietly(tmp_path, cache_dir=tmp_path / "cache")
    assert [m.name for m in models] == ["block", "tall"] and repairs == []
    block, tall = models
    assert block.mass == pytest.approx(0.3) and tall.mass == pytest.approx(0.2)
    assert block.load_mesh().extents == pytest.approx([0.05, 0.05, 0.1])
    np.testing.assert_allclose(block.com, [0, 0, 0.05], atol=1e-9)
    assert tall.load_mesh().extents == pytest.approx([0.02, 0.02, 0.08])


def test_package_uri_is_a_clear_error(tmp_path):
    (tmp_path / "thing.urdf").write_text("""<robot name="t"><link name="t"><visual><geometry>
      <mesh filename="package://my_pkg/meshes/thing.obj"/></geometry></visual></link></robot>""")
    with pytest.raises(ObjectError, match="package:// URIs are not supported"):
        load_object_folder(tmp_path, cache_dir=tmp_path / "cache")


def test_broken_mesh_is_repaired_with_one_warning(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    keep = ~np.any(sphere.faces == 0, axis=1)  # a hole: the fan around vertex 0
    faces = sphere.faces[keep].copy()
    faces[::7] = faces[::7, ::-1]  # flip every seventh face
    folder = tmp_path / "objects"
    folder.mkdir()
    trimesh.Trimesh(sphere.vertices, faces, process=False).export(folder / "dented.obj")
    models, repairs = _load_quietly(folder, cache_dir=tmp_path / "cache", density=1000.0)
    assert len(models) == 1 and len(repairs) == 1
    message = str(repairs[0].message)
    assert "'dented'" in message and "winding" in message and "filled holes" in message
    assert models[0].watertight
    assert models[0].mass == pytest.approx(1000.0 * sphere.volume, rel=0.02)


def test_millimetre_mesh_is_scaled_and_warned_unless_a_scale_is_given(tmp_path):
    folder = tmp_path / "objects"
    folder.mkdir()
    trimesh.creation.box(extents=(100.0, 50.0, 200.0)).export(folder / "crate_mm.stl")
    models, repairs = _load_quietly(folder, cache_dir=tmp_path / "cache")
    assert len(repairs) == 1 and "'crate_mm'" in str(repairs[0].message) and "assumed millimetres" in str(repairs[0].message)
    assert models[0].load_mesh().extents == pytest.approx([0.1, 0.05, 0.2])
    models, repairs = _load_quietly(folder, cache_dir=tmp_path / "cache", scale=1.0)
    assert not repairs and models[0].load_mesh().extents == pytest.approx([100.0, 50.0, 200.0])


def test_an_object_that_vanishes_once_scaled_is_named(tmp_path):
    trimesh.creation.box(extents=(0.06, 0.04, 0.03)).export(tmp_path / "block.stl")
    with pytest.raises(ObjectError, match=r"object 'block' .* vanishes once scaled: 0.06 x 0.04 x 0.03 mm"):
        load_object_folder(tmp_path, cache_dir=tmp_path / "cache", scale=0.001)


def test_loader_errors_name_the_problem(tmp_path):
    with pytest.raises(ObjectError, match="object folder not found"):
        load_object_folder(tmp_path / "missing")
    (tmp_path / "readme.txt").write_text("no meshes here")
    with pytest.raises(ObjectError, match="no meshes"):
        load_object_folder(tmp_path, cache_dir=tmp_path / "cache")
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "junk.obj").write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ObjectError, match=r"cannot read mesh file .*junk\.obj"):
        load_object_folder(garbage, cache_dir=tmp_path / "cache")
    points = tmp_path / "points"
    points.mkdir()
    (points / "cloud.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n")
    with pytest.raises(ObjectError, match=r"cloud\.obj has no faces"):
        load_object_folder(points, cache_dir=tmp_path / "cache")
    with pytest.raises(ObjectError, match="must be positive"):
        load_object_folder(points, scale=0.0)
