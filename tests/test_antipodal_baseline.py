"""AntipodalSampler on a single noisy view of a 5 × 5 × 10 cm box on a table."""

import numpy as np
import pytest

from s4g_drake.contact import GraspEvaluator
from s4g_drake.grasping.baselines import AntipodalSampler
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.world.gripper import GRIPPER, named_gripper
from s4g_drake.world.scene_record import TABLE_ID

CAMERA = np.array([0.45, 0.35, 0.65])
BOX_LO, BOX_HI = np.array([-0.025, -0.025, 0.0]), np.array([0.025, 0.025, 0.10])
SPACING = 0.003


def _table(spacing: float) -> np.ndarray:
    """A 40 × 40 cm grid at z = 0 without the box's footprint."""
    g = np.arange(-0.2, 0.2, spacing)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    xy = xy[~np.all((xy >= BOX_LO[:2]) & (xy <= BOX_HI[:2]), axis=1)]
    return np.column_stack([xy, np.zeros(len(xy))])


def _shadowed(points: np.ndarray) -> np.ndarray:
    """Mask of the points whose line of sight to the camera crosses the box (slab test)."""
    d = CAMERA - points
    t1, t2 = (BOX_LO - points) / d, (BOX_HI - points) / d
    enter, leave = np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)
    return (enter < leave) & (leave > 0) & (enter < 1)


def _faces(spacing: float, visible: bool) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals of the box faces: those facing the camera, or all six."""
    points, normals = [], []
    for axis in range(3):
        for bound, sign in ((BOX_LO, -1.0), (BOX_HI, 1.0)):
            normal = np.eye(3)[axis] * sign
            a, b = [k for k in range(3) if k != axis]
            u, v = np.meshgrid(np.arange(BOX_LO[a], BOX_HI[a], spacing), np.arange(BOX_LO[b], BOX_HI[b], spacing))
            face = np.zeros((u.size, 3))
            face[:, axis], face[:, a], face[:, b] = bound[axis], u.ravel(), v.ravel()
            if visible and normal @ (CAMERA - face.mean(axis=0)) <= 0:
                continue
            points.append(face)
            normals.append(np.tile(normal, (len(face), 1)))
    return np.concatenate(points), np.concatenate(normals)


def _observed(seed: int = 0) -> np.ndarray:
    """The camera's view (~20k points): unshadowed table and visible faces, 0.3 % depth noise along each ray."""
    table = _table(SPACING)
    points = np.concatenate([table[~_shadowed(table)], _faces(SPACING / 2, visible=True)[0]])
    ray = points - CAMERA
    return CAMERA + ray * (1 + 0.003 * np.random.default_rng(seed).standard_normal((len(points), 1)))


def _complete_scene() -> GraspEvaluator:
    """The contact model on the whole box (id 0) and the table, to judge grasps against the truth."""
    box, box_normals = _faces(0.003, visible=False)
    table = _table(0.003)
    points = np.concatenate([box, table])
    normals = np.concatenate([box_normals, np.tile([0.0, 0.0, 1.0], (len(table), 1))])
    ids = np.concatenate([np.zeros(len(box), int), np.full(len(table), TABLE_ID)])
    return GraspEvaluator(points, normals, ids)


PAPER_HAND = named_gripper("s4g")  # 68 mm: the box's 71 mm diagonal, corner to corner, does not fit it


@pytest.fixture(scope="module")
def proposal():
    """The sampler with the paper's hand: the household hand's 85 mm also fits the box's corner-to-corner
    diagonal, whose seen contacts the sampler's quality ranks about as high as the faces' (left open)."""
    sampler = AntipodalSampler(seed=3, gripper=PAPER_HAND)
    grasps, cloud = sampler.propose(_observed(), CAMERA)
    return sampler, grasps, cloud


def test_best_grasp_closes_across_the_box_from_above(proposal):
    _, grasps, _ = proposal
    best = grasps[int(np.argmax(grasps.scores))]
    assert best.width <= PAPER_HAND.max_opening
    closing, approach = best.closing, best.approach
    assert max(abs(closing[0]), abs(closing[1])) > 0.95
    assert abs(best.width - 0.05) < 0.01
    assert approach[2] < -0.6
    truth = _complete_scene().evaluate(best.pose[None])
    assert truth.collision_free[0] and truth.antipodal[0] > 0.8


def test_candidates_are_collision_free_rigid_poses_with_unit_scores(proposal):
    sampler, grasps, cloud = proposal
    assert len(grasps) > 20
    R = grasps.poses[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert np.all((grasps.scores >= 0) & (grasps.scores <= 1))
    assert np.all(grasps.widths <= GRIPPER.max_opening + 1e-9)
    assert np.all(R[:, 2, 0] <= sampler.max_approach_z)
    upward = np.tile([0.0, 0.0, 1.0], (len(cloud), 1))
    assert GraspEvaluator(cloud, upward, np.zeros(len(cloud), int)).evaluate(grasps.poses).collision_free.all()
    assert sampler.timing.preprocessing > 0 and sampler.timing.forward > 0


def test_same_seed_gives_identical_output(proposal):
    _, grasps, cloud = proposal
    again, again_cloud = AntipodalSampler(seed=3, gripper=PAPER_HAND).propose(_observed(), CAMERA)
    np.testing.assert_array_equal(again.poses, grasps.poses)
    np.testing.assert_array_equal(again.scores, grasps.scores)
    np.testing.assert_array_equal(again.widths, grasps.widths)
    np.testing.assert_array_equal(again_cloud, cloud)
    other, _ = AntipodalSampler(seed=4, gripper=PAPER_HAND).propose(_observed(), CAMERA)
    assert len(other) != len(grasps) or not np.array_equal(other.poses, grasps.poses)


@pytest.mark.parametrize("cloud, workspace", [
    (np.zeros((0, 3)), None),
    (_observed(), (np.array([1.0, 1.0, 1.0]), np.array([2.0, 2.0, 2.0]))),
])
def test_empty_or_cropped_cloud_gives_no_grasp(cloud, workspace):
    grasps, used = AntipodalSampler().propose(cloud, CAMERA, workspace)
    assert len(grasps) == 0 and grasps.poses.shape == (0, 4, 4)
    assert used.shape == (0, 3)


def test_bad_input_gets_a_clear_error():
    cloud = _observed()
    cloud[5, 1] = np.nan
    with pytest.raises(DetectorError, match="NaN"):
        AntipodalSampler().propose(cloud, CAMERA)
    with pytest.raises(DetectorError, match="camera_position"):
        AntipodalSampler().propose(_observed(), [0.0, np.inf, 1.0])
    with pytest.raises(ValueError, match="max_approach_z"):
        AntipodalSampler(max_approach_z=0.1)
