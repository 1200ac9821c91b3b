"""Ruckig-timed joint motion: plan_through's limits and waypoints, and JointTrajectorySource through its ports."""

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from s4g_drake.motion.trajectory import JointTrajectory, plan_through
from s4g_drake.systems.joint_trajectory import NO_COMMAND, JointCommand, JointTrajectorySource
from s4g_drake.world.arm import ARM, ARM_SDF_PATH

HOME = np.array(ARM.home)
V_MAX = np.array(ARM.velocity_limits)
A_MAX = np.array(ARM.acceleration_limits)
J_MAX = np.array(ARM.jerk_limits)
DT = 1e-3
SLACK = 1e-6  # relative: float rounding in ruckig's profiles


def _dense(trajectory: JointTrajectory, dt: float = DT) -> tuple[np.ndarray, ...]:
    """q, v, a sampled every dt over the whole trajectory, (T, n) each."""
    times = np.arange(0.0, trajectory.duration + dt, dt)
    return tuple(np.array(column) for column in zip(*(trajectory.sample(t) for t in times)))


def _assert_within_limits(trajectory: JointTrajectory) -> None:
    _, v, a = _dense(trajectory)
    assert np.all(np.abs(v) <= V_MAX * (1 + SLACK))
    assert np.all(np.abs(a) <= A_MAX * (1 + SLACK))
    # a is piecewise linear in t, so a difference quotient is an average jerk, bounded by the limit
    assert np.all(np.abs(np.diff(a, axis=0)) / DT <= J_MAX * (1 + SLACK))


def test_plan_reaches_the_target_at_rest_within_every_limit():
    target = HOME + np.array([1.2, 0.5, -0.8, -0.6, 1.0, -0.4, 0.3])
    trajectory = plan_through(target[None], HOME)
    q, v, a = trajectory.sample(trajectory.duration)
    np.testing.assert_allclose(q, target, atol=1e-9)
    np.testing.assert_allclose(np.concatenate((v, a)), 0.0, atol=1e-9)
    _assert_within_limits(trajectory)
    _, v, _ = _dense(trajectory)
    # time-optimal: the slowest joint (joint 1, 1.2 rad at 36°/s) cruises at its velocity limit
    assert np.max(np.abs(v[:, 0])) == pytest.approx(V_MAX[0], rel=1e-6)
    assert trajectory.duration >= np.max(np.abs(target - HOME) / V_MAX)


def test_a_motion_from_rest_to_rest_is_a_straight_line_in_joint_space():
    """Phase synchronisation: every joint covers the same fraction of its travel at every instant, so
    the line the reachability checker samples is the path the arm takes."""
    target = HOME + np.array([1.2, 0.5, -0.8, -0.6, 1.0, -0.4, 0.3])
    trajectory = plan_through(target[None], HOME)
    q, _, _ = _dense(trajectory)
    fraction = (q - HOME) / (target - HOME)
    np.testing.assert_allclose(fraction, fraction[:, :1].repeat(7, axis=1), atol=1e-6)


def test_plan_from_a_moving_start_is_continuous_and_within_limits():
    v0 = np.array([0.6, -0.6, 0.5, 0.4, -0.8, 0.7, 0.9]) * V_MAX
    a0 = np.array([-0.5, 0.5, 0.3, -0.2, 0.6, -0.4, 0.1]) * A_MAX
    target = HOME + np.array([-0.4, 0.3, -0.2, -0.5, 0.2, -0.3, 0.1])  # joints 1, 2, 4, 5 must turn back
    trajectory = plan_through(target[None], HOME, v0, a0)
    start = trajectory.sample(0.0)
    for actual, expected in zip(start, (HOME, v0, a0)):
        np.testing.assert_allclose(actual, expected, atol=1e-12)
    np.testing.assert_allclose(trajectory.sample(trajectory.duration)[0], target, atol=1e-9)
    _assert_within_limits(trajectory)


SLOWED_TARGET = HOME + np.array([0.1, 0.9, 0.6, -1.0, 0.7, -0.9, 0.5])


