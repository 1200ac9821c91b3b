"""BinPickingPlanner: the clearing state machine, as a LeafSystem with a timeout on every state.

    observe → detect → (select + IK filter) → approach → close → lift → carry → release → home → observe
                   └─ no executable grasp, twice in a row → (push plan) → push → stroke → home → observe

Perception, selection and the IK filter are the systems upstream of the `proposal`, `selection` and
`plan` inputs; the planner asks for a detection through `request`, reads the three once the proposal
for that request arrives, and commands the arm (`arm_command`, a JointCommand for the ruckig source)
and the gripper (`gripper_command`, finger desired state). Outcomes are judged from the simulated
world (`body_poses`): an attempt succeeds when its object lies in the drop-off bin after release.
Failures are classified (`records.FAILURE_KINDS`). Every state has a timeout that ends the attempt as a
failure and sends the arm home, so the planner never hangs.

`max_attempts` counts executed attempts, the paper's attempts: a detection that yields no grasp or no
reachable one (`records.IDLE_KINDS`) is logged but spends none, and `max_idle` such detections in a row end the
round, since the scene gives this method nothing more (each observation draws new sensor noise).

Pushing (`max_pushes` > 0, the `push` input connected to a PushPlanner): a detection without an
executable grasp is logged, and when the round has pushes left and the push input offers a reachable
push, the closed hand pushes one object aside (the push phase, s4g_drake.motion.push) and goes home to
observe again. It pushes on the `push_after`-th such detection in a row (PUSH_AFTER, 2), not the first: each
observation draws new sensor noise, and in the oracle's seed 0 without pushes, 3 of the 6 first detections
without an executable grasp were followed by one with it (docs/benchmarks.md), where a push spends 8-11 s.
Each push is its own record (`kind` "push": `pushed`, or `push_failed` with its cause,
with the hand's start and end and its target); pushes spend no attempt, and a push breaks a run of
idle detections, so a round still ends after `max_idle` detections in a row with neither an executable
grasp nor a push between them.

`failed_grasps` (K, 4, 4) lists the grasps this planner executed that closed on nothing or did not lift
their object (UNLIFTED): the selector leaves out grasps that NMS would call the same as one of them, so a
round does not spend its attempts on one grasp that the simulated world has already refused.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, InputPort, LeafSystem, OutputPort, State

from s4g_drake.clearing.records import (
    GRASP,
    LOST_CAUSES,
    NOT_LIFTED,
    PUSH_FAILED,
    PUSH_KIND,
    PUSHED,
    UNLIFTED,
    AttemptRecord,
    executed_count,
    push_count,
    trailing_idle,
)
from s4g_drake.grasping.selection import EMPTY_SELECTION, Selection
from s4g_drake.motion.reachability import GraspPlan, PushPlan
from s4g_drake.motion.push import TOP, PushHistory
from s4g_drake.systems.joint_trajectory import NO_COMMAND, JointCommand
from s4g_drake.systems.perception import Proposal
from s4g_drake.systems.ports import eval_as
from s4g_drake.systems.push_planner import NO_PUSH, PushResult
from s4g_drake.systems.reachability_filter import NO_SELECTION, FilterResult
from s4g_drake.world.config import BinConfig
from s4g_drake.world.geometry import SYMMETRY_FLIP
from s4g_drake.world.gripper import GRIPPER

MAX_IDLE = 3
MAX_PUSHES = 5  # pushes a round may make (the clearing's default)
PUSH_AFTER = 2  # detections without an executable grasp in a row before a push (the module docstring)
HELD_RADIUS = 0.15  # m: an object whose origin is this near the grasp frame is still in the hand (objects ≤ 0.2 m across)
RIM_MARGIN = 0.05  # m beyond the drop-off bin's walls where a released object may still be falling in (on the rim, say)
OBSERVE, DETECT, APPROACH, CLOSE, LIFT, CARRY, RELEASE, RETURN, DONE, PUSH, STROKE = (
    "observe", "detect", "approach", "close", "lift", "carry", "release", "return", "done", "push", "stroke")


@dataclass(frozen=True)
class PlannerTiming:
    """Seconds of simulated time the planner waits, and the timeouts of each state; `carry_speed`, the
    fraction of the arm's limits a carry moves at (`ArmSpec.slowed`), as a robot slows with a payload:
    carries and releases lost 12 of the oracle's 145 attempts in the reports at full speed, and a replayed
    drop held at 0.6 (docs/benchmarks.md). `arrival_tolerance` (mm, degrees) and `arrival_timeout` (s):
    how near the grasp the hand must be before closing, and the longest wait for it (`_arrived`). A
    released object is judged `release_time` after the hand opens, or, while it is still over the drop-off
    bin or on its rim (in the hand, falling, rolling off a wall's top), up to `release_timeout`."""

    period: float = 0.05
    observe_settle: float = 0.3
    close_time: float = 0.8
    min_close_time: float = 0.3
    stopped_speed: float = 0.002
    release_time: float = 0.8
    release_timeout: float = 3.0
    motion_timeout: float = 25.0
    detect_timeout: float = 2.0
    empty_opening: float = 0.004
    lifted_height: float = 0.04
    knocked_distance: float = 0.03
    carry_speed: float = 0.6
    push_speed: float = 0.3
    arrival_tolerance: tuple[float, float] = (0.2, 0.3)
    arrival_timeout: float = 0.5


def _grasp_poses(records: list[AttemptRecord]) -> np.ndarray:
    """The records' grasp poses, (K, 4, 4)."""
    return np.array([r.grasp_pose for r in records], float).reshape(-1, 4, 4)


def _in_cone(selection: Selection, result: FilterResult) -> bool | None:
    """Whether the planned grasp is in the selection's friction-cone tier (None without tiers or a plan;
    EMPTY_SELECTION has no tiers)."""
    if selection.preferred is None or result.plan is None:
        return None
    return result.index < selection.preferred


def _nested(matrix: np.ndarray) -> tuple:
    return tuple(map(tuple, matrix.tolist()))


@dataclass(frozen=True)
class _Attempt:
    """The attempt in progress."""

    start: float
    before: np.ndarray
    delivered_before: frozenset
    scene_poses: np.ndarray
    timing: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    unreachable: int = 0
    plan: GraspPlan | None = None
    target: int = -1
    knocked: bool = False
    repaired: bool = False
    hand_error: tuple[float, float] | None = None
    in_cone: bool | None = None
    carried: str = "dropped"
    allowance: float = 0.0
    push: PushPlan | None = None
    arrived: float | None = None


@dataclass(frozen=True)
class PlannerState:
    """Everything the planner remembers; immutable, so Drake's state copies are free."""

    mode: str = OBSERVE
    entered: float = 0.0
    request: int = 0
    command: JointCommand | None = None
    gripper_open: bool = True
    closed_at: float = 0.0
    attempt: _Attempt | None = None
    records: tuple[AttemptRecord, ...] = ()

    def __deepcopy__(self, memo: dict) -> PlannerState:
        return self


class BinPickingPlanner(LeafSystem):
    """The state machine of the module docstring.

    Inputs: body_poses (plant body poses), finger_state (gripper [q; v]), proposal (Proposal), selection
    (Selection), plan (FilterResult), trajectory_done (1), trajectory_id (1), push (PushResult; optional:
    unconnected, or `max_pushes` 0, the planner never pushes). Outputs: request (1), arm_command (JointCommand),
    gripper_command (finger desired state, 4), failed_grasps ((K, 4, 4), the module docstring), failed_repairs ((K, 4, 4),
    those of them that came from the selection's repair fallback, for the selector), push_history (PushHistory:
    where this round's pushes began and ended and which were drags, for the PushPlanner). `hand_frame` (body index, pose X_BG of the grasp frame in
    that body), when given, lets each record say how far the hand was from its grasp before closing.
    `q_dropoff` is one release configuration (7,) or several (k, 7): the carry goes to the n-th mod k,
    n the objects already in the drop-off bin, so they do not pile up on one spot. `object_names`, one
    per object body, go into every record (`AttemptRecord.scene_objects`). `max_pushes` bounds a round's
    pushes, and a push comes on the `push_after`-th detection in a row without an executable grasp (the
    module docstring; at most `max_idle`, where the round would end first). The Python-valued inputs
    (proposal, selection, plan, push) are type-checked when the update reads them (`ports.eval_as`); the others carry types pydrake checks itself.
    """

    def __init__(self, object_bodies: list[int], source_bin: BinConfig, dropoff_bin: BinConfig, q_home: np.ndarray,
                 q_dropoff: np.ndarray, max_attempts: int, timing: PlannerTiming = PlannerTiming(), max_idle: int = MAX_IDLE,
                 hand_frame: tuple[int, np.ndarray] | None = None, object_names: tuple[str, ...] = (), max_pushes: int = 0,
                 push_after: int = PUSH_AFTER):
        super().__init__()
        if object_names and len(object_names) != len(object_bodies):
            raise ValueError(f"BinPickingPlanner: {len(object_names)} object names for {len(object_bodies)} object bodies")
        self.object_bodies, self.source_bin, self.dropoff_bin = list(object_bodies), source_bin, dropoff_bin
        if max_pushes < 0:
            raise ValueError(f"BinPickingPlanner: max_pushes must be >= 0, got {max_pushes}")
        if max_pushes > 0 and not 1 <= push_after <= max_idle:
            raise ValueError(f"BinPickingPlanner: push_after must be in [1, max_idle = {max_idle}], got {push_after}")
        self.object_names, self.max_pushes, self.push_after = tuple(object_names), int(max_pushes), int(push_after)
        self.hand_frame = (int(hand_frame[0]), np.asarray(hand_frame[1], float)) if hand_frame is not None else None
        self.q_home, self.q_dropoff = np.asarray(q_home, float), np.atleast_2d(np.asarray(q_dropoff, float))
        self.max_attempts, self.max_idle, self.timing = int(max_attempts), int(max_idle), timing
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorInputPort("finger_state", 4)
        self.DeclareAbstractInputPort("proposal", AbstractValue.Make(Proposal()))
        self.DeclareAbstractInputPort("selection", AbstractValue.Make(EMPTY_SELECTION))
        self.DeclareAbstractInputPort("plan", AbstractValue.Make(NO_SELECTION))
        self.DeclareVectorInputPort("trajectory_done", 1)
        self.DeclareVectorInputPort("trajectory_id", 1)
        self.DeclareAbstractInputPort("push", AbstractValue.Make(NO_PUSH))
        self._state = self.DeclareAbstractState(AbstractValue.Make(PlannerState()))
        self.DeclareVectorOutputPort("request", 1, self._calc_request)
        self.DeclareAbstractOutputPort("arm_command", lambda: AbstractValue.Make(JointCommand(NO_COMMAND, self.q_home[None])), self._calc_arm)
        self.DeclareVectorOutputPort("gripper_command", 4, self._calc_gripper)
        self.DeclareAbstractOutputPort("failed_grasps", lambda: AbstractValue.Make(np.zeros((0, 4, 4))), self._calc_failed,
                                       {self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort("failed_repairs", lambda: AbstractValue.Make(np.zeros((0, 4, 4))),
                                       self._calc_failed_repairs, {self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort("push_history", lambda: AbstractValue.Make(PushHistory()), self._calc_push_history,
                                       {self.abstract_state_ticket(self._state)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(timing.period, 0.0, self._update)

    def get_body_poses_input_port(self) -> InputPort:
        return self.GetInputPort("body_poses")

    def get_finger_state_input_port(self) -> InputPort:
        return self.GetInputPort("finger_state")

    def get_proposal_input_port(self) -> InputPort:
        return self.GetInputPort("proposal")

    def get_selection_input_port(self) -> InputPort:
        return self.GetInputPort("selection")

    def get_plan_input_port(self) -> InputPort:
        return self.GetInputPort("plan")

    def get_trajectory_done_input_port(self) -> InputPort:
        return self.GetInputPort("trajectory_done")

    def get_trajectory_id_input_port(self) -> InputPort:
        return self.GetInputPort("trajectory_id")

    def get_push_input_port(self) -> InputPort:
        return self.GetInputPort("push")

    def get_request_output_port(self) -> OutputPort:
        return self.GetOutputPort("request")

    def get_arm_command_output_port(self) -> OutputPort:
        return self.GetOutputPort("arm_command")

    def get_gripper_command_output_port(self) -> OutputPort:
        return self.GetOutputPort("gripper_command")

    def get_failed_grasps_output_port(self) -> OutputPort:
        return self.GetOutputPort("failed_grasps")

    def get_failed_repairs_output_port(self) -> OutputPort:
        return self.GetOutputPort("failed_repairs")

    def get_push_history_output_port(self) -> OutputPort:
        return self.GetOutputPort("push_history")

    def planner_state(self, context: Context) -> PlannerState:
        return context.get_abstract_state(self._state).get_value()

    def set_planner_state(self, context: Context, value: PlannerState) -> None:
        """Replace the planner's state (a trial resumes its log after a simulation error)."""
        context.get_mutable_abstract_state(self._state).set_value(value)

    def _calc_request(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([self.planner_state(context).request])

    def _calc_arm(self, context: Context, output: AbstractValue) -> None:
        command = self.planner_state(context).command
        output.set_value(command if command is not None else JointCommand(NO_COMMAND, self.q_home[None]))

    def _calc_failed(self, context: Context, output: AbstractValue) -> None:
        output.set_value(_grasp_poses(self._unlifted(context)))

    def _calc_failed_repairs(self, context: Context, output: AbstractValue) -> None:
        output.set_value(_grasp_poses([r for r in self._unlifted(context) if r.repaired]))

    def _unlifted(self, context: Context) -> list[AttemptRecord]:
        """This round's grasp records that closed on nothing or lifted nothing."""
        return [r for r in self.planner_state(context).records if any(r.outcome == o and c in (None, r.cause) for o, c in UNLIFTED)]

    def _calc_push_history(self, context: Context, output: AbstractValue) -> None:
        """This round's pushes: the fingertips' start and end point of each push record, and its contact."""
        pushes = [r for r in self.planner_state(context).records if r.kind == PUSH_KIND]
        output.set_value(PushHistory([(r.push_start, r.push_end) for r in pushes], [r.push_contact == TOP for r in pushes]))

    def _calc_gripper(self, context: Context, output: BasicVector) -> None:
        """Open: both fingers at half the opening, the attempt's pre-grasp opening while it has a planned
        grasp (GRIPPER.pregrasp_opening of its width), else the full one; the release opens fully, since an
        object turned in the grip can span more than the pre-grasp opening and stay wedged between the
        pads. Closing: a ramp at GRIPPER.finger_speed from there down to 0.

        The ramp keeps the fingers at a real gripper's speed; a step to 0 let the PD drive slam them
        shut at about 0.8 m/s, which knocked light objects out of the hand before it could squeeze.
        """
        s = self.planner_state(context)
        half, speed = self._opening(s) / 2, 0.0
        if not s.gripper_open:
            half = max(0.0, half - GRIPPER.finger_speed * (context.get_time() - s.closed_at))
            speed = -GRIPPER.finger_speed if half > 0.0 else 0.0
        output.SetFromVector([half, half, speed, speed])

    @staticmethod
    def _opening(s: PlannerState) -> float:
        """The pad-to-pad opening the open hand holds now (see `_calc_gripper`)."""
        plan = s.attempt.plan if s.attempt is not None else None
        if plan is None or s.mode == RELEASE:
            return GRIPPER.max_opening
        return float(GRIPPER.pregrasp_opening(plan.grasp.width))

    def _update(self, context: Context, state: State) -> None:
        current = self.planner_state(context)
        step = getattr(self, f"_{current.mode}")
        new = step(context, current, context.get_time() - current.entered)
        if new is not current:
            state.get_mutable_abstract_state(self._state).set_value(new)

    def _enter(self, s: PlannerState, context: Context, mode: str, **changes) -> PlannerState:
        return replace(s, mode=mode, entered=context.get_time(), **changes)

    def _move(self, s: PlannerState, context: Context, mode: str, waypoints: np.ndarray, speed: float = 1.0, **changes) -> PlannerState:
        command_id = (s.command.id + 1) if s.command is not None else 0
        return self._enter(s, context, mode, command=JointCommand(command_id, np.atleast_2d(waypoints), speed), **changes)

    def _motion_finished(self, context: Context, s: PlannerState) -> bool:
        done = self.get_trajectory_done_input_port().Eval(context)[0] > 0.5
        return s.command is not None and done and int(self.get_trajectory_id_input_port().Eval(context)[0]) == s.command.id

    def _positions(self, context: Context) -> np.ndarray:
        poses = self.get_body_poses_input_port().Eval(context)
        return np.array([poses[b].translation() for b in self.object_bodies]).reshape(-1, 3)

    def _object_poses(self, context: Context) -> np.ndarray:
        poses = self.get_body_poses_input_port().Eval(context)
        return np.array([poses[b].GetAsMatrix4() for b in self.object_bodies]).reshape(-1, 4, 4)

    def _in_box(self, positions: np.ndarray, b: BinConfig) -> np.ndarray:
        return _over_footprint(positions, b, b.wall_thickness) & (positions[:, 2] < b.contents_top_z)

    def _end(self, s: PlannerState, context: Context, outcome: str, cause: str = "") -> PlannerState:
        """Close the attempt's record; after a failure away from home, go back through RETURN."""
        a = s.attempt
        if outcome not in ("success", "no_grasp", "unreachable") and a is not None and a.knocked:
            outcome, cause = "collision", f"scene knocked before closing; then {outcome}"
        plan = a.plan if a else None
        hand = a.hand_error if a and a.hand_error else (None, None)
        push = a.push.push if a and a.push else None
        record = AttemptRecord(
            len(s.records), outcome, cause, a.start if a else context.get_time(), context.get_time(), *(a.timing if a else (0.0,) * 4),
            a.unreachable if a else 0, tuple(map(tuple, plan.grasp.as_matrix())) if plan else (), plan.grasp.score if plan else 0.0,
            a.repaired if a else False, scene_poses=tuple(map(_nested, a.scene_poses)) if a else (),
            scene_objects=self.object_names if a else (),
            hand_error_mm=hand[0], hand_error_deg=hand[1], in_cone=a.in_cone if a else None, target=a.target if a else -1,
            allowance=a.allowance if a else 0.0, grasp_width=plan.grasp.width if plan else None,
            kind=PUSH_KIND if push else GRASP,
            push_start=tuple(push.start.tolist()) if push else (), push_end=tuple(push.end.tolist()) if push else (),
            push_contact=push.contact if push else "")
        return replace(s, attempt=None, records=s.records + (record,))

    def _observe(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        if elapsed < self.timing.observe_settle:
            return s
        positions = self._positions(context)
        if (not self._in_box(positions, self.source_bin).any() or executed_count(s.records) >= self.max_attempts
                or trailing_idle(s.records) >= self.max_idle):
            return self._enter(s, context, DONE)
        delivered = frozenset(np.flatnonzero(self._in_box(positions, self.dropoff_bin)).tolist())
        attempt = _Attempt(context.get_time(), positions, delivered, self._object_poses(context))
        return self._enter(s, context, DETECT, request=s.request + 1, attempt=attempt)

    def _detect(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        proposal = eval_as(self.get_proposal_input_port(), context, Proposal)
        if proposal.request_id != s.request:
            return self._enter(self._end(s, context, "timeout", "no perception result"), context, OBSERVE) if elapsed > self.timing.detect_timeout else s
        start = time.perf_counter()
        selection = eval_as(self.get_selection_input_port(), context, Selection)
        selection_ms = 1000 * (time.perf_counter() - start)
        result = eval_as(self.get_plan_input_port(), context, FilterResult)
        attempt = replace(s.attempt, timing=(proposal.processing_ms, proposal.inference_ms, selection_ms, result.planning_ms),
                          unreachable=result.unreachable, plan=result.plan, repaired=selection.repaired,
                          in_cone=_in_cone(selection, result), allowance=selection.allowance)
        s = replace(s, attempt=attempt)
        if selection.empty:
            return self._idle(s, context, "no_grasp", proposal.error)
        if result.plan is None:
            return self._idle(s, context, "unreachable", f"{result.tried} candidates tried")
        return self._move(s, context, APPROACH, result.plan.approach)

    def _idle(self, s: PlannerState, context: Context, outcome: str, cause: str) -> PlannerState:
        """Log a detection without an executable grasp; then push, when it is the `push_after`-th in a row,
        the round has pushes left and a reachable push is offered, else observe again."""
        if (push_count(s.records) >= self.max_pushes or trailing_idle(s.records) + 1 < self.push_after
                or not self.get_push_input_port().HasValue(context)):
            return self._enter(self._end(s, context, outcome, cause), context, OBSERVE)
        offer = eval_as(self.get_push_input_port(), context, PushResult)
        if offer.plan is None:
            note = f"no push ({offer.tried} of {offer.offered} pushes the cloud allows planned, none reachable)"
            return self._enter(self._end(s, context, outcome, "; ".join(filter(None, (cause, note)))), context, OBSERVE)
        a = s.attempt
        s = self._end(s, context, outcome, cause)
        target = int(np.argmin(np.linalg.norm(a.before - offer.plan.push.target, axis=1)))
        push = _Attempt(context.get_time(), a.before, a.delivered_before, a.scene_poses, timing=(0.0, 0.0, 0.0, offer.planning_ms),
                        target=target, push=offer.plan)
        return self._move(replace(s, attempt=push), context, PUSH, offer.plan.approach, gripper_open=False, closed_at=context.get_time())

    def _push(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        """Down to the push's start, then the stroke at `push_speed`: a faster stroke tipped the push test's
        box over at some speeds (0.5 and 1.0 of the arm's limits, not 0.6 or 0.8) and a drag at full speed
        needed three drags to move its box off the wall (docs/benchmarks.md)."""
        if self._motion_finished(context, s):
            return self._move(s, context, STROKE, s.attempt.push.stroke, self.timing.push_speed)
        return self._push_timed_out(s, context, elapsed, s.attempt.push.approach[:1])

    def _stroke(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        """After the stroke, record the push (how far its target moved) and go home by the retreat."""
        if self._motion_finished(context, s):
            retreat = s.attempt.push.retreat
            moved = np.linalg.norm(self._positions(context)[s.attempt.target] - s.attempt.before[s.attempt.target])
            s = self._end(s, context, PUSHED, f"target moved {1000 * moved:.0f} mm")
            return self._move(s, context, RETURN, np.vstack([retreat, self.q_home]))
        return self._push_timed_out(s, context, elapsed, s.attempt.push.retreat)

    def _push_timed_out(self, s: PlannerState, context: Context, elapsed: float, way_out: np.ndarray) -> PlannerState:
        """A push motion that does not end within the timeout fails the push; the arm leaves along `way_out`, then home."""
        if elapsed <= self.timing.motion_timeout:
            return s
        s = self._end(s, context, PUSH_FAILED, f"{s.mode} exceeded {self.timing.motion_timeout:g} s")
        return self._move(s, context, RETURN, np.vstack([way_out, self.q_home]))

    def _approach(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        """At the grasp, once the hand has settled there (`_arrived`), note the target and close."""
        if self._motion_finished(context, s):
            arrived = context.get_time() if s.attempt.arrived is None else s.attempt.arrived
            if not self._arrived(context, s.attempt.plan, context.get_time() - arrived):
                return replace(s, attempt=replace(s.attempt, arrived=arrived))
            positions = self._positions(context)
            near = self._nearest(positions, s.attempt.plan)
            moved = np.linalg.norm(positions - s.attempt.before, axis=1)
            moved[~self._in_box(s.attempt.before, self.source_bin)] = 0.0  # only the clutter counts
            knocked = bool(np.delete(moved, near).max(initial=0.0) > self.timing.knocked_distance)
            return self._enter(s, context, CLOSE, gripper_open=False, closed_at=context.get_time(),
                               attempt=replace(s.attempt, target=near, knocked=knocked, hand_error=self._hand_error(context, s.attempt.plan)))
        return self._timed_out(s, context, elapsed)

    def _arrived(self, context: Context, plan: GraspPlan, waited: float) -> bool:
        """Whether the hand has caught up with the approach's end: within `arrival_tolerance` (mm, degrees) of
        the grasp, or `arrival_timeout` s after the motion ended. The arm lags its trajectory a little, and
        closing before it catches up costs grasps (docs/benchmarks.md, "Attempt wall time")."""
        if self.hand_frame is None or waited >= self.timing.arrival_timeout:
            return True
        error = self._hand_error(context, plan)
        return error[0] <= self.timing.arrival_tolerance[0] and error[1] <= self.timing.arrival_tolerance[1]

    def _hand_error(self, context: Context, plan: GraspPlan) -> tuple[float, float] | None:
        """(mm, degrees) between the grasp frame now and the planned grasp, the nearer of its two symmetric twins."""
        if self.hand_frame is None:
            return None
        X_WG = self._grasp_frame(context)
        target = plan.grasp.as_matrix()
        cosines = [(np.trace(X_WG[:3, :3].T @ R) - 1) / 2 for R in (target[:3, :3], target[:3, :3] @ SYMMETRY_FLIP[:3, :3])]
        angle = np.degrees(np.arccos(np.clip(max(cosines), -1.0, 1.0)))
        return 1000 * float(np.linalg.norm(X_WG[:3, 3] - target[:3, 3])), float(angle)

    @staticmethod
    def _nearest(positions: np.ndarray, plan: GraspPlan) -> int:
        """The object whose origin is nearest the grasp's closing-region centre (-1 if none)."""
        if not len(positions):
            return -1
        centre = plan.grasp.translation + plan.grasp.approach * GRIPPER.finger_length / 2
        return int(np.argmin(np.linalg.norm(positions - centre, axis=1)))

    def _close(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        """Wait until the fingers stop (on an object, or closed on nothing), at most the ramp plus close_time."""
        fingers = self.get_finger_state_input_port().Eval(context)
        stopped = np.abs(fingers[2:]).max() < self.timing.stopped_speed
        ramp = self._opening(s) / 2 / GRIPPER.finger_speed
        if elapsed < self.timing.min_close_time or (not stopped and elapsed < ramp + self.timing.close_time):
            return s
        opening = float(np.sum(fingers[:2]))
        if opening < self.timing.empty_opening:
            return self._fail_and_return(s, context, "empty_grasp", f"fingers closed to {1000 * opening:.1f} mm")
        return self._move(s, context, LIFT, s.attempt.plan.retreat)

    def _lift(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        """After the lift, the object held is the risen one nearest the grasp (none risen: a slip)."""
        if not self._motion_finished(context, s):
            return self._timed_out(s, context, elapsed)
        positions = self._positions(context)
        risen = np.flatnonzero(positions[:, 2] - s.attempt.before[:, 2] >= self.timing.lifted_height)
        if not len(risen):
            return self._fail_and_return(s, context, "slipped", NOT_LIFTED)
        target = int(risen[self._nearest(positions[risen], s.attempt.plan)])
        return self._move(replace(s, attempt=replace(s.attempt, target=target)), context, CARRY, self._carry_route(s.attempt),
                          speed=self.timing.carry_speed)

    def _carry_route(self, attempt: _Attempt) -> np.ndarray:
        """To release spot n mod k (n objects already delivered): the plan's clear route there, or
        straight to it for a plan made without releases."""
        k = len(attempt.delivered_before) % len(self.q_dropoff)
        carries = attempt.plan.carries
        if not carries:
            return self.q_dropoff[k][None]
        if len(carries) != len(self.q_dropoff):
            raise ValueError(f"the plan has carries to {len(carries)} releases, the planner {len(self.q_dropoff)}")
        return carries[k]

    def _carry(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        """At the end of the carry, note where the object is (`LOST_CAUSES`), then release."""
        if self._motion_finished(context, s):
            carried = self._where_carried(context, self._positions(context)[s.attempt.target])
            return self._enter(s, context, RELEASE, gripper_open=True, attempt=replace(s.attempt, carried=carried))
        return self._timed_out(s, context, elapsed)

    def _where_carried(self, context: Context, xyz: np.ndarray) -> str:
        """"over" the drop-off bin above its rim, "short" when still in the hand elsewhere (the arm stopped
        before the release spot; needs `hand_frame`), else "dropped". Height alone cannot tell: an object
        dropped back onto the clutter can rest above the drop-off bin's rim height."""
        b = self.dropoff_bin
        if _over_footprint(xyz, b) and xyz[2] > b.floor_z + b.wall_height:
            return "over"
        if self.hand_frame is not None and np.linalg.norm(xyz - self._grasp_frame(context)[:3, 3]) <= HELD_RADIUS:
            return "short"
        return "dropped"

    def _grasp_frame(self, context: Context) -> np.ndarray:
        """X_W(grasp frame) (4, 4) from `body_poses` and `hand_frame`."""
        body, X_BG = self.hand_frame
        return self.get_body_poses_input_port().Eval(context)[body].GetAsMatrix4() @ X_BG

    def _release(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        if elapsed < self.timing.release_time:
            return s
        positions = self._positions(context)
        delivered = set(np.flatnonzero(self._in_box(positions, self.dropoff_bin)).tolist())
        new = delivered - s.attempt.delivered_before
        b = self.dropoff_bin
        arriving = _over_footprint(positions[s.attempt.target], b, b.wall_thickness + RIM_MARGIN)
        if s.attempt.target not in new and elapsed < self.timing.release_timeout and arriving:
            return s
        if s.attempt.target in new:
            outcome = "multiple_objects" if len(new) > 1 else "success"
            s = self._end(s, context, outcome, f"{len(new)} objects delivered" if len(new) > 1 else "")
        else:
            s = self._end(s, context, "slipped", LOST_CAUSES[s.attempt.carried])
        return self._move(s, context, RETURN, self.q_home)

    def _return(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        if self._motion_finished(context, s) or elapsed > self.timing.motion_timeout:
            return self._enter(s, context, OBSERVE, gripper_open=True)
        return s

    def _done(self, context: Context, s: PlannerState, elapsed: float) -> PlannerState:
        return s

    def _timed_out(self, s: PlannerState, context: Context, elapsed: float) -> PlannerState:
        if elapsed <= self.timing.motion_timeout:
            return s
        return self._fail_and_return(s, context, "timeout", f"{s.mode} exceeded {self.timing.motion_timeout:g} s")

    def _fail_and_return(self, s: PlannerState, context: Context, outcome: str, cause: str) -> PlannerState:
        """End the attempt, open the gripper and go home along the retreat (when there is one)."""
        plan = s.attempt.plan if s.attempt else None
        s = self._end(s, context, outcome, cause)
        waypoints = np.vstack([plan.retreat, self.q_home]) if plan is not None and s.mode in (APPROACH, CLOSE) else self.q_home
        return self._move(s, context, RETURN, waypoints, gripper_open=True)

    def is_done(self, context: Context) -> bool:
        return self.planner_state(context).mode == DONE

    def records(self, context: Context) -> tuple[AttemptRecord, ...]:
        return self.planner_state(context).records


def _over_footprint(positions: np.ndarray, b: BinConfig, grow: float = 0.0) -> np.ndarray | bool:
    """Whether each position (n, 3), or the one (3,), lies over the bin's inner footprint grown by `grow` a side, at any height."""
    return np.all(np.abs(positions[..., :2] - np.asarray(b.center_xy)) <= 0.5 * np.asarray(b.inner_size) + grow, axis=-1)


def after_failure(state: PlannerState, now: float, cause: str) -> PlannerState:
    """The planner's state after the simulation failed at `now`: the attempt in progress ended as a
    `simulation_error` (a push in progress as a failed push), and the planner starts again at home."""
    a = state.attempt
    start = a.start if a is not None else now
    if state.mode in (PUSH, STROKE) and a is not None and a.push is not None:
        push = a.push.push
        record = AttemptRecord(len(state.records), PUSH_FAILED, cause, start, now, planning_ms=a.timing[3], target=a.target,
                               kind=PUSH_KIND, push_start=tuple(push.start.tolist()), push_end=tuple(push.end.tolist()),
                               push_contact=push.contact)
    else:
        record = AttemptRecord(len(state.records), "simulation_error", cause, start, now)
    return PlannerState(entered=now, request=state.request, records=state.records + (record,))
