"""ReachabilityFilter: the first reachable grasp of a Selection, re-sampling while motion planning fails.

The paper executes the drawn grasp and, when the arm cannot reach it, draws again. Here the drawn
grasp is tried first, then grasps are re-drawn among those not yet tried with their sampling
probabilities renormalised (sampling without replacement), until one has a joint plan or
`max_tries` grasps have failed. A selection with a leading tier (`Selection.preferred`, the grasps
inside the friction cone) is drawn from the rest, p_k ∝ exp(5 s_k), only once that tier is spent.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import islice

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, InputPort, LeafSystem, OutputPort

from s4g_drake.grasping.selection import EMPTY_SELECTION, Selection, sampling_probabilities
from s4g_drake.motion.reachability import GraspPlan, ReachabilityChecker
from s4g_drake.systems.ports import eval_as
from s4g_drake.world.arm import ARM


@dataclass(frozen=True)
class FilterResult:
    """The plan of the first reachable grasp (None if none), grasps tried, how many were unreachable, wall
    time, and the planned grasp's index in the selection's executable set (-1 if none)."""

    plan: GraspPlan | None
    tried: int
    unreachable: int
    planning_ms: float
    index: int = -1


NO_SELECTION = FilterResult(None, 0, 0, 0.0)


def try_order(selection: Selection, rng: np.random.Generator) -> Iterator[int]:
    """The drawn index, then indices drawn without replacement ∝ the remaining probabilities.

    Draws happen lazily, so a consumer that stops early leaves the RNG where it stopped.
    """
    weights = np.array(selection.probabilities, float)
    preferred = selection.preferred or len(weights)
    index = selection.chosen
    while True:
        yield index
        weights[index] = 0.0
        total = weights.sum()
        if total <= 0.0 and preferred < len(weights):
            weights[preferred:] = sampling_probabilities(selection.executable.scores[preferred:])
            preferred, total = len(weights), 1.0
        if total <= 0.0:
            return
        index = int(rng.choice(len(weights), p=weights / total))


def first_reachable(
    checker: ReachabilityChecker, selection: Selection, rng: np.random.Generator, max_tries: int, q_seed: np.ndarray,
    releases: np.ndarray | None = None,
) -> FilterResult:
    """Plan the grasps of `selection` in `try_order` until one is reachable or `max_tries` have failed
    (`ReachabilityChecker.plan`: from and back to `q_seed`, with carries to `releases`)."""
    start = time.perf_counter()
    tried, planned = 0, -1
    plan = None
    for index in islice(try_order(selection, rng), max_tries):
        tried += 1
        plan = checker.plan(selection.executable[index], q_seed, releases)
        if plan is not None:
            planned = index
            break
    unreachable = tried - (plan is not None)
    return FilterResult(plan, tried, unreachable, (time.perf_counter() - start) * 1e3, planned)


class ReachabilityFilter(LeafSystem):
    """selection (Selection) → plan (FilterResult).

    The output is a function of the input alone (the RNG restarts from `seed` at every evaluation),
    so Drake's output cache holds it until the selection changes. An empty selection (EMPTY_SELECTION)
    gives NO_SELECTION. With `releases` (k, 7), each plan carries its clear routes to them. The input
    is type-checked when the output is calculated (`ports.eval_as`).
    """

    def __init__(self, checker: ReachabilityChecker, seed: int = 0, max_tries: int = 10, q_seed: Sequence[float] = ARM.home,
                 releases: np.ndarray | None = None):
        super().__init__()
        if max_tries < 1:
            raise ValueError(f"ReachabilityFilter: max_tries must be >= 1, got {max_tries}")
        self.checker = checker
        self.seed = int(seed)
        self.max_tries = int(max_tries)
        self.q_seed = np.array(q_seed, float)
        self.releases = None if releases is None else np.atleast_2d(np.asarray(releases, float))
        self.DeclareAbstractInputPort("selection", AbstractValue.Make(EMPTY_SELECTION))
        self.DeclareAbstractOutputPort("plan", lambda: AbstractValue.Make(NO_SELECTION), self._calc_plan)

    def get_selection_input_port(self) -> InputPort:
        return self.GetInputPort("selection")

    def get_plan_output_port(self) -> OutputPort:
        return self.GetOutputPort("plan")

    def _calc_plan(self, context: Context, output: AbstractValue) -> None:
        selection = eval_as(self.get_selection_input_port(), context, Selection)
        if selection.empty:
            output.set_value(NO_SELECTION)
            return
        rng = np.random.default_rng(self.seed)
        output.set_value(first_reachable(self.checker, selection, rng, self.max_tries, self.q_seed, self.releases))
