"""Jerk-limited, time-optimal joint motion through waypoints, timed by ruckig.

The open-source ruckig plans one state-to-state motion at a time (intermediate waypoints are a
Ruckig Pro feature), so a path through K waypoints is K segments, each ending at rest on its
waypoint. Every segment is time-optimal under the arm's velocity, acceleration and jerk limits,
with all joints phase-synchronised: they start, brake and finish together, so a segment from rest to
rest is a straight line in joint space, the line `ReachabilityChecker.motion_is_clear` checks.

A ruckig profile has constant jerk between its phase switches, so the trajectory is stored as
plain numpy data: the exact (q, v, a) at every switch of any joint, from which a constant-jerk
Taylor step reproduces it exactly in between. No ruckig object outlives `plan_through`: one
still alive at exit (pydrake keeps a Python system's state until then) makes nanobind, ruckig's
binding, print a leak report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from s4g_drake.world.arm import ARM, ArmSpec

OVERSHOOT_TOLERANCE = 1e-9  # rad: ruckig's rounding at a waypoint on a joint limit is no overshoot
RESIDUE = 1e-12  # rad/s, rad/s²: a start's velocity or acceleration below this is rounding, taken as 0
MIN_PIECE = 1e-9  # s: jerk switches closer than this (float rounding across joints) share one node


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """Piecewise constant-jerk joint motion through nodes (M of them, the first at 0 s, the last
    at ``duration``) with exact states ``positions``, ``velocities``, ``accelerations`` (M, n);
    segment i (to waypoint i) starts at ``start_times[i]``.

    Immutable (read-only arrays), so a deep copy is the object itself: Drake deep-copies
    abstract state at every simulator step, and the arrays need no copying.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    start_times: tuple[float, ...]
    _taylor: np.ndarray = field(init=False, repr=False)  # (M, 4, n): q, v, a, jerk on to the next node

    def __post_init__(self) -> None:
        times = _read_only(self.times)
        states = [_read_only(getattr(self, name)) for name in ("positions", "velocities", "accelerations")]
        if times.ndim != 1 or times.size == 0 or times[0] != 0.0 or np.any(np.diff(times) <= 0.0):
            raise ValueError(f"JointTrajectory: times must increase strictly from 0, got {times}")
        if any(state.ndim != 2 or state.shape != states[0].shape or len(state) != times.size for state in states):
            raise ValueError(f"JointTrajectory: need one (q, v, a) row per time, got {[s.shape for s in states]}")
        if not self.start_times or self.start_times[0] != 0.0:
            raise ValueError(f"JointTrajectory: start_times must begin at 0, got {self.start_times}")
        jerks = np.zeros_like(states[2])
        jerks[:-1] = np.diff(states[2], axis=0) / np.diff(times)[:, None]
        for name, array in zip(("times", "positions", "velocities", "accelerations"), (times, *states)):
            object.__setattr__(self, name, array)
        object.__setattr__(self, "_taylor", _read_only(np.stack((*states, jerks), axis=1)))

    def __deepcopy__(self, memo: dict) -> JointTrajectory:
        return self

    @property
    def duration(self) -> float:
        """Time from the start to the end state (s)."""
        return float(self.times[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions, velocities and accelerations at time ``t``; the start state before 0,
        the end state after ``duration``. Exact: a constant-jerk step from the node before ``t``."""
        t = min(max(t, 0.0), self.duration)
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        h = t - self.times[k]
        steps = np.array([[1.0, h, h * h / 2, h**3 / 6], [0.0, 1.0, h, h * h / 2], [0.0, 0.0, 1.0, h]])
        q, v, a = steps @ self._taylor[k]
        return q, v, a


def _read_only(values: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``values``."""
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


class _Segment(NamedTuple):
    """One ruckig motion as plain data: its nodes (times from its start, states (M, 3, n) of
    rows q, v, a) and each joint's lowest and highest position."""

    times: np.ndarray
    states: np.ndarray
    lowest: np.ndarray
    highest: np.ndarray


def plan_through(
    waypoints: np.ndarray,
    q0: np.ndarray,
    v0: np.ndarray | None = None,
    a0: np.ndarray | None = None,
    spec: ArmSpec = ARM,
    brake_spec: ArmSpec | None = None,
) -> JointTrajectory:
    """Time a motion from the state (q0, v0, a0) through each of the (K, n) ``waypoints`` in turn.

    The arm comes to rest at every waypoint: the open-source ruckig has no intermediate
    waypoints, so each waypoint ends its own segment. The start may be moving (v0, a0 default
    to rest), so a new motion can take over smoothly from one in progress; ruckig brakes first
    if the start exceeds a limit. Given ``brake_spec`` (the limits the start was moving under), a
    start faster than ``spec`` allows (a slowed motion taking over from a quicker one) instead
    brakes to rest under ``brake_spec`` first: ruckig's own brake under limits several times lower
    can swing a joint tens of radians past its target. A start's velocities and accelerations below
    RESIDUE are rounding and taken as 0 (ruckig fails on a motion of no length from such a start),
    and a q0 up to OVERSHOOT_TOLERANCE outside a limit, where a motion that ended on the limit can
    leave it, is taken. Raises ValueError on a wrong shape, a non-finite number, a waypoint or q0
    outside the joint limits, a moving start that would carry a joint past its limit, or a ruckig
    failure.
    """
    n = len(spec.joint_lower)
    targets = _waypoints(waypoints, n)
    state = tuple(_state_vector(value, n, name) for value, name in ((q0, "q0"), (v0, "v0"), (a0, "a0")))
    state = (state[0], *(np.where(np.abs(x) < RESIDUE, 0.0, x) for x in state[1:]))
    _check_within_limits(state[0], "q0", spec, OVERSHOOT_TOLERANCE)
    for k, target in enumerate(targets):
        _check_within_limits(target, f"waypoint {k}", spec)
    segments = []
    if brake_spec is not None and _exceeds(state, spec):
        segments.append(_segment(state, None, brake_spec))
        state = (segments[-1].states[-1, 0], np.zeros(n), np.zeros(n))
    for target in targets:
        segments.append(_segment(state, target, spec))
        state = (target, np.zeros(n), np.zeros(n))
    return _joined(segments)


def _waypoints(waypoints: np.ndarray, n: int) -> np.ndarray:
    """The waypoints as a finite float (K >= 1, n) array."""
    targets = np.asarray(waypoints, dtype=float)
    if targets.ndim != 2 or targets.shape[0] == 0 or targets.shape[1] != n:
        raise ValueError(f"plan_through: waypoints must have shape (K >= 1, {n}), got {targets.shape}")
    _check_finite(targets, "waypoints")
    return targets


def _state_vector(value: np.ndarray | None, n: int, name: str) -> np.ndarray:
    """``value`` as a finite float (n,) vector; None means zeros."""
    vector = np.zeros(n) if value is None else np.asarray(value, dtype=float)
    if vector.shape != (n,):
        raise ValueError(f"plan_through: {name} must have shape ({n},), got {vector.shape}")
    _check_finite(vector, name)
    return vector


def _check_finite(values: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(values)):
        raise ValueError(f"plan_through: {name} must be finite, got {values.tolist()}")


def _check_within_limits(q: np.ndarray, what: str, spec: ArmSpec, tolerance: float = 0.0) -> None:
    """Raise naming the first joint of ``q`` outside [joint_lower, joint_upper] (± tolerance)."""
    lower, upper = np.array(spec.joint_lower), np.array(spec.joint_upper)
    outside = np.flatnonzero((q < lower - tolerance) | (q > upper + tolerance))
    if outside.size:
        j = outside[0]
        raise ValueError(
            f"plan_through: {what}: {spec.joint_names[j]} = {q[j]:.6g} rad is outside its limits "
            f"[{lower[j]:.6g}, {upper[j]:.6g}]"
        )


def _segment(start: tuple[np.ndarray, np.ndarray, np.ndarray], target: np.ndarray | None, spec: ArmSpec) -> _Segment:
    """The time-optimal motion from ``start`` (q, v, a) to rest at ``target`` (None: the stop to rest
    wherever it ends), checked for overshoot."""
    motion = "the brake to rest" if target is None else f"the motion to {np.round(target, 4).tolist()}"
    segment, failure = _ruckig_segment(start, target, spec, motion)
    if segment is None:
        raise ValueError(f"plan_through: {failure}")
    for bound in (segment.lowest, segment.highest):
        _check_within_limits(bound, f"{motion} overshoots", spec, OVERSHOOT_TOLERANCE)
    return segment


def _exceeds(state: tuple[np.ndarray, np.ndarray, np.ndarray], spec: ArmSpec) -> bool:
    """Whether the state's velocity or acceleration is beyond ``spec``'s limits on some joint."""
    _, v, a = state
    return bool(np.any(np.abs(v) > spec.velocity_limits) or np.any(np.abs(a) > spec.acceleration_limits))


def _ruckig_segment(
    start: tuple[np.ndarray, np.ndarray, np.ndarray], target: np.ndarray | None, spec: ArmSpec, motion: str
) -> tuple[_Segment | None, str]:
    """Ruckig's motion from ``start`` to rest at ``target`` (None: to rest anywhere, through ruckig's
    velocity interface) as plain data, or None and why not.

    It returns rather than raises a failure, since a traceback would keep this frame's ruckig
    objects alive; they all die when it returns.
    """
    n = len(start[0])
    parameters = InputParameter(n)
    parameters.current_position, parameters.current_velocity, parameters.current_acceleration = start
    if target is None:
        parameters.control_interface = ControlInterface.Velocity
        parameters.target_velocity, parameters.target_acceleration = np.zeros(n), np.zeros(n)
    else:
        parameters.target_position = target
    parameters.max_velocity = spec.velocity_limits
    parameters.max_acceleration = spec.acceleration_limits
    parameters.max_jerk = spec.jerk_limits
    parameters.synchronization = Synchronization.Phase
    trajectory = Trajectory(n)
    try:
        result = Ruckig(n).calculate(parameters, trajectory)
    except RuckigError as error:
        return None, f"ruckig rejected {motion}: {error}"
    if result != Result.Working:
        return None, f"ruckig failed on {motion}: {result}"
    times = _switch_times(trajectory)
    states = np.array([trajectory.at_time(t) for t in times])
    if target is not None:  # the motion ends at rest on its target, without ruckig's rounding
        states[-1] = (target, np.zeros(n), np.zeros(n))
    extrema = np.array([(extremum.min, extremum.max) for extremum in trajectory.position_extrema])
    return _Segment(times, states, extrema[:, 0], extrema[:, 1]), ""


def _switch_times(trajectory: Trajectory) -> np.ndarray:
    """0, the duration and every time between where some joint's jerk switches, sorted.

    Each joint's profile is an optional two-phase brake, then seven phases of constant jerk.
    """
    (profiles,) = trajectory.profiles  # one section: no intermediate waypoints
    duration = trajectory.duration
    switches = np.concatenate([np.cumsum([*profile.brake.t, *profile.t]) for profile in profiles])
    inner = np.unique(switches[(switches > MIN_PIECE) & (switches < duration - MIN_PIECE)])
    inner = inner[np.diff(inner, prepend=-np.inf) > MIN_PIECE]
    return np.unique(np.concatenate(([0.0], inner, [duration])))


def _joined(segments: list[_Segment]) -> JointTrajectory:
    """The segments back to back; each one's end node gives way to the next one's start."""
    durations = [segment.times[-1] for segment in segments]
    starts = np.concatenate(([0.0], np.cumsum(durations[:-1])))
    last = len(segments) - 1
    kept = [slice(None) if i == last else slice(-1) for i in range(len(segments))]
    times = np.concatenate([start + segment.times[keep] for start, segment, keep in zip(starts, segments, kept)])
    states = np.concatenate([segment.states[keep] for segment, keep in zip(segments, kept)])
    return JointTrajectory(times, states[:, 0], states[:, 1], states[:, 2], tuple(starts.tolist()))
