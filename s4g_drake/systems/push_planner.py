"""PushPlanner: a push that changes the scene when a detection leaves nothing to grasp, as a LeafSystem.

The pushes the observed cloud allows come from s4g_drake.motion.push (segment with the fewest of the
method's candidates, away from its nearest wall or neighbour); they are planned in that order with the
grasps' IK (`ReachabilityChecker.plan_push`, a checker whose hand is closed) until one is reachable or
`max_tries` have failed. The planner reads the output only when it means to push, so a detection that
finds a grasp costs nothing here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import islice

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, InputPort, LeafSystem, OutputPort

from s4g_drake.motion.push import PushHistory, plan_pushes
from s4g_drake.motion.reachability import PushPlan, ReachabilityChecker
from s4g_drake.systems.perception import Proposal
from s4g_drake.systems.ports import eval_as
from s4g_drake.world.arm import ARM
from s4g_drake.world.config import BinConfig
from s4g_drake.world.grasp import GraspArray


@dataclass(frozen=True)
class PushResult:
    """The plan of the first reachable push (None if none), how many pushes the cloud allowed, how many
    were planned, and the wall time (ms)."""

    plan: PushPlan | None
    offered: int
    tried: int
    planning_ms: float


NO_PUSH = PushResult(None, 0, 0, 0.0)


class PushPlanner(LeafSystem):
    """proposal (Proposal), push_history (PushHistory; optional) → push (PushResult).

    The candidates counted per segment are the proposal's grasps of at least `min_quality` that
    `admissible` (a mask of a GraspArray, e.g. `ApproachLimit.admissible`) keeps: those the selector
    could have drawn had they been executable. `checker` must hold the closed hand
    (`ReachabilityChecker(config, finger_opening=push.PUSH_OPENING)`); each push goes from and back to
    `q_seed`, home. Both inputs are type-checked when the output is calculated (`ports.eval_as`).
    """

    def __init__(self, checker: ReachabilityChecker, source_bin: BinConfig, min_quality: float,
                 admissible: Callable[[GraspArray], np.ndarray] | None = None, max_tries: int = 4,
                 q_seed: Sequence[float] = ARM.home):
        super().__init__()
        if max_tries < 1:
            raise ValueError(f"PushPlanner: max_tries must be >= 1, got {max_tries}")
        self.checker, self.source_bin, self.min_quality, self.admissible = checker, source_bin, float(min_quality), admissible
        self.max_tries, self.q_seed = int(max_tries), np.array(q_seed, float)
        self.DeclareAbstractInputPort("proposal", AbstractValue.Make(Proposal()))
        self.DeclareAbstractInputPort("push_history", AbstractValue.Make(PushHistory()))
        self.DeclareAbstractOutputPort("push", lambda: AbstractValue.Make(NO_PUSH), self._calc_push)

    def get_proposal_input_port(self) -> InputPort:
        return self.GetInputPort("proposal")

    def get_push_history_input_port(self) -> InputPort:
        return self.GetInputPort("push_history")

    def get_push_output_port(self) -> OutputPort:
        return self.GetOutputPort("push")

    def _calc_push(self, context: Context, output: AbstractValue) -> None:
        port = self.get_push_history_input_port()
        history = eval_as(port, context, PushHistory) if port.HasValue(context) else None
        output.set_value(self.plan(eval_as(self.get_proposal_input_port(), context, Proposal), history))

    def plan(self, proposal: Proposal, history: PushHistory | None = None) -> PushResult:
        """The push for one proposal (the output's value); segments near the ends of the round's earlier
        pushes (`history`, the planner's `push_history`) are tried last, never pushed back the way they
        came, and a drag is not made twice (s4g_drake.motion.push.plan_pushes)."""
        start = time.perf_counter()
        pushes = plan_pushes(proposal.cloud, self._candidates(proposal.grasps), self.source_bin, history)
        tried, plan = 0, None
        for push in islice(pushes, self.max_tries):
            tried += 1
            plan = self.checker.plan_push(push, self.q_seed)
            if plan is not None:
                break
        return PushResult(plan, len(pushes), tried, 1000 * (time.perf_counter() - start))

    def _candidates(self, grasps: GraspArray) -> GraspArray:
        keep = grasps.scores >= self.min_quality
        if self.admissible is not None and len(grasps):
            keep &= np.asarray(self.admissible(grasps), bool)
        return grasps[keep]
