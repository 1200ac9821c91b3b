"""Tests for the default object library's fit to the hand and the bin, its families and held-out flag."""

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from s4g_drake.contact.labels import CACHE_NAME, ObjectGrasps, cache_key
from s4g_drake.world.objects import ObjectError, ObjectModel, default_library, load_object_folder, make_shape
from s4g_drake.world.objects import library as library_module
from s4g_drake.world.objects.decomposition import SUMMARY_FILE, Decomposition
from s4g_drake.world.objects.fit import COMMON_POSE, GRASP_WIDTH, footprint_area, grasp_width, stable_poses
from s4g_drake.world.objects.library import (
    DEFAULT_LIBRARY_DIR, FAMILY_COLOR, MASS_RANGE, family_count, object_footprint, split_held_out,
)
from s4g_drake.world.objects.model import INDEX_FILE
from s4g_drake.world.objects.shapes import (
    FAMILIES, FAMILY_DENSITY, HAND_FIT, HELD_OUT_FAMILIES, RIM_FAMILIES,
)

BIN_FLOOR = 0.50 * 0.40  # m^2
CONVEX_FAMILIES = ("box", "cylinder", "fruit", "flat")
SEEDS = range(6)


@pytest.fixture(scope="module")
def library():
    """The shipped default library (models/objects)."""
    return default_library()


@pytest.fixture(scope="module")
def resting(library):
    """Per default object: its stable poses (merged), their probabilities and its mesh."""
    out = {}
    for model in library:
        mesh = model.load_mesh()
        out[model.name] = (*stable_poses(mesh, model.com), mesh)
    return out


# --- measurements -------------------------------------------------------------

def test_grasp_width_is_the_narrow_side_of_a_box_at_any_yaw():
    box = trimesh.creation.box((0.05, 0.1, 0.03))
    for yaw in (0.0, 0.4, 1.1):
        pose = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
        assert grasp_width(box, pose) == pytest.approx(0.05, abs=0.0015)


def test_a_cans_side_facets_are_one_resting_pose_and_its_footprint_is_its_side():
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=64)
    transforms, probabilities = stable_poses(can)
    assert len(transforms) == 3 and probabilities[0] > 0.8 and probabilities.sum() == pytest.approx(1.0)
    assert abs(transforms[0][2, 2]) < 1e-6  # lying: its axis horizontal
    assert footprint_area(can) == pytest.approx(0.06 * 0.1, rel=0.01)


# --- families ---------------------------------------------------------------

def test_every_family_has_a_density_colour_and_the_held_out_ones_are_families():
    assert set(FAMILY_DENSITY) == set(FAMILIES) == set(FAMILY_COLOR)
    assert {"scan", "toy", "pitcher"} == set(HELD_OUT_FAMILIES) and set(RIM_FAMILIES) <= set(FAMILIES)
    assert len(FAMILIES) == len(set(FAMILIES)) >= 14


def _sorted_extents(family: str, seed: int) -> np.ndarray:
    return np.sort(make_shape(family, np.random.default_rng(seed)).solid.extents)


@pytest.mark.parametrize("family", ["box", "flat"])
def test_boxes_and_flat_items_have_a_narrow_side_under_the_hand(family):
    thinnest = (0.025, 0.06) if family == "box" else (0.015, 0.03)
    for seed in SEEDS:
        extents = _sorted_extents(family, seed)
        assert thinnest[0] - 1e-6 <= extents[0] <= thinnest[1] + 1e-6 and extents[1] <= 0.065 + 1e-6, extents


@pytest.mark.parametrize("family", ["cylinder", "bottle", "mug", "pitcher", "tool"])
def test_round_bodies_and_handles_fit_the_hand(family):
    for seed in SEEDS:
        shape = make_shape(family, np.random.default_rng(seed))
        if family == "tool":
            assert 2 * shape.dims["handle_radius"] <= 0.028 + 1e-9
        else:  # the body across y, clear of a handle or spout
            assert shape.solid.extents[1] <= 0.065 + 1e-6, (family, seed, shape.solid.extents)


def test_fruit_resting_flat_is_at_most_65_mm_across_one_way():
    for seed in SEEDS:
        dims = make_shape("fruit", np.random.default_rng(seed)).dims
        assert 2 * dims["semi_axis_y"] * 1.08 <= 0.065  # middle axis, radial noise at most 8 %


@pytest.mark.parametrize("family, across", [("bowl", 0.15), ("plate", 0.18)])
def test_bowls_and_plates_are_smaller_and_thin_walled(family, across):
    for seed in SEEDS:
        shape = make_shape(family, np.random.default_rng(seed))
        assert shape.solid.extents[:2].max() <= across + 1e-6
        assert shape.dims.get("wall", shape.dims.get("thickness")) <= 0.006