def _fast_midway() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state 21 % into a full-speed motion: faster than a motion at speed 0.3 allows."""
    fast = plan_through((HOME + np.array([1.2, 0.8, -0.9, -0.7, 1.4, -0.9, 1.2]))[None], HOME)
    return fast.sample(0.21 * fast.duration)


def test_a_slowed_motion_from_a_faster_start_brakes_under_the_start_limits_then_follows_its_own():
    """Ruckig's own brake under the slowed limits swings a joint tens of radians past the target; braking
    under the limits the start moved under stops within a fraction of a radian, then the slowed motion goes."""
    q0, v0, a0 = _fast_midway()
    slowed = ARM.slowed(0.3)
    assert np.any(np.abs(v0) > slowed.velocity_limits)
    target = SLOWED_TARGET
    with pytest.raises(ValueError, match="overshoots: joint_1"):
        plan_through(target[None], q0, v0, a0, spec=slowed)
    trajectory = plan_through(target[None], q0, v0, a0, spec=slowed, brake_spec=ARM)
    for actual, expected in zip(trajectory.sample(0.0), (q0, v0, a0)):
        np.testing.assert_allclose(actual, expected, atol=1e-12)
    q, v, a = _dense(trajectory)
    stop = trajectory.start_times[1]
    at_rest = trajectory.sample(stop)
    np.testing.assert_allclose(np.concatenate(at_rest[1:]), 0.0, atol=1e-9)
    assert np.max(np.abs(at_rest[0] - q0)) < 0.5
    after = np.arange(len(q)) * DT >= stop
    assert np.all(np.abs(v[after]) <= np.array(slowed.velocity_limits) * (1 + SLACK))
    assert np.all(np.abs(a) <= A_MAX * (1 + SLACK))
    np.testing.assert_allclose(trajectory.sample(trajectory.duration)[0], target, atol=1e-9)
    assert np.all((q >= np.array(ARM.joint_lower)) & (q <= np.array(ARM.joint_upper)))


def test_plan_stops_at_each_waypoint_and_clamps_outside_its_span():
    steps = [[0.3, 0.2, 0.0, -0.3, 0.0, 0.1, 0.0], [-0.2, 0.4, 0.3, -0.1, 0.5, 0.0, -0.2], [0.0] * 7]
    waypoints = HOME + np.array(steps)
    trajectory = plan_through(waypoints, HOME)
    assert len(trajectory.start_times) == 3 and trajectory.start_times[0] == 0.0
    ends = (*trajectory.start_times[1:], trajectory.duration)
    for waypoint, end in zip(waypoints, ends):
        q, v, a = trajectory.sample(end)
        np.testing.assert_allclose(q, waypoint, atol=1e-9)
        np.testing.assert_allclose(np.concatenate((v, a)), 0.0, atol=1e-9)
    mid = trajectory.sample((trajectory.start_times[1] + trajectory.start_times[2]) / 2)
    assert np.max(np.abs(mid[1])) > 0.1  # moving between waypoints, not resting
    _assert_within_limits(trajectory)
    for before, start in zip(trajectory.sample(-1.0), (HOME, np.zeros(7), np.zeros(7))):
        np.testing.assert_allclose(before, start, atol=1e-12)
    np.testing.assert_allclose(trajectory.sample(trajectory.duration + 5.0)[0], waypoints[-1], atol=1e-9)


def _ruckig_motion(q0: np.ndarray, v0: np.ndarray, target: np.ndarray) -> Trajectory:
    """Ruckig's own trajectory for one segment, to compare with."""
    parameters = InputParameter(7)
    parameters.current_position, parameters.current_velocity, parameters.target_position = q0, v0, target
    parameters.max_velocity, parameters.max_acceleration, parameters.max_jerk = V_MAX, A_MAX, J_MAX
    trajectory = Trajectory(7)
    assert Ruckig(7).calculate(parameters, trajectory) == Result.Working
    return trajectory


def test_sampling_reproduces_ruckig_exactly_between_nodes_and_through_a_brake():
    v0 = _with(2, 1.3 * V_MAX[2], 0.5 * V_MAX)  # joint 3 starts above its velocity limit: ruckig brakes
    target = HOME + np.array([0.9, 0.7, 0.8, -0.5, 0.6, 0.4, 0.5])
    trajectory = plan_through(target[None], HOME, v0)
    reference = _ruckig_motion(HOME, v0, target)
    assert reference.profiles[0][2].brake.duration > 0.0
    assert trajectory.duration == pytest.approx(reference.duration, abs=1e-12)
    times = np.concatenate((np.random.default_rng(0).uniform(0.0, reference.duration, 500), trajectory.times))
    for t in times:
        for ours, theirs in zip(trajectory.sample(t), reference.at_time(t)):
            np.testing.assert_allclose(ours, theirs, rtol=0.0, atol=1e-12)


