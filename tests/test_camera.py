"""The workcell camera: rendered depth against known geometry, back-projection, labels."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from s4g_drake.world.camera import depth_to_points
from s4g_drake.world.scene_record import BIN_ID, TABLE_ID
from s4g_drake.world.station import build_station, capture_view, render_view
from s4g_drake.world.workcell import camera_pose
from tests.conftest import make_box_object

BOX = (0.10, 0.10, 0.10)
BOX_CENTRE = np.array([0.5, 0.0, 0.30])


@pytest.fixture
def box_station(tmp_path, config):
    station = build_station(config, [make_box_object(tmp_path, BOX)], noise_sigma=0.0)
    context = station.diagram.CreateDefaultContext()
    plant = station.plant
    body = plant.GetBodyByName("body", station.object_instances[0])
    plant.SetFreeBodyPose(plant.GetMyContextFromRoot(context), body, RigidTransform(BOX_CENTRE))
    return station, context


def _pixel_of(point_w: np.ndarray, X_WC: RigidTransform, K: np.ndarray) -> tuple[int, int]:
    p_c = X_WC.inverse().multiply(point_w)
    u, v, _ = K @ (p_c / p_c[2])
    return int(round(u)), int(round(v))


def test_camera_looks_at_the_target_from_above_and_behind(config):
    X_WC = camera_pose(config.camera)
    view = X_WC.rotation().matrix()[:, 2]
    assert view[0] > 0 and view[2] < 0
    pitch = np.degrees(np.arcsin(-view[2]))
    assert 45 <= pitch <= 60
    assert X_WC.translation()[0] < config.arm_base_xyz[0]


def test_depth_at_box_top_matches_ray_plane_intersection(box_station, config):
    station, context = box_station
    depth = station.diagram.GetOutputPort("depth_image").Eval(context).data[:, :, 0]
    K = config.camera.intrinsics.matrix()
    top_z = BOX_CENTRE[2] + BOX[2] / 2
    u, v = _pixel_of(BOX_CENTRE + [0, 0, BOX[2] / 2], station.X_WC, K)
    ray_c = np.linalg.solve(K, [u + 0.5, v + 0.5, 1.0])
    R, p = station.X_WC.rotation().matrix(), station.X_WC.translation()
    expected = (top_z - p[2]) / (R @ ray_c)[2]
    assert depth[v, u] == pytest.approx(expected, abs=2e-4)


def test_back_projected_points_lie_on_the_box_top(box_station, config):
    station, context = box_station
    view = capture_view(station, context, config.camera.intrinsics)
    on_box = view.points[view.ids == 0]
    assert len(on_box) > 100
    top = on_box[on_box[:, 2] > BOX_CENTRE[2] + BOX[2] / 2 - 1e-3]
    assert len(top) > 50
    np.testing.assert_allclose(top[:, 2], BOX_CENTRE[2] + BOX[2] / 2, atol=3e-4)
    assert np.all(np.abs(on_box - BOX_CENTRE) <= np.array(BOX) / 2 + 2e-3)
    assert {BIN_ID, TABLE_ID} <= set(np.unique(view.ids))


def test_numpy_back_projection_agrees_with_drakes_point_cloud(box_station, config):
    station, context = box_station
    noisy = station.diagram.GetOutputPort("noisy_depth_image").Eval(context).data[:, :, 0]
    cloud = station.diagram.GetOutputPort("point_cloud").Eval(context).xyzs()
    points, index = depth_to_points(noisy, config.camera.intrinsics, station.X_WC)
    np.testing.assert_allclose(points, cloud[:, index].T, atol=1e-5)
    invalid = np.setdiff1d(np.arange(cloud.shape[1]), index)
    assert not np.isfinite(cloud[:, invalid]).all(axis=0).any()


def test_extra_view_at_the_head_pose_equals_the_camera_ports(box_station, config):
    station, context = box_station
    ports = capture_view(station, context, config.camera.intrinsics)
    extra = render_view(station, context, config.camera, station.X_WC, np.random.default_rng(0))
    np.testing.assert_array_equal(extra.depth, ports.depth)
    np.testing.assert_array_equal(extra.ids, ports.ids)
    np.testing.assert_allclose(extra.points, ports.points, atol=1e-6)
