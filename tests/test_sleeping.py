"""Sleeping objects (s4g_drake.world.sleeping): resting ones lock and leave the workcell's contact, moving
ones and the robot wake them before they touch."""

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.sleeping import Sleeper, SleepPolicy, object_bound, shape_radius, station_sleeper
from s4g_drake.world.station import OBJECT_BODY, add_station
from tests.conftest import make_box_object

SIZE = (0.06, 0.06, 0.04)


@pytest.fixture
def two_boxes(tmp_path):
    """A station with the robot at home and two boxes 0.2 m apart on the bin's floor, simulated with a sleeper
    until both sleep (at most 2 s)."""
    config = WorkcellConfig()
    objects = [make_box_object(tmp_path, SIZE, name) for name in ("left", "right")]
    parts, context, bodies = _station(config, objects)
    x0, y0 = config.bin.center_xy
    for body, dx in zip(bodies, (-0.1, 0.1)):
        _place(parts, context, body, [x0 + dx, y0, config.bin.floor_z + SIZE[2] / 2])
    sleeper = station_sleeper(parts, objects)
    simulator = Simulator(parts.diagram, context)
    simulator.Initialize()
    while not sleeper.asleep(context).all() and context.get_time() < 2.0:
        simulator.AdvanceTo(context.get_time() + sleeper.policy.interval)
        sleeper.update(context)
    return parts, context, simulator, sleeper, bodies


def _station(config, objects):
    """The station's parts (with the robot held at home, its diagram as `parts.diagram`), a context, the objects' bodies."""
    builder = DiagramBuilder()
    parts = add_station(builder, config, objects, with_robot=True, noise_sigma=0.0)
    parts.diagram = builder.Build()
    context = parts.diagram.CreateDefaultContext()
    return parts, context, [parts.plant.GetBodyByName(OBJECT_BODY, i) for i in parts.instances]


def _place(parts, context, body, xyz) -> None:
    parts.plant.SetFreeBodyPose(parts.plant.GetMyMutableContextFromRoot(context), body, RigidTransform(xyz))


def _contacts(parts, context) -> int:
    results = parts.plant.get_contact_results_output_port().Eval(parts.plant.GetMyContextFromRoot(context))
    return results.num_point_pair_contacts() + results.num_hydroelastic_contacts()


def test_resting_objects_fall_asleep_locked_where_they_rest_and_out_of_the_workcell_contact(two_boxes):
    parts, context, simulator, sleeper, bodies = two_boxes
    assert sleeper.asleep(context).all(), f"still awake at t = {context.get_time():.2f} s"
    plant_context = parts.plant.GetMyContextFromRoot(context)
    assert all(body.is_locked(plant_context) for body in bodies)
    resting = [parts.plant.EvalBodyPoseInWorld(plant_context, b).translation().copy() for b in bodies]
    simulator.AdvanceTo(context.get_time() + 0.5)
    assert _contacts(parts, context) == 0  # the floor's contact with the sleepers is filtered out
    after = [parts.plant.EvalBodyPoseInWorld(plant_context, b).translation() for b in bodies]
    np.testing.assert_array_equal(resting, after)


def test_a_moving_object_wakes_a_sleeper_before_it_reaches_it_and_they_collide(two_boxes):
    parts, context, simulator, sleeper, bodies = two_boxes
    plant = parts.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    left, right = bodies
    sleeper.wake(context, 0)
    plant.SetFreeBodySpatialVelocity(plant_context, left, SpatialVelocity(np.zeros(3), [1.5, 0.0, 0.0]))
    start = plant.EvalBodyPoseInWorld(plant_context, right).translation().copy()
    woke_at_gap = None
    while context.get_time() < 3.0:
        simulator.AdvanceTo(context.get_time() + sleeper.policy.interval)
        sleeper.update(context)
        gap = (plant.EvalBodyPoseInWorld(plant_context, right).translation()[0]
               - plant.EvalBodyPoseInWorld(plant_context, left).translation()[0] - SIZE[0])
        if woke_at_gap is None and not right.is_locked(plant_context):
            woke_at_gap = gap
        if sleeper.asleep(context).all() and woke_at_gap is not None:
            break
    assert woke_at_gap is not None and woke_at_gap > 0.0, "the right box woke only after the left one reached it"
    moved = plant.EvalBodyPoseInWorld(plant_context, right).translation() - start
    assert moved[0] > 0.005, "the struck box did not move: it was still locked when hit"
    assert sleeper.asleep(context).all(), "the two boxes did not fall asleep again once at rest"


