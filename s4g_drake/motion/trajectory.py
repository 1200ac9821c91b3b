"""Jerk-limited, time-optimal joint motion through waypoints, timed by ruckig.

The open-source ruckig plans one state-to-state motion at a time (intermediate waypoints are a
Ruckig Pro feature), so a path through K waypoints is K segments, each ending at rest on its
waypoint. Every segment is time-optimal under the arm's velocity, acceleration and jerk limits,
with all joints synchronised to finish together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from s4g_drake.arm import ARM, ArmSpec

OVERSHOOT_TOLERANCE = 1e-9  # rad: ruckig's rounding at a waypoint on a joint limit is no overshoot


@dataclass(frozen=True)
class JointTrajectory:
    """Ruckig segments played back to back: segment i runs from ``start_times[i]`` (s, first 0).

    Immutable, so a deep copy is the object itself: Drake deep-copies abstract state, and ruckig
    trajectories cannot be copied.
    """

    segments: tuple[Trajectory, ...]
    start_times: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.segments or len(self.segments) != len(self.start_times):
            raise ValueError(
                f"JointTrajectory: need one start time per segment and at least one segment, "
                f"got {len(self.segments)} segments and {len(self.start_times)} start times"
            )

    def __deepcopy__(self, memo: dict) -> JointTrajectory:
        return self

    @property
    def duration(self) -> float:
        """Time from the start to the end state (s)."""
        return self.start_times[-1] + self.segments[-1].duration

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions, velocities and accelerations at time ``t``; the start state before 0,
        the end state after ``duration``."""
        index = max(int(np.searchsorted(self.start_times, t, side="right")) - 1, 0)
        segment = self.segments[index]
        local = min(max(t - self.start_times[index], 0.0), segment.duration)
        q, v, a = segment.at_time(local)
        return np.array(q), np.array(v), np.array(a)


def plan_through(
    waypoints: np.ndarray,
    q0: np.ndarray,
    v0: np.ndarray | None = None,
    a0: np.ndarray | None = None,
    spec: ArmSpec = ARM,
) -> JointTrajectory:
    """Time a motion from the state (q0, v0, a0) through each of the (K, n) ``waypoints`` in turn.

    The arm comes to rest at every waypoint: the open-source ruckig has no intermediate
    waypoints, so each waypoint ends its own segment. The start may be moving (v0, a0 default
    to rest), so a new motion can take over smoothly from one in progress; ruckig brakes first
    if the start exceeds a limit. Raises ValueError on a wrong shape, a non-finite number, a
    waypoint or q0 outside the joint limits, a moving start that would carry a joint past its
    limit, or a ruckig failure.
    """
    n = len(spec.joint_lower)
    targets = _waypoints(waypoints, n)
    state = tuple(_state_vector(value, n, name) for value, name in ((q0, "q0"), (v0, "v0"), (a0, "a0")))
    _check_within_limits(state[0], "q0", spec)
    for k, target in enumerate(targets):
        _check_within_limits(target, f"waypoint {k}", spec)
    ruckig = Ruckig(n)
    segments = []
    for target in targets:
        segments.append(_segment(ruckig, state, target, spec))
        state = (target, np.zeros(n), np.zeros(n))
    starts = np.concatenate(([0.0], np.cumsum([segment.duration for segment in segments[:-1]])))
    return JointTrajectory(tuple(segments), tuple(starts.tolist()))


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


def _segment(
    ruckig: Ruckig, start: tuple[np.ndarray, np.ndarray, np.ndarray], target: np.ndarray, spec: ArmSpec
) -> Trajectory:
    """The time-optimal ruckig trajectory from ``start`` (q, v, a) to rest at ``target``."""
    parameters = InputParameter(len(target))
    parameters.current_position, parameters.current_velocity, parameters.current_acceleration = start
    parameters.target_position = target
    parameters.max_velocity = spec.velocity_limits
    parameters.max_acceleration = spec.acceleration_limits
    parameters.max_jerk = spec.jerk_limits
    trajectory = Trajectory(len(target))
    motion = f"the motion to {np.round(target, 4).tolist()}"
    try:
        result = ruckig.calculate(parameters, trajectory)
    except RuckigError as error:
        raise ValueError(f"plan_through: ruckig rejected {motion}: {error}") from error
    if result != Result.Working:
        raise ValueError(f"plan_through: ruckig failed on {motion}: {result}")
    lowest = np.array([extremum.min for extremum in trajectory.position_extrema])
    highest = np.array([extremum.max for extremum in trajectory.position_extrema])
    for bound in (lowest, highest):
        _check_within_limits(bound, f"{motion} overshoots", spec, OVERSHOOT_TOLERANCE)
    return trajectory