def test_the_trajectory_is_plain_immutable_data():
    trajectory = plan_through((HOME + 0.2)[None], HOME)
    assert copy.deepcopy(trajectory) is trajectory
    with pytest.raises(ValueError, match="read-only"):
        trajectory.positions[0, 0] = 0.0
    q, _, _ = trajectory.sample(0.5)
    q[0] = 0.0  # a sample is the caller's own
    assert trajectory.sample(0.5)[0][0] != 0.0


def _with(index: int, value: float, base: np.ndarray = HOME) -> np.ndarray:
    changed = base.copy()
    changed[index] = value
    return changed


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"waypoints": _with(2, np.nan)[None]}, "waypoints must be finite"),
        ({"waypoints": HOME[None, :6]}, r"waypoints must have shape \(K >= 1, 7\), got \(1, 6\)"),
        ({"waypoints": HOME}, r"waypoints must have shape \(K >= 1, 7\), got \(7,\)"),
        ({"waypoints": np.zeros((0, 7))}, r"got \(0, 7\)"),
        (
            {"waypoints": np.stack((HOME, _with(1, 3.0)))},
            r"waypoint 1: joint_2 = 3 rad is outside its limits \[-2.32129, 2.32129\]",
        ),
        ({"q0": HOME[:6]}, r"q0 must have shape \(7,\)"),
        ({"q0": _with(3, 3.0)}, "q0: joint_4 = 3 rad is outside its limits"),
        ({"v0": _with(0, np.inf, np.zeros(7))}, "v0 must be finite"),
        ({"a0": np.zeros(6)}, r"a0 must have shape \(7,\)"),
    ],
)
def test_bad_inputs_are_rejected_with_a_clear_message(kwargs, message):
    arguments = {"waypoints": HOME[None], "q0": HOME} | kwargs
    with pytest.raises(ValueError, match=message):
        plan_through(**arguments)


def test_a_moving_start_that_would_overshoot_a_joint_limit_is_rejected():
    near_limit = _with(1, ARM.joint_upper[1] - 0.01)
    with pytest.raises(ValueError, match="overshoots: joint_2 = .* rad is outside its limits"):
        plan_through(near_limit[None], near_limit, v0=_with(1, V_MAX[1], np.zeros(7)))


# A clearing attempt's start and target: the previous motion had ended on this target, its end state
# carrying ruckig's rounding (1e-16 rad/s); ruckig's step 2 failed on the motion of no length from it.
RESIDUE_START = np.array([0.4102162941092399, 0.6763936303329621, 0.0874593916891309, 2.174995456480071,
                          -0.7885943592661968, 0.4233310523929192, 0.5750631973974519])
RESIDUE_TARGET = np.array([0.41021629410924, 0.6763936303329622, 0.08745939168913074, 2.174995456480071,
                           -0.7885943592661968, 0.4233310523929192, 0.5750631973974518])
RESIDUE_V0 = np.array([0.0, -5.551115123125783e-17, 2.220446049250313e-16, 0.0, 0.0, 0.0, 0.0])


def test_a_motion_of_no_length_from_a_start_with_rounding_residue_is_planned():
    parameters = InputParameter(7)
    parameters.current_position, parameters.current_velocity = RESIDUE_START, RESIDUE_V0
    parameters.target_position = RESIDUE_TARGET
    parameters.max_velocity, parameters.max_acceleration, parameters.max_jerk = V_MAX, A_MAX, J_MAX
    with pytest.raises(RuckigError, match="error in step 2"):
        Ruckig(7).calculate(parameters, Trajectory(7))  # ruckig alone, as plan_through called it before
    trajectory = plan_through(RESIDUE_TARGET[None], RESIDUE_START, v0=RESIDUE_V0)
    assert trajectory.duration < 1e-6
    q, v, a = trajectory.sample(trajectory.duration)
    np.testing.assert_array_equal(q, RESIDUE_TARGET)
    np.testing.assert_array_equal(np.concatenate((v, a)), 0.0)


