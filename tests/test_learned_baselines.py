"""The learned sampling baselines (GPD 3/12 channels, PointNetGPD): Darboux frames, features, training, proposals.

The training tests use a tiny synthetic dataset written through DatasetStore: three scenes of one box on
a table, one camera view each (scene 0 is the held-out split's).
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from s4g_drake.dataset.store import DatasetStore, write_json_atomic
from s4g_drake.grasping.baselines.classifier_data import ExtractionSettings, balanced_batches, train_classifier
from s4g_drake.grasping.baselines.darboux import DarbouxSampler, closing_points, darboux_frames, hand_angles, hand_rotations
from s4g_drake.grasping.baselines.gpd import GPDGrasper, grasp_images
from s4g_drake.grasping.baselines.pointnet_gpd import POINTS, PointNetGPDGrasper, point_sets
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.world.cloud_ops import voxel_indices
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.scene_record import TABLE_ID

CAMERA = np.array([0.45, 0.35, 0.65])
BOXES = [(0.05, 0.05, 0.08), (0.045, 0.06, 0.07), (0.05, 0.04, 0.09)]
SETTINGS = ExtractionSettings(samples_per_view=40, max_positives=30, max_negatives=30)
SAMPLER = DarbouxSampler(samples=60)


def test_principal_curvature_axis_is_across_the_cylinder_axis():
    """On a cylinder (radius 3 cm, tilted axis u) with its true normals.

    The vector compared is `binormal`: the tangent direction along which the neighbours' normals vary
    most, i.e. the direction of maximum curvature — the issue's "principal curvature axis". On a
    cylinder that is the circumferential direction u × r̂, perpendicular to u: it is *across* the
    cylinder's axis. GPD's own `axis` (the minor direction, zero curvature) then lies along u.
    """
    u = np.array([1.0, 0.5, 0.3]) / np.linalg.norm([1.0, 0.5, 0.3])
    e1 = np.cross(u, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    angle, height = np.meshgrid(np.arange(0, 2 * np.pi, 0.003 / 0.03), np.arange(-0.1, 0.1, 0.003))
    radial = np.cos(angle.ravel())[:, None] * e1 + np.sin(angle.ravel())[:, None] * e2
    points = 0.03 * radial + height.ravel()[:, None] * u
    middle = np.flatnonzero(np.abs(height.ravel()) < 0.05)
    normal, axis, binormal = darboux_frames(points, radial, middle, 0.02)
    circumferential = np.cross(u, radial[middle])
    assert np.abs(binormal @ u).max() < 0.05
    assert np.abs((binormal * circumferential).sum(axis=1)).min() > 0.99
    assert np.abs(axis @ u).min() > 0.99
    assert (normal * radial[middle]).sum(axis=1).min() > 0.99
    frames = np.stack([normal, binormal, axis], axis=-1)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-9)


def test_hand_rotations_follow_the_documented_convention():
    normal, binormal = np.eye(3)[None, 2], np.eye(3)[None, 0]
    axis = np.cross(normal, binormal)
    angles = hand_angles(8)
    R = hand_rotations(normal, axis, binormal, angles)[0]
    np.testing.assert_allclose(np.degrees(angles), np.arange(-90.0, 90.0, 22.5))
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    straight = R[4]
    np.testing.assert_allclose(straight[:, 0], -normal[0], atol=1e-12)
    np.testing.assert_allclose(straight[:, 1], binormal[0], atol=1e-12)
    np.testing.assert_allclose(R[:, :, 2], np.tile(-axis, (8, 1)), atol=1e-12)


def _plate(y: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An identity grasp pose and a plate of points at grasp-frame y = `y`, normals along +y."""
    x, z = np.meshgrid(np.arange(0.01, 0.08, 0.002), np.arange(-0.01, 0.01, 0.002))
    points = np.column_stack([x.ravel(), np.full(x.size, y), z.ravel()])
    return points, np.tile([0.0, 1.0, 0.0], (len(points), 1)), np.eye(4)[None]


def test_the_search_places_the_hand_as_deep_as_it_is_free():
    """A 6 cm box top seen from above, on a table: a top-down hand over its middle goes down until its
    fingertips would reach the table, so the top sits at the smallest free depth past the finger base."""
    step = 0.004
    u = np.arange(-0.2, 0.2, step)
    a, b = np.meshgrid(u, u)
    table = np.column_stack([a.ravel(), b.ravel(), np.zeros(a.size)])
    top = table[np.abs(table[:, :2]).max(axis=1) <= 0.03] + [0.0, 0.0, 0.05]
    cloud = np.concatenate([top, table[np.abs(table[:, :2]).max(axis=1) > 0.03]])
    normals = np.tile([0.0, 0.0, 1.0], (len(cloud), 1))
    middle = np.flatnonzero(np.linalg.norm(cloud - [0.0, 0.0, 0.05], axis=1) < 0.003)
    sampler = DarbouxSampler(samples=len(cloud), angles=2, offsets=1)

    class Chosen:  # the sampler draws its sample points from this rng: give it the middle of the top
        def choice(self, n, k, replace):
            return middle[:1]

    found = sampler.candidates(cloud, normals, Chosen())
    down = found.poses[np.abs(found.poses[:, 2, 0] + 1) < 1e-6]
    assert len(down) == 1
    depth = down[0, 2, 3] - 0.05  # the finger base above the top
    free = [d for d in sampler.depths if 0.05 + d - GRIPPER.finger_length > 0.005]
    assert depth == pytest.approx(min(free), abs=1e-6) and depth < max(sampler.depths)


