"""Clutter synthesis: settling, reproducibility, and reported removals."""

import numpy as np
import pytest

from s4g_drake.world.config import BinConfig, WorkcellConfig
from s4g_drake.world.objects import default_library
from s4g_drake.world.replay import REPLAY_FPS, start_meshcat
from s4g_drake.world.scenes import SceneError, density_class, object_poses, object_speeds, removal_reasons, synthesize_scene
from tests.conftest import animated_keys, make_box_object


@pytest.fixture(scope="module")
def library():
    return default_library()


@pytest.fixture(scope="module")
def scene(library):
    return synthesize_scene(library, 10, seed=3, config=WorkcellConfig())


def test_settled_scene_is_at_rest_inside_the_bin(scene):
    config = WorkcellConfig()
    assert scene.report.settled
    assert object_speeds(scene.station, scene.context).max() < config.settle.velocity_threshold
    assert np.all(scene.poses[:, 2, 3] > config.bin.floor_z)
    offset = np.abs(scene.poses[:, :2, 3] - config.bin.center_xy)
    assert np.all(offset <= np.array(config.bin.inner_size) / 2 + 1e-3)
    assert len(scene.objects) + len(scene.report.dropped) == 10


def test_every_object_stays_above_the_bin_floor(scene):
    plant = scene.station.plant
    plant_context = plant.GetMyContextFromRoot(scene.context)
    floor = WorkcellConfig().bin.floor_z
    for obj, X in zip(scene.objects, scene.poses):
        vertices = obj.load_mesh().vertices @ X[:3, :3].T + X[:3, 3]
        assert vertices[:, 2].min() > floor - 0.005, obj.name
    np.testing.assert_allclose(object_poses(scene.station, scene.context), scene.poses)
    assert plant_context.get_time() > 0


def test_same_seed_gives_identical_poses(library, scene):
    again = synthesize_scene(library, 10, seed=3, config=WorkcellConfig())
    assert [o.name for o in again.objects] == [o.name for o in scene.objects]
    np.testing.assert_array_equal(again.poses, scene.poses)


def test_another_seed_gives_another_scene(library, scene):
    other = synthesize_scene(library, 10, seed=4, config=WorkcellConfig())
    assert other.poses.shape != scene.poses.shape or not np.allclose(other.poses, scene.poses)


def test_an_object_too_big_for_the_bin_is_refused_by_name(tmp_path):
    config = WorkcellConfig(bin=BinConfig(inner_size=[0.12, 0.12]))
    with pytest.raises(SceneError, match=r"object 'test_box' \(5 x 6 x 13 cm\) is too big for the bin \(12 x 12 cm inside\)"):
        synthesize_scene([make_box_object(tmp_path, (0.13, 0.06, 0.05))], 1, seed=0, config=config)
    assert synthesize_scene([make_box_object(tmp_path, (0.11, 0.06, 0.05))], 1, seed=0, config=config).objects


def test_surface_speed_counts_spin_at_the_object_radius(scene):
    plant = scene.station.plant
    plant_context = plant.GetMyContextFromRoot(scene.context)
    instance = scene.station.object_instances[0]
    radius = np.linalg.norm(scene.objects[0].load_mesh().vertices, axis=1).max()
    plant.SetVelocities(plant_context, instance, [0.0, 0.0, 2.0, 0.3, 0.0, 0.4])
    assert object_speeds(scene.station, scene.context)[0] == pytest.approx(0.5 + 2.0 * radius)
    plant.SetVelocities(plant_context, instance, np.zeros(6))


def test_objects_outside_the_bin_or_moving_are_removed():
    config = WorkcellConfig()
    poses = np.tile(np.eye(4), (4, 1, 1))
    beyond_wall = config.bin.center_xy[1] + 0.5 * config.bin.inner_size[1] + 0.01
    poses[:, :3, 3] = [[0.5, 0.0, 0.05], [0.5, beyond_wall, 0.02], [0.5, 0.0, -0.01], [0.45, 0.05, 0.05]]
    speeds = np.array([0.0, 0.0, 0.0, 1.0])
    assert removal_reasons(poses, speeds, config) == [None, "fell out of the bin", "fell out of the bin", "never settled"]


@pytest.mark.parametrize("count", [0, -2, 16, 2.5, True])
def test_bad_object_counts_are_refused(library, count):
    with pytest.raises(SceneError, match="objects"):
        synthesize_scene(library, count, seed=0, config=WorkcellConfig())


def test_empty_library_is_refused():
    with pytest.raises(SceneError, match="library is empty"):
        synthesize_scene([], 3, seed=0, config=WorkcellConfig())


@pytest.mark.parametrize("n, name", [(0, "empty"), (1, "simple"), (5, "simple"), (6, "semi-dense"), (10, "semi-dense"), (11, "dense"), (15, "dense")])
def test_density_classes_follow_the_paper(n, name):
    assert density_class(n) == name


def test_the_replay_holds_every_settling_run_in_turn(library):
    """With 0.1 s to settle, the dropped objects are still falling, so they are removed and the scene
    restarts empty: the replay shows the first run, then the second, not only the last."""
    config = WorkcellConfig()
    config.settle.max_time = 0.1
    meshcat = start_meshcat()
    scene = synthesize_scene(library, 3, seed=0, config=config, meshcat=meshcat)
    assert not scene.objects and len(scene.report.dropped) == 3
    end = int(round(0.1 * REPLAY_FPS))
    visible = animated_keys(meshcat)
    assert visible["/drake/settle_00"] == [(0, True), (end, False)]
    assert visible["/drake/settle_01"] == [(0, False), (end, True)], "the last run stays shown"
    falling = [keys for path, keys in animated_keys(meshcat, ".position").items() if path.startswith("/drake/settle_00/")]
    assert falling and max(frame for keys in falling for frame, _ in keys) == end, "the first run's frames are kept"