def test_every_motion_ends_exactly_at_rest_on_its_waypoint():
    targets = np.stack((HOME + 0.3, HOME - 0.2))
    trajectory = plan_through(targets, HOME, v0=_with(0, 0.2, np.zeros(7)))
    for start, target in zip([*trajectory.start_times[1:], trajectory.duration], targets):
        node = int(np.searchsorted(trajectory.times, start))
        np.testing.assert_array_equal(trajectory.positions[node], target)
        np.testing.assert_array_equal(np.concatenate((trajectory.velocities[node], trajectory.accelerations[node])), 0.0)


def test_a_start_on_a_joint_limit_within_the_overshoot_tolerance_is_taken_and_beyond_it_refused():
    from s4g_drake.motion.trajectory import OVERSHOOT_TOLERANCE

    on_limit = _with(0, ARM.joint_lower[0] - OVERSHOOT_TOLERANCE / 2)
    trajectory = plan_through((on_limit + 0.1)[None], on_limit)
    np.testing.assert_array_equal(trajectory.sample(trajectory.duration)[0], on_limit + 0.1)
    with pytest.raises(ValueError, match="q0: joint_1 = .* rad is outside its limits"):
        plan_through(HOME[None], _with(0, ARM.joint_lower[0] - 2 * OVERSHOOT_TOLERANCE))


def test_a_ruckig_failure_is_a_value_error():
    broken = dataclasses.replace(ARM, jerk_limits=(-1.0,) * 7)
    with pytest.raises(ValueError, match="ruckig rejected the motion to"):
        plan_through((HOME + 0.1)[None], HOME, spec=broken)


def _outputs(system: JointTrajectorySource, context) -> tuple[np.ndarray, np.ndarray, float, int]:
    """(q, v, done, command_id) from the system's output ports."""
    state = system.get_desired_state_output_port().Eval(context)
    done = system.get_done_output_port().Eval(context)[0]
    command_id = system.get_command_id_output_port().Eval(context)[0]
    return state[:7], state[7:], done, int(command_id)


def _simulator(system: JointTrajectorySource) -> Simulator:
    simulator = Simulator(system)
    simulator.Initialize()
    return simulator


def test_without_a_command_it_holds_initial_q():
    initial = HOME + 0.1
    system = JointTrajectorySource(initial_q=initial)
    simulator = _simulator(system)
    for time in (0.0, 0.5, 2.0):
        simulator.AdvanceTo(time)
        q, v, done, command_id = _outputs(system, simulator.get_context())
        np.testing.assert_array_equal(q, initial)
        np.testing.assert_array_equal(v, 0.0)
        assert done == 1.0 and command_id == -1
    default = JointTrajectorySource()
    np.testing.assert_array_equal(_outputs(default, default.CreateDefaultContext())[0], HOME)


def test_outputs_do_not_feed_through_from_the_command():
    system = JointTrajectorySource()
    assert not any(system.HasDirectFeedthrough(0, output) for output in range(system.num_output_ports()))


def test_a_command_drives_the_desired_state_to_its_target_and_signals_done():
    system = JointTrajectorySource()
    simulator = _simulator(system)
    context = simulator.get_mutable_context()
    target = HOME + np.array([0.4, -0.3, 0.2, -0.4, 0.3, -0.2, 0.1])
    system.get_command_input_port().FixValue(context, JointCommand(7, target[None]))
    duration = plan_through(target[None], HOME).duration
    simulator.AdvanceTo(duration / 2)
    q, v, done, command_id = _outputs(system, context)
    assert done == 0.0 and command_id == 7 and np.max(np.abs(v)) > 0.1
    simulator.AdvanceTo(duration + 0.01)
    q, v, done, command_id = _outputs(system, context)
    np.testing.assert_allclose(q, target, atol=1e-9)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    assert done == 1.0 and command_id == 7


def test_a_slower_command_follows_the_same_path_in_proportion_more_time():
    system = JointTrajectorySource()
    simulator = _simulator(system)
    context = simulator.get_mutable_context()
    target = HOME + np.array([0.4, -0.3, 0.2, -0.4, 0.3, -0.2, 0.1])
    full = plan_through(target[None], HOME)
    system.get_command_input_port().FixValue(context, JointCommand(3, target[None], speed=0.5))
    simulator.AdvanceTo(0.8 * full.duration)
    q, _, done, _ = _outputs(system, context)
    np.testing.assert_allclose(q, full.sample(0.4 * full.duration)[0], atol=1e-9)
    simulator.AdvanceTo(2 * full.duration - 0.01)
    assert _outputs(system, context)[2] == 0.0
    simulator.AdvanceTo(2 * full.duration + 0.01)
    assert _outputs(system, context)[2] == 1.0


