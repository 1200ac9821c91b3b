"""JointTrajectorySource: the arm's ruckig-timed motion to commanded waypoints, as a Drake LeafSystem."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, EventStatus, InputPort, LeafSystem, OutputPort, State

from s4g_drake.motion.trajectory import JointTrajectory, plan_through
from s4g_drake.systems.ports import eval_as
from s4g_drake.world.arm import ARM, ArmSpec

NO_COMMAND = -1
DEFAULT_PERIOD = 0.001  # s; a diagram with a discrete plant passes the plant's time step


@dataclass(frozen=True)
class JointCommand:
    """Move through ``waypoints`` (K, n) in turn, stopping at each; only a new ``id`` starts a motion.
    ``speed`` (0, 1] slows the motion along the same path (`ArmSpec.slowed`)."""

    id: int
    waypoints: np.ndarray
    speed: float = 1.0


@dataclass(frozen=True)
class _Motion:
    """The motion being executed: its command's id, trajectory and start time (s); none at first."""

    command_id: int = NO_COMMAND
    trajectory: JointTrajectory | None = None
    start_time: float = 0.0


class JointTrajectorySource(LeafSystem):
    """command (JointCommand) → desired_state (q, v: 2n), done (1), command_id (1).

    A command with a new id replaces the current motion, replanned from the current desired
    position, velocity and acceleration, so the switch is smooth even mid-motion; the same id
    again is ignored. The command is read by a periodic unrestricted update every ``period`` s
    (from t = 0), so when a motion starts depends on the command alone, not on where the
    simulator happens to step (a visualizer's publishes, a caller's AdvanceTo pieces). Given a
    discrete plant's time step, the reads coincide with its updates and add no steps. The
    outputs depend on time and state only (no feedthrough), so a planner may read ``done`` and
    write ``command`` without an algebraic loop. Before any command, or with ``command``
    unconnected, it holds ``initial_q`` (default: the arm's home) at rest, with done = 1 and
    command_id = -1. The command is type-checked when the update reads it (`ports.eval_as`).
    """

    def __init__(self, spec: ArmSpec = ARM, initial_q: Sequence[float] | None = None, period: float = DEFAULT_PERIOD):
        super().__init__()
        if not period > 0:
            raise ValueError(f"JointTrajectorySource: period must be > 0 s, got {period}")
        self.spec = spec
        n = len(spec.joint_lower)
        q = np.asarray(spec.home if initial_q is None else initial_q, dtype=float)
        if q.shape != (n,) or not np.all((q >= spec.joint_lower) & (q <= spec.joint_upper)):
            raise ValueError(f"JointTrajectorySource: initial_q must be {n} joint positions within the limits, got {q}")
        self._initial_q = q
        self.DeclareAbstractInputPort("command", AbstractValue.Make(JointCommand(NO_COMMAND, q[None])))
        self._motion = self.DeclareAbstractState(AbstractValue.Make(_Motion()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._follow_command)
        sources = {self.time_ticket(), self.all_state_ticket()}
        self.DeclareVectorOutputPort("desired_state", 2 * n, self._calc_desired_state, sources)
        self.DeclareVectorOutputPort("done", 1, self._calc_done, sources)
        self.DeclareVectorOutputPort("command_id", 1, self._calc_command_id, sources)

    def get_command_input_port(self) -> InputPort:
        return self.GetInputPort("command")

    def get_desired_state_output_port(self) -> OutputPort:
        return self.GetOutputPort("desired_state")

    def get_done_output_port(self) -> OutputPort:
        return self.GetOutputPort("done")

    def get_command_id_output_port(self) -> OutputPort:
        return self.GetOutputPort("command_id")

    def _current(self, context: Context) -> _Motion:
        return context.get_abstract_state(self._motion).get_value()

    def _desired(self, context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The desired (q, v, a) now: the current motion's, or initial_q at rest before any."""
        motion = self._current(context)
        if motion.trajectory is None:
            rest = np.zeros_like(self._initial_q)
            return self._initial_q, rest, rest
        return motion.trajectory.sample(context.get_time() - motion.start_time)

    def _follow_command(self, context: Context, state: State) -> EventStatus:
        """Start the commanded motion from the current desired state when the command's id is new."""
        port = self.get_command_input_port()
        if not port.HasValue(context):
            return EventStatus.DidNothing()
        command = eval_as(port, context, JointCommand)
        if command.id == self._current(context).command_id:
            return EventStatus.DidNothing()
        trajectory = plan_through(command.waypoints, *self._desired(context), spec=self.spec.slowed(command.speed),
                                  brake_spec=self.spec)
        motion = _Motion(command.id, trajectory, context.get_time())
        state.get_mutable_abstract_state(self._motion).set_value(motion)
        return EventStatus.Succeeded()

    def _calc_desired_state(self, context: Context, output: BasicVector) -> None:
        q, v, _ = self._desired(context)
        output.SetFromVector(np.concatenate((q, v)))

    def _calc_done(self, context: Context, output: BasicVector) -> None:
        motion = self._current(context)
        ended = motion.trajectory is None or context.get_time() >= motion.start_time + motion.trajectory.duration
        output.SetAtIndex(0, float(ended))

    def _calc_command_id(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self._current(context).command_id))
