"""GraspSelector: Algorithm 1 as a LeafSystem (executable set by NMS, then the weighted draw)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, InputPort, LeafSystem, OutputPort

from s4g_drake.grasping.selection import (
    EMPTY_SELECTION,
    MAX_GRASPS,
    Selection,
    SelectionPolicy,
    grasp_distances,
    on_failed_segments,
    sampling_probabilities,
)
from s4g_drake.systems.perception import Proposal
from s4g_drake.systems.ports import eval_as
from s4g_drake.world.config import BinConfig
from s4g_drake.world.grasp import GraspArray


class GraspSelector(LeafSystem):
    """proposal (Proposal), avoid (ndarray; optional), failed_repairs (ndarray; optional) → selection (Selection).

    The output is a pure function of the proposal (Drake caches it): the executable set of `policy`
    (`selection.SelectionPolicy.executable`, seen from the proposal's viewpoint, all its tiers in order;
    grasps centred inside `region` when given) and a draw p_k ∝ exp(5 s_k) from an RNG seeded by (seed,
    request id), so a run is reproducible and each new request draws afresh. EMPTY_SELECTION means "no grasp found".
    With the cone filter the draw is among the leading, in-cone tier, and the other executable grasps
    follow for the reachability filter once none of them is reachable; the Selection records whether
    the set was repaired and the push allowance it took. `admissible` (a mask of a GraspArray, e.g.
    `ApproachLimit.admissible`) drops grasps the robot cannot execute before NMS, so the executable set
    holds others in their place. `environment` (M, 3) samples the known static scene (bin, table) for
    the collision filter, where the camera does not see it too (the policy's workcell filter, applied by
    whoever builds the selector: `clearing.clearing_selector`). The optional `avoid` input ((K, 4, 4)
    grasp poses, the planner's `failed_grasps`) drops every grasp within NMS distance (< 1,
    `selection.grasp_distances`) of one of them first: a grasp that already failed is not drawn again.
    The optional `failed_repairs` input ((K, 4, 4), the planner's repaired grasps that closed on nothing
    or lifted nothing this round; needs `source_bin`, the bin the objects lie in) keeps a repaired set off
    the objects they failed on: its grasps that close on a segment of the observed objects that one of
    those grasps closed on, or beside, are left out (`selection.on_failed_segments`), before the policy's
    next fallback, the push allowance. A repair moves the hand, not the object, so an object it failed
    on (an upside-down bowl, say) gets no repair again until it moves away from that spot.
    The inputs are type-checked when the output is calculated (`ports.eval_as`).
    """

    def __init__(self, min_quality: float, seed: int = 0, max_grasps: int = MAX_GRASPS,
                 region: tuple[np.ndarray, np.ndarray] | None = None,
                 admissible: Callable[[GraspArray], np.ndarray] | None = None, environment: np.ndarray | None = None,
                 policy: SelectionPolicy = SelectionPolicy(), source_bin: BinConfig | None = None):
        super().__init__()
        self.min_quality, self.seed, self.max_grasps, self.region = float(min_quality), int(seed), int(max_grasps), region
        self.admissible, self.environment, self.policy, self.source_bin = admissible, environment, policy, source_bin
        inputs = [self.DeclareAbstractInputPort(name, AbstractValue.Make(value))
                  for name, value in (("proposal", Proposal()), ("avoid", np.zeros((0, 4, 4))), ("failed_repairs", np.zeros((0, 4, 4))))]
        self.DeclareAbstractOutputPort("selection", lambda: AbstractValue.Make(EMPTY_SELECTION), self._calc,
                                       {self.input_port_ticket(port.get_index()) for port in inputs})

    def get_proposal_input_port(self) -> InputPort:
        return self.GetInputPort("proposal")

    def get_avoid_input_port(self) -> InputPort:
        return self.GetInputPort("avoid")

    def get_failed_repairs_input_port(self) -> InputPort:
        return self.GetInputPort("failed_repairs")

    def get_selection_output_port(self) -> OutputPort:
        return self.GetOutputPort("selection")

    def _calc(self, context: Context, output: AbstractValue) -> None:
        ports = (self.get_avoid_input_port(), self.get_failed_repairs_input_port())
        avoided, failed = (eval_as(port, context, np.ndarray) if port.HasValue(context) else None for port in ports)
        output.set_value(self.select(eval_as(self.get_proposal_input_port(), context, Proposal), avoided, failed))

    def select(self, proposal: Proposal, avoid: np.ndarray | None = None, failed_repairs: np.ndarray | None = None) -> Selection:
        """The selection for one proposal (the output's value), leaving out grasps near those in `avoid`, and a
        repaired set's grasps on the objects `failed_repairs` failed on."""
        avoid = np.zeros((0, 4, 4)) if avoid is None else np.asarray(avoid, float).reshape(-1, 4, 4)
        failed = np.zeros((0, 4, 4)) if failed_repairs is None else np.asarray(failed_repairs, float).reshape(-1, 4, 4)
        if len(failed) and self.source_bin is None:
            raise ValueError("GraspSelector: failed_repairs needs the bin whose floor and walls bound the objects' points "
                             "(GraspSelector(..., source_bin=config.bin))")
        grasps = proposal.grasps[_away_from(proposal.grasps, avoid)]
        if len(grasps) and self.admissible is not None:
            grasps = grasps[np.asarray(self.admissible(grasps), bool)]
        if len(grasps) == 0:
            return EMPTY_SELECTION
        off_repairs = (lambda repaired: on_failed_segments(proposal.cloud, self.source_bin, repaired, failed)) if len(failed) else None
        found = self.policy.executable(grasps, proposal.cloud, self.min_quality, self.max_grasps, proposal.viewpoint,
                                       self.region, self.environment, tiered=True, off_repairs=off_repairs)
        executable, preferred = found.grasps, found.preferred
        kept = _away_from(executable, avoid)  # an aligned or repaired grasp can come back to one that failed
        if not kept.all():
            executable = executable[kept]
            preferred = None if preferred is None else int(kept[:preferred].sum())
        if len(executable) == 0:
            return EMPTY_SELECTION
        lead = preferred or len(executable)
        p = np.r_[sampling_probabilities(executable.scores[:lead]), np.zeros(len(executable) - lead)]
        rng = np.random.default_rng([self.seed, max(proposal.request_id, 0)])
        return Selection(executable, p, int(rng.choice(len(executable), p=p)), found.repaired, preferred, found.allowance)


def _away_from(grasps: GraspArray, avoid: np.ndarray) -> np.ndarray:
    """Mask of the grasps at NMS distance ≥ 1 from every pose in `avoid` (K, 4, 4)."""
    if len(avoid) == 0 or len(grasps) == 0:
        return np.ones(len(grasps), bool)
    return grasp_distances(grasps.poses, avoid).min(axis=1) >= 1.0