def test_scan_surface_has_holes_cut_from_a_watertight_solid(tmp_path, monkeypatch):
    shape = make_shape("scan", np.random.default_rng(3))
    assert shape.solid.is_watertight and not shape.surface.is_watertight
    assert len(shape.surface.faces) < len(shape.solid.faces) and shape.dims["holes"] >= 3
    solid_vertices = {tuple(v) for v in shape.solid.vertices}
    assert all(tuple(v) in solid_vertices for v in shape.surface.vertices)

    monkeypatch.setattr(library_module, "decompose",
                        lambda mesh, folder, **k: Decomposition((_write_hull(mesh, folder),), 1, 0.0))
    model = library_module._build_object(tmp_path, "scan", FAMILIES.index("scan"), 0, 0, 1.0)
    solid = make_shape("scan", np.random.default_rng([0, FAMILIES.index("scan"), 0])).solid
    assert not model.watertight and model.held_out
    assert model.mass == pytest.approx(np.clip(FAMILY_DENSITY["scan"] * solid.volume, *MASS_RANGE))
    assert not model.load_mesh().is_watertight


def _write_hull(mesh: trimesh.Trimesh, folder):
    """The mesh's convex hull as one OBJ piece in ``folder`` (a fast stand-in for the decomposition)."""
    path = folder / "hull.obj"
    mesh.convex_hull.export(path)
    return path


# --- held-out flag ------------------------------------------------------------

def test_held_out_flag_round_trips_and_defaults_to_false(box_object, tmp_path):
    flagged = dataclasses.replace(box_object, held_out=True)
    data = flagged.to_json(tmp_path)
    assert data["held_out"] is True
    assert ObjectModel.from_json(data, tmp_path, tmp_path / "x.json").held_out
    del data["held_out"]
    assert not ObjectModel.from_json(data, tmp_path, tmp_path / "x.json").held_out
    with pytest.raises(ObjectError, match="'held_out' of 'test_box' must be true or false"):
        ObjectModel.from_json({**data, "held_out": "yes"}, tmp_path, tmp_path / "x.json")
    folder = tmp_path / "user"
    folder.mkdir()
    trimesh.creation.box(extents=(0.05, 0.04, 0.1)).export(folder / "carton.obj")
    assert not load_object_folder(folder, cache_dir=tmp_path / "cache")[0].held_out


def test_default_library_marks_and_splits_its_held_out_families(library):
    trained, held_out = split_held_out(library)
    assert {m.family for m in held_out} == set(HELD_OUT_FAMILIES)
    assert not {m.family for m in trained} & set(HELD_OUT_FAMILIES)
    assert len(trained) + len(held_out) == len(library)
    for model in library:
        meta = json.loads((model.visual_mesh.parent / "object.json").read_text())
        assert meta["held_out"] is model.held_out is (model.family in HELD_OUT_FAMILIES)


# --- the shipped library -----------------------------------------------------

def test_default_library_counts_pieces_and_size(library):
    assert sum(m.family in RIM_FAMILIES for m in library) <= 0.1 * len(library)
    assert [m.family for m in library].count("bowl") == family_count("bowl", 4) == 2
    for model in library:
        pieces = len(model.collision_meshes)
        assert pieces == 1 if model.family in CONVEX_FAMILIES else 1 <= pieces <= 24, (model.name, pieces)
    listed = {DEFAULT_LIBRARY_DIR / INDEX_FILE}
    for model in library:
        folder = model.visual_mesh.parent
        listed |= {model.visual_mesh, folder / "object.json", folder / CACHE_NAME, *model.collision_meshes}
        listed |= {p.parent / SUMMARY_FILE for p in model.collision_meshes if (p.parent / SUMMARY_FILE).is_file()}
    files = {p for p in DEFAULT_LIBRARY_DIR.rglob("*") if p.is_file()}
    assert files == {p.resolve() for p in listed}, "stale files (old pieces) or a missing grasp cache in the library"
    assert all(ObjectGrasps.load(m.visual_mesh.parent / CACHE_NAME, cache_key(m)) is not None for m in library), \
        "a committed grasp cache is not the current hand's"
    meshes = sum(p.stat().st_size for p in files if p.name != CACHE_NAME)
    assert meshes < 15e6 and sum(p.stat().st_size for p in files) < 30e6


def test_every_default_object_offers_a_grasp_in_each_common_resting_pose(library, resting):
    for model in library:
        transforms, probabilities, mesh = resting[model.name]
        if model.family in RIM_FAMILIES:  # graspable at the rim: it rests upright most often
            assert transforms[0][2, 2] > 0.99 and probabilities[0] > 0.5, (model.name, probabilities)
            continue
        common = transforms[probabilities >= COMMON_POSE]
        widths = [grasp_width(mesh, t) for t in common]
        assert len(common) >= 1 and max(widths) <= GRASP_WIDTH, (model.name, probabilities, widths)


def test_random_outlines_were_fitted_to_the_hand(library):
    for model in library:
        dims = json.loads((model.visual_mesh.parent / "object.json").read_text())["dims"]
        assert ("fit_scale" in dims) == (model.family in ("irregular", "toy", "blob", "scan"))
        assert 0 < dims.get("fit_scale", 1.0) <= 1.0
    assert HAND_FIT < GRASP_WIDTH


def test_ten_objects_cover_at_most_half_the_bin_floor(library):
    areas = np.array([object_footprint(m) for m in library])
    draws = [np.random.default_rng(seed).choice(len(library), 10, replace=False) for seed in range(200)]
    assert np.mean([areas[d].sum() for d in draws]) <= 0.5 * BIN_FLOOR