def test_projection_images_have_the_documented_shapes_and_channels():
    points, normals, poses = _plate()
    inside = closing_points(points, normals, np.concatenate([poses, poses]))
    three, twelve = grasp_images(inside, 3), grasp_images(inside, 12)
    assert three.shape == (2, 3, 60, 60) and twelve.shape == (2, 12, 60, 60)
    assert three.dtype == np.uint8 and twelve.dtype == np.uint8
    np.testing.assert_array_equal(twelve[:, :3], three)
    image = three[0].astype(int)
    assert image[0].max() == 0 and image[2].max() == 0 and image[1].max() == 255
    column = int((0.01 + GRIPPER.max_opening / 2) / GRIPPER.max_opening * 60)
    assert set(np.flatnonzero(image[1].max(axis=0))) == {column - 1, column, column + 1}
    along_y = twelve[0, 11].astype(int)
    assert np.unique(along_y[along_y > 0]).tolist() == [255]
    np.testing.assert_array_equal(grasp_images(closing_points(points, normals, poses), 12)[0], twelve[0])


def test_pointnet_input_is_the_resampled_closing_region_in_the_hand_frame():
    """Fewer points than POINTS are all kept and repeated; more are subsampled without repeats."""
    points, normals, poses = _plate()
    expected = ((points - [GRIPPER.finger_length / 2, 0.0, 0.0]) / (GRIPPER.finger_length / 2)).astype(np.float32)
    few = slice(0, POINTS // 2)
    outside = np.array([[0.2, 0.0, 0.0]])
    region = closing_points(np.vstack([points[few], outside]), np.vstack([normals[few], [[1.0, 0.0, 0.0]]]), poses)
    sets = point_sets(region)
    assert sets.shape == (1, POINTS, 3) and sets.dtype == np.float32
    np.testing.assert_allclose(np.unique(sets[0], axis=0), np.unique(expected[few], axis=0), atol=1e-6)
    np.testing.assert_array_equal(point_sets(region), sets)
    assert len(points) > POINTS
    many = point_sets(closing_points(points, normals, poses))[0]
    assert len(np.unique(many, axis=0)) == POINTS
    assert np.isin(many.view("V12"), expected.view("V12")).all()


def test_balanced_batches_hold_both_classes_equally():
    labels = np.r_[np.ones(5, bool), np.zeros(95, bool)]
    batches = balanced_batches(labels, 10, np.random.default_rng(0))
    assert len(batches) == 10 and all(labels[b].sum() == 5 and len(b) == 10 for b in batches)


def _box_faces(size: tuple[float, float, float], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals of a box standing on z = 0, centred on the z axis."""
    lo, hi = np.array([-size[0] / 2, -size[1] / 2, 0.0]), np.array([size[0] / 2, size[1] / 2, size[2]])
    points, normals = [], []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        u, v = np.meshgrid(np.arange(lo[a], hi[a] + 1e-9, spacing), np.arange(lo[b], hi[b] + 1e-9, spacing))
        for bound, sign in ((lo, -1.0), (hi, 1.0)):
            face = np.zeros((u.size, 3))
            face[:, axis], face[:, a], face[:, b] = bound[axis], u.ravel(), v.ravel()
            points.append(face)
            normals.append(np.tile(np.eye(3)[axis] * sign, (len(face), 1)))
    return np.concatenate(points), np.concatenate(normals)


def _scene(size: tuple[float, float, float], rng: np.random.Generator) -> tuple[dict, np.ndarray]:
    """The complete cloud (box id 0, table) and the camera's noisy view on the 5 mm grid."""
    box, box_normals = _box_faces(size, 0.003)
    g = np.arange(-0.15, 0.15, 0.003)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    xy = xy[np.any(np.abs(xy) > np.array(size[:2]) / 2, axis=1)]
    table = np.column_stack([xy, np.zeros(len(xy))])
    complete = {"complete_points": np.concatenate([box, table]),
                "complete_normals": np.concatenate([box_normals, np.tile([0.0, 0.0, 1.0], (len(table), 1))]),
                "complete_ids": np.concatenate([np.zeros(len(box), int), np.full(len(table), TABLE_ID)])}
    facing = (box_normals * (CAMERA - box)).sum(axis=1) > 0
    half = np.array(size) / 2
    lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], size[2]])
    d = CAMERA - table
    t1, t2 = (lo - table) / d, (hi - table) / d
    shadowed = np.minimum(t1, t2).max(axis=1) < np.maximum(t1, t2).min(axis=1)
    view = np.concatenate([box[facing], table[~shadowed]])
    view = CAMERA + (view - CAMERA) * (1 + 0.001 * rng.standard_normal((len(view), 1)))
    return complete, view[voxel_indices(view, 0.005)]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny") / "data"
    store = DatasetStore(root)
    store.open({"seed": 11, "views": 1})
    camera_pose = np.eye(4)
    camera_pose[:3, 3] = CAMERA
    for index, size in enumerate(BOXES):
        complete, view = _scene(size, np.random.default_rng(index))

        def write(folder: Path, complete=complete, view=view) -> dict:
            np.savez(folder / "scene.npz", **complete)
            np.savez(folder / "view_0.npz", points=view, camera_pose=camera_pose)
            return {"points": len(view)}

        store.write_scene(index, write)
    write_json_atomic(root / "card.json", {"scenes": len(BOXES)})
    return root