@pytest.mark.parametrize("speed", [0.0, -0.5, 1.5])
def test_a_speed_outside_zero_to_one_is_refused(speed):
    with pytest.raises(ValueError, match="speed must be in"):
        ARM.slowed(speed)


def test_a_new_command_mid_motion_takes_over_smoothly_and_the_same_id_is_ignored():
    system = JointTrajectorySource()
    simulator = _simulator(system)
    context = simulator.get_mutable_context()
    command = system.get_command_input_port()
    first = HOME + np.array([0.6, 0.4, -0.5, -0.5, 0.6, 0.4, -0.3])
    second = HOME + np.array([-0.3, -0.2, 0.3, 0.2, -0.4, -0.3, 0.2])  # back the other way
    command.FixValue(context, JointCommand(1, first[None]))
    dt, switch = 0.005, 1.0
    times = np.arange(dt, switch + 6.0, dt)
    velocities, switched = [], False
    for time in times:
        if time > switch and not switched:
            moving = velocities[-1]
            command.FixValue(context, JointCommand(2, second[None]))
            switched = True
        simulator.AdvanceTo(time)
        velocities.append(_outputs(system, context)[1])
    assert np.max(np.abs(moving)) > 0.2  # the switch happens at speed
    # a velocity jump at the switch would show as a difference quotient far above the limit
    assert np.all(np.abs(np.diff(velocities, axis=0)) / dt <= A_MAX * (1 + SLACK))
    q, v, done, command_id = _outputs(system, context)
    np.testing.assert_allclose(q, second, atol=1e-9)
    assert done == 1.0 and command_id == 2
    command.FixValue(context, JointCommand(2, first[None]))
    simulator.AdvanceTo(times[-1] + 1.0)
    np.testing.assert_allclose(_outputs(system, context)[0], second, atol=1e-9)


def test_a_slower_command_mid_motion_brakes_then_follows_at_its_speed():
    """Through the ports: a speed-0.3 command issued mid full-speed motion reaches its target, its
    velocity changing no faster than the arm's acceleration limit."""
    system = JointTrajectorySource()
    simulator = _simulator(system)
    context = simulator.get_mutable_context()
    command = system.get_command_input_port()
    command.FixValue(context, JointCommand(1, (HOME + np.array([1.2, 0.8, -0.9, -0.7, 1.4, -0.9, 1.2]))[None]))
    dt, velocities = 0.005, []
    for time in np.arange(dt, 0.4, dt):
        simulator.AdvanceTo(time)
        velocities.append(_outputs(system, context)[1])
    assert np.any(np.abs(velocities[-1]) > np.array(ARM.slowed(0.3).velocity_limits))
    second = SLOWED_TARGET
    command.FixValue(context, JointCommand(2, second[None], speed=0.3))
    for time in np.arange(0.4, 40.0, dt):
        simulator.AdvanceTo(time)
        velocities.append(_outputs(system, context)[1])
    assert np.all(np.abs(np.diff(velocities, axis=0)) / dt <= A_MAX * (1 + SLACK))
    q, _, done, command_id = _outputs(system, context)
    np.testing.assert_allclose(q, second, atol=1e-9)
    assert done == 1.0 and command_id == 2