def test_the_robot_wakes_the_objects_near_it_even_at_rest(tmp_path):
    """Two sleeping boxes, one against the resting palm and one in the bin: the first wakes, the second sleeps on."""
    config = WorkcellConfig()
    objects = [make_box_object(tmp_path, SIZE, name) for name in ("under_the_palm", "in_the_bin")]
    parts, context, bodies = _station(config, objects)
    plant = parts.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    palm = plant.GetBodyByName("palm", parts.robot.gripper)
    _place(parts, context, bodies[0], plant.EvalBodyPoseInWorld(plant_context, palm).translation() - [0.0, 0.0, 0.06])
    _place(parts, context, bodies[1], [*config.bin.center_xy, config.bin.floor_z + SIZE[2] / 2])
    sleeper = station_sleeper(parts, objects)
    for body in bodies:
        body.Lock(plant_context)
    sleeper.update(context)
    assert sleeper.asleep(context).tolist() == [False, True]


def test_what_touches_an_object_near_the_robot_wakes_too_and_no_further(tmp_path):
    """Four boxes in a row on the bin's floor, 5 mm apart, the first one standing in for a robot body: the
    second is near it, the third near the second (as an object resting against one in the hand), and the
    fourth, near only the third, sleeps on."""
    config = WorkcellConfig()
    objects = [make_box_object(tmp_path, SIZE, name) for name in ("hand", "held", "touching", "beyond")]
    parts, context, bodies = _station(config, objects)
    x0, y0 = config.bin.center_xy
    for k, body in enumerate(bodies):
        _place(parts, context, body, [x0 - 0.1 + k * (SIZE[0] + 0.005), y0, config.bin.floor_z + SIZE[2] / 2])
    plant_context = parts.plant.GetMyMutableContextFromRoot(context)
    for body in bodies[1:]:
        body.Lock(plant_context)
    sleeper = Sleeper(parts.plant, parts.scene_graph, bodies[1:], [object_bound(o) for o in objects[1:]],
                      [parts.instances[0], parts.robot.arm, parts.robot.gripper], list(parts.workcell_instances.values()))
    sleeper.update(context)
    assert sleeper.asleep(context).tolist() == [False, False, True]


def test_bounds_hold_the_shapes_and_bad_policies_are_refused(tmp_path):
    bound = object_bound(make_box_object(tmp_path, SIZE))
    np.testing.assert_allclose(bound.centre, 0.0, atol=1e-12)
    assert bound.radius == pytest.approx(0.5 * np.linalg.norm(SIZE))
    assert shape_radius(Box(0.1, 0.2, 0.2)) == pytest.approx(0.15)
    with pytest.raises(ValueError, match="SleepPolicy.interval must be positive"):
        SleepPolicy(interval=0.0)


def test_a_sleeper_needs_the_robot(tmp_path):
    objects = [make_box_object(tmp_path, SIZE)]
    parts = add_station(DiagramBuilder(), WorkcellConfig(), objects, noise_sigma=0.0)
    with pytest.raises(ValueError, match="needs the robot"):
        station_sleeper(parts, objects)


@pytest.mark.slow
def test_fixed_scenes_give_the_same_first_attempts_asleep_and_awake(tmp_path):
    """The first attempt of two 10-object rounds (S4G, seed 0), with resting objects asleep and with every
    object simulated: the same grasp, the same outcome, the same simulated duration within 0.2 s. The
    second round's lifted object has a neighbour resting against it, which slipped the grasp when that
    neighbour could sleep."""
    from s4g_drake.clearing.trials import TrialOptions, run_trials
    from s4g_drake.world.config import load_workcell_config
    from s4g_drake.world.objects import default_library
    logs = {}
    for sleep in (SleepPolicy(), None):
        opts = TrialOptions(rounds=2, objects=10, max_attempts=1, seed=0, sleep=sleep)
        report = run_trials(opts, default_library(), load_workcell_config(), tmp_path / f"{sleep is None}.json", progress=False)
        logs[sleep is None] = [a for a in report["attempt_log"] if a["kind"] == "grasp"]
    for asleep, awake in zip(logs[False], logs[True], strict=True):
        assert asleep["grasp_pose"] == awake["grasp_pose"]
        assert asleep["outcome"] == awake["outcome"]
        assert asleep["sim_end"] - asleep["sim_start"] == pytest.approx(awake["sim_end"] - awake["sim_start"], abs=0.2)