def _train(kind: str, data: Path, out: Path, epochs: int, **kwargs) -> dict:
    return train_classifier(kind, data, out, epochs, seed=1, batch_size=8, settings=SETTINGS, sampler=SAMPLER, **kwargs)


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("checkpoints")
    paths = {kind: folder / f"{kind}.pt" for kind in ("gpd3", "gpd12", "pointnet")}
    for kind, path in paths.items():
        metrics = _train(kind, tiny_dataset, path, 1)
        assert metrics["train/positives"] > 0 and metrics["val/examples"] > 0
        assert 0.0 <= metrics["val/accuracy"] <= 1.0
    return paths


def test_training_writes_checkpoints_with_their_settings(trained, tiny_dataset):
    payload = torch.load(trained["gpd12"], weights_only=False)
    assert payload["kind"] == "gpd12" and payload["input"] == {"channels": 12, "size": 60}
    assert payload["sampler"]["samples"] == SAMPLER.samples and payload["data_seed"] == 11
    assert payload["epoch"] == 1 and len(payload["card_hash"]) == 16
    assert (trained["gpd12"].parent / "darboux_examples").is_dir()


def _check_proposal(grasper) -> None:
    _, view = _scene(BOXES[1], np.random.default_rng(7))
    grasps, cloud = grasper.propose(view, CAMERA)
    assert len(grasps) > 0 and cloud.shape[1] == 3
    R = grasps.poses[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert np.all((grasps.scores >= 0) & (grasps.scores <= 1))
    assert np.all(np.diff(grasps.scores) <= 0)
    assert grasper.timing.preprocessing > 0 and grasper.timing.forward > 0
    assert grasper.data_seed == 11 and len(grasper.checkpoint_sha256) == 64


@pytest.mark.parametrize("make", [lambda p: GPDGrasper(p["gpd3"], channels=3, seed=2), lambda p: GPDGrasper(p["gpd12"], channels=12),
                                  lambda p: PointNetGPDGrasper(p["pointnet"])], ids=["gpd3", "gpd12", "pointnet"])
def test_propose_returns_valid_ranked_grasps(trained, make):
    _check_proposal(make(trained))


def test_resume_continues_to_the_same_weights(tiny_dataset, trained, tmp_path):
    resumed, straight = tmp_path / "resumed.pt", tmp_path / "straight.pt"
    _train("gpd3", tiny_dataset, resumed, 1)
    _train("gpd3", tiny_dataset, resumed, 2, resume=True)
    _train("gpd3", tiny_dataset, straight, 2)
    a, b = torch.load(resumed, weights_only=False), torch.load(straight, weights_only=False)
    assert a["epoch"] == b["epoch"] == 2
    for name, value in a["model"].items():
        torch.testing.assert_close(value, b["model"][name])
    with pytest.raises(DetectorError, match="gpd3"):
        _train("pointnet", tiny_dataset, resumed, 3, resume=True)


def test_missing_foreign_or_other_kind_checkpoints_are_refused(trained, tmp_path):
    with pytest.raises(DetectorError, match="does not exist"):
        GPDGrasper(tmp_path / "none.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": {}, "network_config": {}}, foreign)
    with pytest.raises(DetectorError, match="not a GPD/PointNetGPD checkpoint"):
        PointNetGPDGrasper(foreign)
    with pytest.raises(DetectorError, match="'gpd3' classifier, not 'gpd12'"):
        GPDGrasper(trained["gpd3"], channels=12)
    with pytest.raises(DetectorError, match="not 'pointnet'"):
        PointNetGPDGrasper(trained["gpd12"])
    with pytest.raises(DetectorError, match="3 or 12"):
        GPDGrasper(trained["gpd3"], channels=5)
    with pytest.raises(DetectorError, match="unknown classifier kind"):
        train_classifier("gpd7", Path("nowhere"), tmp_path / "x.pt")