class _LateCommand(LeafSystem):
    """A planner-like source: every 50 ms it updates its command, which moves to ``target`` from t = 0.1 s."""

    def __init__(self, target: np.ndarray):
        super().__init__()
        self._state = self.DeclareAbstractState(AbstractValue.Make(JointCommand(NO_COMMAND, HOME[None])))
        self.DeclareStateOutputPort("command", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(0.05, 0.0, self._update)
        self._target = target

    def _update(self, context, state) -> None:
        if context.get_time() >= 0.1 - 1e-12:
            state.get_mutable_abstract_state(self._state).set_value(JointCommand(1, self._target[None]))


def _desired_after(end: float, pieces: np.ndarray, period: float) -> np.ndarray:
    """The desired state at ``end`` of a source fed by `_LateCommand`, simulated to each time in ``pieces`` first."""
    builder = DiagramBuilder()
    source = builder.AddSystem(JointTrajectorySource(period=period))
    late = builder.AddSystem(_LateCommand(HOME + 0.3))
    builder.Connect(late.get_output_port(), source.get_command_input_port())
    simulator = Simulator(builder.Build())
    for time in (*pieces, end):
        simulator.AdvanceTo(time)
    return source.get_desired_state_output_port().Eval(source.GetMyContextFromRoot(simulator.get_context()))


def test_the_simulators_step_boundaries_do_not_change_the_motion():
    # a visualizer's publishes or a caller's AdvanceTo pieces add step boundaries; the motion must not see them
    end = 0.4
    plain = _desired_after(end, np.array([]), period=0.006)
    pieced = _desired_after(end, np.arange(0.0007, end, 0.0013), period=0.006)
    np.testing.assert_array_equal(pieced, plain)
    assert np.max(np.abs(plain[7:])) > 0.1  # mid-motion, where a shifted start would show


def test_a_command_is_taken_at_the_first_period_after_it_is_issued():
    full = plan_through((HOME + 0.3)[None], HOME)
    end = 0.4
    taken = 0.102  # the 50 ms source issues at 0.1 s; the 6 ms source reads it at its next update
    np.testing.assert_allclose(_desired_after(end, np.array([]), period=0.006)[:7], full.sample(end - taken)[0], atol=1e-12)


def test_a_period_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="period must be > 0 s"):
        JointTrajectorySource(period=0.0)


def test_a_bad_command_raises_from_the_simulation():
    system = JointTrajectorySource()
    simulator = _simulator(system)
    system.get_command_input_port().FixValue(simulator.get_mutable_context(), JointCommand(1, _with(1, 3.0)[None]))
    with pytest.raises(ValueError, match="joint_2 = 3 rad is outside its limits"):
        simulator.AdvanceTo(0.1)


def test_an_initial_q_outside_the_limits_is_rejected():
    with pytest.raises(ValueError, match="initial_q must be 7 joint positions within the limits"):
        JointTrajectorySource(initial_q=_with(1, 3.0))


def test_the_arm_follows_a_commanded_motion_in_a_plant():
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(time_step=0.006))
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    (arm,) = Parser(plant).AddModels(str(ARM_SDF_PATH))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm))
    plant.Finalize()
    source = builder.AddSystem(JointTrajectorySource())
    target = HOME + np.array([0.3, 0.2, -0.2, -0.3, 0.2, -0.2, 0.2])
    command = builder.AddSystem(ConstantValueSource(AbstractValue.Make(JointCommand(3, target[None]))))
    builder.Connect(command.get_output_port(), source.get_command_input_port())
    builder.Connect(source.get_desired_state_output_port(), plant.get_desired_state_input_port(arm))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant_context = plant.GetMyContextFromRoot(simulator.get_mutable_context())
    plant.SetPositions(plant_context, arm, HOME)
    simulator.AdvanceTo(plan_through(target[None], HOME).duration + 1.0)
    source_context = source.GetMyContextFromRoot(simulator.get_context())
    assert source.get_done_output_port().Eval(source_context)[0] == 1.0
    # ArmSpec sizes the PD gains to hold any pose against gravity within 1°
    np.testing.assert_allclose(plant.GetPositions(plant_context, arm), target, atol=np.radians(1.0))


LEAK_SCRIPT = """
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource
from s4g_drake.systems.joint_trajectory import JointCommand, JointTrajectorySource
from s4g_drake.world.arm import ARM

builder = DiagramBuilder()
source = builder.AddSystem(JointTrajectorySource())
target = np.array(ARM.home) + 0.2
command = builder.AddSystem(ConstantValueSource(AbstractValue.Make(JointCommand(1, target[None]))))
builder.Connect(command.get_output_port(), source.get_command_input_port())
simulator = Simulator(builder.Build())
simulator.AdvanceTo(5.0)
assert source.get_done_output_port().Eval(source.GetMyContextFromRoot(simulator.get_context()))[0] == 1.0
source.simulator = simulator  # a cycle through C++: like a full clearing run, the state lives until exit
"""


def test_a_simulation_leaves_no_ruckig_object_for_nanobind_to_report_at_exit():
    script = [sys.executable, "-c", LEAK_SCRIPT]
    repository = Path(__file__).parents[1]
    run = subprocess.run(script, check=False, capture_output=True, text=True, timeout=120, cwd=repository)
    assert run.returncode == 0, run.stderr
    assert "leaked" not in run.stderr, run.stderr
