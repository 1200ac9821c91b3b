"""The selection's shortcuts change no result.

The contact model's cheap paths (sure collisions from the occupancy grid, collided grasps judged no
further, every move of a pose from one neighbourhood) equal the plain evaluation, and the selection
under the default policy returns the sets that the straightforward selection (every candidate and every
move judged in full, as at commit 0a0dcd1, which saved them in tests/data/selection_reference.npz)
returned on the same fixed clutter scenes: the same grasps in the same order and tiers, poses equal to
1 µm (float32 rounding of the grasp-frame coordinates).
"""

from dataclasses import fields, replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from s4g_drake.contact.visibility import RangeImage
from s4g_drake.grasping import selection
from s4g_drake.grasping.selection import ALIGN_MOVES, REPAIR_MOVES, SelectionPolicy
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.scene_cloud import sample_workcell_cloud
from s4g_drake.world.scene_record import OTHER_ID

REFERENCE = Path(__file__).parent / "data" / "selection_reference.npz"
SCENES = {"diverse": 0, "oblique": 1, "from below": 2}
POLICIES = {"clearing": (SelectionPolicy(), True, True), "detector": (SelectionPolicy(), False, False),
            "no alignment": (SelectionPolicy(align=False), True, True)}
POSE_TOLERANCE = 1e-6
# The workcell the references were saved in: the 0.50 × 0.40 m bin and the drop-off tote beside it then.
_DEFAULT = WorkcellConfig()
REFERENCE_WORKCELL = replace(_DEFAULT, bin=replace(_DEFAULT.bin, inner_size=[0.50, 0.40]),
                             dropoff_bin=replace(_DEFAULT.dropoff_bin, center_xy=[0.05, -0.41]))


def _upward() -> np.ndarray:
    """The rotation whose approach points up and back, (-0.6, 0.61, 0.52) normalised (as a random network's)."""
    approach = np.array([-0.6, 0.61, 0.52]) / np.linalg.norm([-0.6, 0.61, 0.52])
    closing = np.cross(approach, [0.0, 0.0, 1.0])
    closing /= np.linalg.norm(closing)
    return np.column_stack([approach, closing, np.cross(approach, closing)])


_DOWN = Rotation.from_euler("y", 90, degrees=True)


