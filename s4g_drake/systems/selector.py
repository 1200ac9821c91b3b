"""GraspSelector: Algorithm 1 as a LeafSystem (executable set by NMS, then the weighted draw)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from s4g_drake.grasp import GraspArray
from s4g_drake.selection import (MAX_GRASPS, Selection, executable_set, grasp_distances, push_hand, repair_candidates,
                                 sampling_probabilities, tiered_executable_set)
from s4g_drake.systems.perception import Proposal


class GraspSelector(LeafSystem):
    """proposal (Proposal) → selection (Selection | None).

    The output is a pure function of the proposal (Drake caches it): the executable set of
    `selection.executable_set` (grasps centred inside `region` when given) and a draw p_k ∝ exp(5 s_k) from an RNG seeded by (seed, request id),
    so a run is reproducible and each new request draws afresh. None means "no grasp found".
    `admissible` (a mask of a GraspArray, e.g. `ApproachLimit.admissible`) drops grasps the robot cannot
    execute before NMS, so the executable set holds others in their place. `environment` (M, 3) samples
    the known static scene (bin, table) for the collision filter, where the camera does not see it too.
    With `occlusion_filter`, grasps whose hand reaches into the space hidden behind the observed surface
    (from the proposal's viewpoint, s4g_drake.visibility) are dropped too. With `repair`, a proposal whose
    executable set would be empty gets the set of its repaired candidates (`selection.repair`). With
    `cone_filter` (the default), grasps whose contacts on the cloud, seen from the proposal's viewpoint,
    lie inside the friction cone come first (`selection.tiered_executable_set`): the draw is among them,
    and the other executable grasps follow for the reachability filter once none of them is reachable.
    With `align` (the default) too, a proposal without an in-cone grasp takes that tier from its
    candidates turned into the cone (`selection.align_to_cone`). With `seen_preference` (the default), each
    of those tiers is first taken from the grasps whose hand stays out of the space hidden behind the
    observed surface (from the proposal's viewpoint), and whole only where none does
    (`selection.tiered_executable_set`'s `seen_camera`). With a `push_allowance` (m), a proposal
    that still has no executable grasp takes the set found with observed points allowed that far inside
    the hand (`selection.push_hand`: a neighbour the fingers press aside), the workcell still kept out of
    the full hand; its Selection records the allowance. The optional `avoid` input ((K, 4, 4) grasp
    poses, the planner's `failed_grasps`) drops every grasp within NMS distance (< 1, `selection.grasp_distances`)
    of one of them first: a grasp that already failed is not drawn again.
    """

    def __init__(self, min_quality: float, seed: int = 0, max_grasps: int = MAX_GRASPS,
                 region: tuple[np.ndarray, np.ndarray] | None = None,
                 admissible: Callable[[GraspArray], np.ndarray] | None = None, environment: np.ndarray | None = None,
                 occlusion_filter: bool = False, repair: bool = False, cone_filter: bool = True, align: bool = True,
                 push_allowance: float = 0.0, seen_preference: bool = True):
        super().__init__()
        push_hand(push_allowance)  # validates the allowance before the system is built
        self.min_quality, self.seed, self.max_grasps, self.region = float(min_quality), int(seed), int(max_grasps), region
        self.admissible, self.environment, self.occlusion_filter = admissible, environment, occlusion_filter
        self.repair, self.cone_filter, self.align, self.push_allowance = repair, cone_filter, align, float(push_allowance)
        self.seen_preference = seen_preference
        proposal = self.DeclareAbstractInputPort("proposal", AbstractValue.Make(Proposal()))
        avoid = self.DeclareAbstractInputPort("avoid", AbstractValue.Make(np.zeros((0, 4, 4))))
        self.DeclareAbstractOutputPort("selection", lambda: AbstractValue.Make(None), self._calc,
                                       {self.input_port_ticket(proposal.get_index()), self.input_port_ticket(avoid.get_index())})

    def _calc(self, context: Context, output: AbstractValue) -> None:
        avoid = self.GetInputPort("avoid")
        output.set_value(self.select(self.GetInputPort("proposal").Eval(context), avoid.Eval(context) if avoid.HasValue(context) else None))

    def select(self, proposal: Proposal, avoid: np.ndarray | None = None) -> Selection | None:
        """The selection for one proposal (the output's value), leaving out grasps near those in `avoid`."""
        avoid = np.zeros((0, 4, 4)) if avoid is None else np.asarray(avoid, float).reshape(-1, 4, 4)
        grasps = proposal.grasps[_away_from(proposal.grasps, avoid)]
        if len(grasps) and self.admissible is not None:
            grasps = grasps[np.asarray(self.admissible(grasps), bool)]
        if len(grasps) == 0:
            return None
        cone = proposal.viewpoint if self.cone_filter else None
        viewpoint = proposal.viewpoint if self.occlusion_filter else None
        seen = proposal.viewpoint if self.seen_preference else None
        executable, preferred = self._tiers(grasps, proposal.cloud, viewpoint, cone, seen=seen)
        repaired = len(executable) == 0 and self.repair and proposal.viewpoint is not None
        if repaired:
            fixed = repair_candidates(grasps, proposal.cloud, self.min_quality, self.region, self.environment, proposal.viewpoint)
            executable, preferred = self._tiers(fixed, proposal.cloud, proposal.viewpoint, cone)
        allowance = self.push_allowance if len(executable) == 0 else 0.0
        if allowance > 0.0:
            executable, preferred = self._tiers(grasps, proposal.cloud, viewpoint, cone, allowance, seen)
        if len(avoid) and len(executable):  # an aligned or repaired grasp can come back to one that failed
            kept = _away_from(executable, avoid)
            executable, preferred = executable[kept], int(kept[:preferred].sum())
        if len(executable) == 0:
            return None
        lead = preferred or len(executable)
        p = np.r_[sampling_probabilities(executable.scores[:lead]), np.zeros(len(executable) - lead)]
        rng = np.random.default_rng([self.seed, max(proposal.request_id, 0)])
        return Selection(executable, p, int(rng.choice(len(executable), p=p)), repaired, preferred if cone is not None else None,
                         allowance)

    def _tiers(self, grasps: GraspArray, cloud: np.ndarray, viewpoint: np.ndarray | None,
               cone: np.ndarray | None, allowance: float = 0.0, seen: np.ndarray | None = None) -> tuple[GraspArray, int]:
        """The executable set and its leading tier's size: the in-cone tier with `cone` (the camera), else all;
        hands in view first with `seen` (the camera)."""
        if cone is not None and len(cloud):
            return tiered_executable_set(grasps, cloud, self.min_quality, self.max_grasps, self.region, self.environment,
                                         viewpoint, cone, self.align, allowance, seen)
        plain = executable_set(grasps, cloud, self.min_quality, self.max_grasps, self.region, self.environment, viewpoint,
                               allowance=allowance, seen_camera=seen)
        return plain, len(plain)


def _away_from(grasps: GraspArray, avoid: np.ndarray) -> np.ndarray:
    """Mask of the grasps at NMS distance ≥ 1 from every pose in `avoid` (K, 4, 4)."""
    if len(avoid) == 0 or len(grasps) == 0:
        return np.ones(len(grasps), bool)
    return grasp_distances(grasps.poses, avoid).min(axis=1) >= 1.0