@cache
def clutter_scene(kind: str) -> tuple[GraspArray, np.ndarray, np.ndarray, np.ndarray]:
    """Candidates, the observed cloud, the camera position and the workcell's environment of a fixed scene:
    eight boxes on the bin's floor seen by the workcell camera, and 1,500 candidate grasps. "diverse": from
    above, tilted by up to 30°, closing at any angle; "oblique": straight down, closing 35-50° off a box's
    faces (outside the friction cone until turned); "from below": one rotation for all, the hand under the
    floor (as a network with random weights proposes)."""
    config, rng = REFERENCE_WORKCELL, np.random.default_rng(SCENES[kind])
    camera = np.asarray(config.camera.position, float)
    boxes = [(np.array([config.bin.center_xy[0] - 0.18 + 0.12 * (k % 4), config.bin.center_xy[1] - 0.08 + 0.16 * (k // 4),
                        config.bin.floor_z]), rng.uniform([0.03, 0.03, 0.03], [0.07, 0.07, 0.08]), rng.uniform(0, np.pi / 2))
             for k in range(8)]
    surfaces = [_box_surface(*box, rng) for box in boxes]
    workcell = sample_workcell_cloud(config)
    environment = workcell.points[workcell.ids != OTHER_ID].astype(float)  # the bin and table, as the references were made
    seen = np.concatenate([*surfaces, environment])
    seen = seen[~RangeImage.of(seen, camera).hidden(seen)]
    cloud = seen[rng.choice(len(seen), min(len(seen), 8192), replace=False)]
    return _candidates(kind, boxes, rng), cloud, camera, environment


def _box_surface(base: np.ndarray, size: np.ndarray, yaw: float, rng: np.random.Generator) -> np.ndarray:
    """3,000 points on the surface of a box of `size` turned by `yaw`, standing on `base`."""
    mesh = trimesh.creation.box(size)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    mesh.apply_translation(base + [0.0, 0.0, size[2] / 2])
    return np.asarray(trimesh.sample.sample_surface(mesh, 3000, seed=rng)[0])


def _candidates(kind: str, boxes: list, rng: np.random.Generator, n: int = 1500) -> GraspArray:
    """`n` grasps of the scene's `kind` (see `clutter_scene`) on random boxes, their fingertips from 0 to 5 cm
    below its top, as wide as the box across the closing axis (from below: 4 cm)."""
    pick = rng.integers(len(boxes), size=n)
    base, size, yaw = (np.array([boxes[k][i] for k in pick]) for i in range(3))
    if kind == "diverse":
        closing = rng.uniform(0, np.pi, n)
        turns = Rotation.from_euler("zx", np.column_stack([yaw + closing, rng.uniform(-0.5, 0.5, n)]))
    elif kind == "oblique":
        closing = np.zeros(n)
        turns = Rotation.from_euler("z", (yaw + rng.choice([-1.0, 1.0], n) * np.radians(rng.uniform(35.0, 50.0, n)))[:, None])
    else:
        closing = np.zeros(n)
        turns = Rotation.from_matrix(np.tile(_upward(), (n, 1, 1))) * _DOWN.inv()
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = (turns * _DOWN).as_matrix()
    top = base + [0.0, 0.0, 1.0] * size + np.column_stack([rng.uniform(-0.4, 0.4, (n, 2)) * size[:, :2], np.zeros(n)])
    poses[:, :3, 3] = top - poses[:, :3, 0] * (GRIPPER.finger_length - rng.uniform(0.0, 0.05, n))[:, None]
    across = np.abs(np.cos(closing)) * size[:, 0] + np.abs(np.sin(closing)) * size[:, 1]
    widths = np.full(n, 0.04) if kind == "from below" else np.minimum(across + rng.uniform(0.0, 0.01, n), GRIPPER.max_opening)
    return GraspArray(poses, rng.uniform(0.0, 1.0, n), widths)


def _selected(kind: str, policy: str):
    grasps, cloud, camera, environment = clutter_scene(kind)
    chosen, with_environment, tiered = POLICIES[policy]
    return chosen.executable(grasps, cloud, 0.0, selection.MAX_GRASPS, camera,
                             environment=environment if with_environment else None, tiered=tiered)


@pytest.mark.parametrize("kind", SCENES)
@pytest.mark.parametrize("policy", POLICIES)
def test_the_selection_equals_the_straightforward_one(kind, policy):
    found = _selected(kind, policy)
    reference = np.load(REFERENCE)
    key = f"{kind}/{policy}"
    assert len(found.grasps) == len(reference[f"{key}/scores"])
    assert (-1 if found.preferred is None else found.preferred) == reference[f"{key}/preferred"]
    np.testing.assert_array_equal(found.grasps.scores, reference[f"{key}/scores"])
    np.testing.assert_array_equal(found.grasps.widths, reference[f"{key}/widths"])
    np.testing.assert_allclose(found.grasps.poses, reference[f"{key}/poses"], rtol=0, atol=POSE_TOLERANCE)


def test_the_reference_scenes_exercise_every_tier():
    """The saved sets hold in-cone grasps (diverse), turned ones leading (oblique: no candidate in the cone),
    plain ones, and none at all (from below)."""
    reference = np.load(REFERENCE)
    assert 0 < reference["diverse/no alignment/preferred"] < len(reference["diverse/no alignment/scores"])
    assert reference["oblique/clearing/preferred"] > 0 and reference["oblique/no alignment/preferred"] == 0
    assert len(reference["from below/clearing/scores"]) == 0


def _judge(kind: str):
    grasps, cloud, camera, environment = clutter_scene(kind)
    judge = selection._collision_judge(cloud, environment, selection._cone_normals(cloud, camera))
    return grasps[np.argsort(-grasps.scores, kind="stable")[:200]], judge


def _assert_same_scores(fast, plain, rows=slice(None)):
    for field in fields(plain):
        a, b = getattr(fast, field.name)[rows], getattr(plain, field.name)[rows]
        if a.dtype.kind in "bi":
            np.testing.assert_array_equal(a, b, err_msg=field.name)
        else:
            np.testing.assert_allclose(a, b, rtol=0, atol=POSE_TOLERANCE, err_msg=field.name)


@pytest.mark.parametrize("kind", SCENES)
def test_skipping_collided_grasps_changes_no_other_score(kind):
    """`skip_collided` (sure collisions from the occupancy grid included) finds the same collisions, and
    the same scores for every grasp that does not collide."""
    grasps, judge = _judge(kind)
    plain = judge.evaluate(grasps.poses, grasps.widths)
    fast = judge.evaluate(grasps.poses, grasps.widths, skip_collided=True)
    np.testing.assert_array_equal(fast.collided, plain.collided)
    _assert_same_scores(fast, plain, ~plain.collided)
    sure = judge._sure_collisions(grasps.poses, judge._openings(grasps.widths, len(grasps)))
    assert sure.any() and np.all(plain.collided[sure])


@pytest.mark.parametrize("moves", [ALIGN_MOVES, REPAIR_MOVES], ids=["align", "repair"])
def test_every_move_from_one_neighbourhood_equals_judging_each_moved_pose(moves):
    grasps, judge = _judge("oblique")
    grasps = grasps[:60]
    moved = (grasps.poses[:, None] @ moves[None]).reshape(-1, 4, 4)
    plain = judge.evaluate(moved, np.repeat(grasps.widths, len(moves)))
    _assert_same_scores(judge.evaluate_moves(grasps.poses, moves, grasps.widths), plain)
    fast = judge.evaluate_moves(grasps.poses, moves, grasps.widths, skip_collided=True)
    np.testing.assert_array_equal(fast.collided, plain.collided)
    _assert_same_scores(fast, plain, ~plain.collided)


def test_a_point_in_the_palm_core_collides_under_every_alignment_move():
    grasps, judge = _judge("from below")
    blocked = selection._palm_core_blocked(grasps, judge)
    moved = (grasps.poses[blocked][:, None] @ ALIGN_MOVES[None]).reshape(-1, 4, 4)
    assert blocked.sum() > 100
    assert judge.evaluate(moved, np.repeat(grasps.widths[blocked], len(ALIGN_MOVES))).collided.all()
    assert np.all(ALIGN_MOVES[:, :3, 0] == [1.0, 0.0, 0.0]) and np.all(ALIGN_MOVES[:, 1:3, 3] == 0.0), \
        "the core assumes moves that turn about the approach and shift along it"
