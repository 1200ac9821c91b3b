"""Grasp selection (S4G Algorithm 1): non-maximum suppression, collision filter, weighted sampling.

Distance between two grasps (symmetry-aware, a weighted Chebyshev distance):

    d(g1, g2) = max(‖t1 − t2‖ / NMS_TRANSLATION, θ(R1, R2) / NMS_ROTATION)

where θ is the smaller of the rotation angles of R1ᵀR2 and R1ᵀR2·diag(1, −1, −1), so a grasp and its
180°-turned twin are at distance 0. Two grasps are "the same" when d < 1, i.e. within both 3 cm and
30° (GraspNet-1Billion's NMS thresholds).

The executable set of a proposer's per-point grasps (`executable_set`): among the CANDIDATES best with
quality ≥ the proposer's `min_quality`, in score order, a grasp is accepted when it is collision-free
against the observed cloud (the contact model's s_c on the cloud, so the closing region must hold points
too) and at distance ≥ 1 from every grasp accepted before it, up to MAX_GRASPS; optionally only grasps
centred inside a region (the bin's interior). The collision test runs lazily, in score-ordered batches,
only on grasps that NMS has not already ruled out, and at most MAX_CHECKS times (under 0.3 ms each, a
few µs where the voxels' occupancy grid shows a sure collision: `GraspEvaluator.evaluate`), so
CANDIDATES can cover most of a cloud at a bounded cost: the best 400 crowd onto a few objects, and with
2,048 candidates four 10-object scenes gave more executable and more reachable S4G grasps.

Which of the tests and fallbacks below run is a `SelectionPolicy` (its defaults those of the `clear`,
`evaluate` and `demo` commands), and `SelectionPolicy.executable` is the one place that assembles them.

Repair (`repair`, the policy's fallback when given the camera position and Algorithm 1 accepts nothing): the
regressed pose is often a few centimetres too deep, off-centre or tilted, so its palm or a finger meets the
cloud. Each of the REPAIR_BUDGET best candidates is tried under REPAIR_MOVES (moves in its own frame: along
the approach from +1 to −3 cm, along the closing axis by ±1 cm, turns of ±20° about the closing axis, and
tilts of the closing axis by ±5° and ±10° about the palm's normal, which level a hand the network tilted
across a thin item on the floor: one fingertip in the floor, the other above the item). Among its
collision-free moves that hold at least REPAIR_MIN_VOXELS 5 mm voxels of the cloud between the fingers (a
sliver is not a grasp: on 30 held-out scenes the network's own executable grasps held a median 36, and over
95 % more than 10) it takes the one with the best s_a·s_o on the observed cloud (normals facing the camera);
where one view shows no antipodal contacts (s_a = 0, the far side unseen) the fullest closing region, then
the smallest move: the network chose what to grasp, the repair only clears the hand. Candidates without a
collision-free move are dropped, the others keep their network score and go through Algorithm 1 again, with
the occlusion test always on: a move that clears the seen surface often pushes a finger into the unseen
space behind it. On 30 held-out scenes in the clearing's configuration, the 10 scenes without an executable
grasp got 30 repaired grasps without the occlusion test (antipodal 0.27, 47 % collision-free against the
complete scene) and 16 with it (0.44, 81 %). It is a fallback, on by default: a scene where Algorithm 1 finds
grasps keeps them unchanged, so Table 1's S4G rows, which leave no scene empty, do not move with it. In
clearing a repaired grasp that failed keeps the repair off its object for the round (`on_failed_segments`,
GraspSelector's `failed_repairs`): the repair moves the hand, not the object, so an object no parallel
hand holds (an upside-down bowl) would draw it attempt after attempt.

Friction cone (`executable_set` given `cone_camera`): the simulated grasp holds only when each pad's
contact normal lies inside its friction cone, tan α ≤ μ with Drake's combined μ = 2 μ_pad μ_obj /
(μ_pad + μ_obj) = 0.75 (pad 1.0, objects' dynamic 0.6), so cos α ≥ 0.8 (`friction_cone_cos`). With the
camera position, the observed cloud gets PCA normals facing the camera, and a grasp is accepted only when
at least one finger has seen contacts and every finger with seen contacts has a contact cosine (the
contact model's per-finger cos α) ≥ that bound. The far side is often unseen, so one seen finger must
do; its contacts still tell a grasp across a face from one at 40° to it. A cloud where no grasp passes
gets the plain executable set instead: a grasp outside the cone still holds now and then, and none
ends the attempt. `tiered_executable_set` keeps both tiers, the in-cone set first, so that a robot that
cannot reach any in-cone grasp falls back to the others (GraspSelector, `Selection.preferred`). In bin
clearing, executed grasps whose complete-scene s_a was inside the cone held 5 times in 7, the others 11
in 38; on 30 held-out scenes (σ = 0.003) the test lifts S4G's top-10 antipodal mean from 0.616 to 0.744
and its collision-free rate from 81.5 to 90.0 % (docs/benchmarks.md).

Alignment (`align_to_cone`, `align=True`; the policy's default): the network's rotations are often
tens of degrees off, so its grasps sit on the right object with the closing axis across the surface at
an angle. Where no grasp is in the cone, each of the ALIGN_BUDGET best qualified candidates is turned
about its own approach axis by up to ±50° and moved by up to ±1 cm along it (ALIGN_MOVES; the approach
direction and the centre across it stay the network's). It keeps the move that is collision-free, holds
≥ REPAIR_MIN_VOXELS voxels and has its seen contacts in the cone, with the best product of its seen
fingers' cosines; Algorithm 1 with the cone test on the turned candidates gives the first tier. It runs
only when that tier would be empty. In bin clearing it lifted S4G from 39.6 to 60 % success and from
47.5 to 60 % completion (docs/benchmarks.md). A candidate with an observed or known point on its approach
axis deep in the palm, where every move keeps the palm, collides under each move and is not judged
(`_palm_core_blocked`); the others' moves are judged from one neighbourhood (`GraspEvaluator.evaluate_moves`).

Visibility preference (`seen_camera`, the camera position; on by default): Algorithm 1's collision test sees
only the observed surface, so a finger driven into the unseen back of an object passes it. Each tier above
(in the cone, turned into it, plain) is first taken from the grasps whose hand stays out of the space hidden
behind that surface (`visibility.OcclusionTest`: at most 2 % of the hand volume over 1 cm behind it) and
clears the observed cloud and the environment by SEEN_CLEARANCE (`padded_hand`), and whole only when none of
its grasps does; the cone's tiers still come first. Unlike the hard occlusion filter (`viewpoint`), it never
leaves a cloud without a grasp that the plain set would give. On 100 held-out scenes (σ = 0.003) the
occlusion test lifts S4G's top-10 antipodal mean from 0.642 to 0.719 and its collision-free rate from 82 to
92 %, with the same 15 scenes left without a grasp (docs/benchmarks.md, "Grasp quality: Table 1"). Half the
collisions left were grazes of at most 2 mm: the finger away from the camera brushing the unseen back of an
object, whose silhouette the noisy view places a few millimetres off. The clearance is the depth noise's σ
(3 mm); on 100 validation scenes 3-6 mm gave the same gain, and on Table 1's 100 scenes 3 mm lifts 0.719 to
0.733 (0.742 with the alignment). Both tests run only on grasps already collision-free.

Centring (`centre_on_contacts`, always on): the regressed grasp centre is often millimetres off the object,
and the coupled fingers close symmetrically about the grasp frame, so the first finger to touch pushes the
object aside until the second one holds it. Each grasp a tier accepts is moved along its closing axis to
midway between its two fingers' outermost seen contacts (`GraspScores.middle` on the cloud with the cone
normals), and kept there if the moved hand still passes that tier's tests and stays at distance ≥ 1 from the
tier's other grasps; otherwise it stays as accepted. Only grasps with seen contacts on both fingers move:
one seen side says nothing about where the far one is. On 60 validation scenes (seeds 6000-8000) the
selected grasps' complete-scene contacts were a median 6.7 mm off the middle; 41 % had seen contacts on both
fingers, and for those centring leaves 2.0 mm (5.0 mm at p90) of 6.3 mm.

Push allowance (`allowance` > 0, the policy's last fallback): in dense clutter most objects keep no grasp
whose hand clears every neighbour (docs/labels.md), yet a real hand may press a loose neighbour a few
millimetres aside. With an allowance a, observed points may sit up to a inside the fingers' outer faces,
their sides and their tips (`push_hand`: the hand the cloud is judged against is that much thinner and
shorter; the opening is unchanged), while the known environment (bin, table) is still judged against the
full hand. A ≤ 10 mm allowance is all the geometry allows (the finger's half-thickness is 12 mm).

Sampling: grasp k of the executable set is drawn with p_k = g(s_k) / Σ_l g(s_l), g(s) = exp(β·s),
β = 5 on the detector's quality s ∈ [0, 1] (the S4G release's weight), so a grasp 0.2 better is
e ≈ 2.7 times likelier.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from itertools import product
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from typing import NamedTuple

import numpy as np

from s4g_drake.contact import GraspEvaluator, GraspScores
from s4g_drake.contact.evaluate import VoxelPart
from s4g_drake.contact.normals import estimate_normals
from s4g_drake.contact.visibility import OcclusionTest
from s4g_drake.world.config import BinConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GripperGeometry
from s4g_drake.world.objects.model import MU_DYNAMIC
from s4g_drake.world.segmentation import object_points, segment

NMS_TRANSLATION = 0.03
NMS_ROTATION = np.radians(30.0)
SAMPLING_BETA = 5.0
MAX_GRASPS = 10
CANDIDATES = 2048
MAX_CHECKS = 400
REPAIR_BUDGET = 300
REPAIR_MIN_VOXELS = 10
REPAIR_NORMAL_RADIUS = 0.01
_BATCH = 64
_TIE = 1e-6
_FLIP = np.diag([1.0, -1.0, -1.0])
CONE_NORMAL_RADIUS = 0.01
ALIGN_BUDGET = 300
MAX_ALLOWANCE = 0.01
SEEN_CLEARANCE = 0.003
FAILED_REPAIR_MARGIN = 0.02  # m: a segment this near a failed repair's closing region holds the object it failed on
_CORE_MARGIN = 1e-4
_KEPT_ENVIRONMENTS = 4


class PolicyError(ValueError):
    """A selection policy whose options contradict each other or leave their range."""


@dataclass(frozen=True)
class SelectionPolicy:
    """Which of Algorithm 1's tests and fallbacks run (see the module docstring); the defaults are those of
    the `clear`, `evaluate` and `demo` commands. The detector, the evaluation, the clearing's GraspSelector,
    the trials and the CLI all select through one (`executable`).

    workcell_filter: the known bins (clutter and drop-off) and table are the environment (for callers that
        know the workcell: the evaluation and the clearing; the detector takes its environment as given).
    occlusion_filter: grasps whose hand reaches into the space hidden behind the observed surface are dropped.
    cone_filter: grasps whose seen contacts lie inside the friction cone come first.
    align: without an in-cone grasp, the candidates turned into the cone (`align_to_cone`); needs the cone filter.
    seen_preference: each tier is first taken from the grasps whose hand stays in view (`seen_camera`).
    repair: a cloud without an executable grasp takes its repaired candidates (`repair`).
    push_allowance: m; a cloud still without one takes the grasps whose fingers press observed points at
        most that far (`push_hand`).
    """

    workcell_filter: bool = True
    occlusion_filter: bool = False
    cone_filter: bool = True
    align: bool = True
    seen_preference: bool = True
    repair: bool = True
    push_allowance: float = 0.0

    def __post_init__(self) -> None:
        if self.align and not self.cone_filter:
            raise PolicyError("align turns grasps into the friction cone: it needs the cone filter")
        if not 0.0 <= self.push_allowance <= MAX_ALLOWANCE:
            raise PolicyError(f"--push-allowance must be between 0 and {MAX_ALLOWANCE} m, got {self.push_allowance}")

    def executable(self, grasps: GraspArray, cloud: np.ndarray, min_quality: float, max_grasps: int,
                   camera: np.ndarray | None, region: tuple[np.ndarray, np.ndarray] | None = None,
                   environment: np.ndarray | None = None, tiered: bool = False,
                   off_repairs: Callable[[GraspArray], np.ndarray] | None = None) -> Executable:
        """Algorithm 1 under this policy on a cloud seen from `camera` (None: no test that needs it): the
        executable set (`executable_set`), or with `tiered` all its tiers in order (`tiered_executable_set`);
        where that is empty, the repaired candidates' set, less those `off_repairs` marks (a mask of a
        GraspArray, e.g. `on_failed_segments`), then the set under the push allowance."""
        if len(grasps) == 0:
            return Executable(grasps)
        viewpoint = camera if self.occlusion_filter else None
        seen = camera if self.seen_preference else None
        tiers = self._tiers(cloud, min_quality, max_grasps, camera, region, environment, tiered)
        executable, preferred, first = tiers(grasps, viewpoint, seen)
        repaired = len(executable) == 0 and self.repair and camera is not None
        if repaired:
            executable, preferred, first = tiers(repair_candidates(grasps, cloud, min_quality, region, environment, camera), camera)
            if off_repairs is not None and len(executable):
                executable, preferred, first = _without(TieredSet(executable, preferred, first), off_repairs(executable))
        allowance = self.push_allowance if len(executable) == 0 else 0.0
        if allowance > 0.0:
            executable, preferred, first = tiers(grasps, viewpoint, seen, allowance)
        untiered = not (tiered and self.cone_filter and camera is not None)
        return Executable(executable, None if untiered else preferred, repaired, allowance, first)

    def _tiers(self, cloud: np.ndarray, min_quality: float, max_grasps: int, camera: np.ndarray | None,
               region: tuple[np.ndarray, np.ndarray] | None, environment: np.ndarray | None,
               tiered: bool) -> Callable[..., TieredSet]:
        """A function of candidates, occlusion viewpoint, visibility camera and push allowance to their set,
        its in-cone tier's size and its first non-empty tier's size: all tiers (`tiered_executable_set`) when
        `tiered` with the cone filter on a cloud, else the first (`executable_set`, leading whole)."""
        cone = camera if self.cone_filter else None

        def tiers(candidates: GraspArray, viewpoint: np.ndarray | None, seen: np.ndarray | None = None,
                  allowance: float = 0.0) -> TieredSet:
            if tiered and cone is not None and len(cloud):
                return tiered_executable_set(candidates, cloud, min_quality, max_grasps, region, environment, viewpoint, cone,
                                             self.align, allowance, seen)
            plain = executable_set(candidates, cloud, min_quality, max_grasps, region=region, environment=environment,
                                   viewpoint=viewpoint, cone_camera=cone, align=self.align, allowance=allowance, seen_camera=seen)
            return TieredSet(plain, len(plain), len(plain))

        return tiers


class Executable(NamedTuple):
    """A policy's executable set, best first: its leading `preferred` grasps are the in-cone tier (None: a
    set without tiers), `repaired` when the repair fallback ran, `allowance` (m) the push allowance it took.
    Its leading `first` grasps (None: all) are the first non-empty tier, the set the untiered call returns
    (`first_tier`)."""

    grasps: GraspArray
    preferred: int | None = None
    repaired: bool = False
    allowance: float = 0.0
    first: int | None = None

    @property
    def first_tier(self) -> GraspArray:
        """The first non-empty tier: what `SelectionPolicy.executable` returns without `tiered`."""
        return self.grasps if self.first is None else self.grasps[:self.first]


def settings(policy: SelectionPolicy) -> dict:
    """What decides which grasps the module returns, as a report records it: the policy's options and the
    module's constants (a report without "centring" predates the centring, one without "seen_clearance_m"
    the clearance)."""
    return asdict(policy) | {"candidates": CANDIDATES, "max_checks": MAX_CHECKS, "nms_translation_m": NMS_TRANSLATION,
                             "nms_rotation_deg": float(np.degrees(NMS_ROTATION)), "sampling_beta": SAMPLING_BETA,
                             "align_budget": ALIGN_BUDGET, "seen_clearance_m": SEEN_CLEARANCE, "centring": True}


def push_hand(allowance: float, gripper: GripperGeometry = GRIPPER) -> GripperGeometry:
    """The hand the observed cloud is judged against under a push allowance (m): outer faces, sides and
    tips `allowance` further in, the same opening (see the module docstring)."""
    if not 0.0 <= allowance <= MAX_ALLOWANCE:
        raise ValueError(f"push allowance must be in [0, {MAX_ALLOWANCE}] m, got {allowance}")
    return replace(gripper, half_outer_width=gripper.half_outer_width - allowance, finger_width=gripper.finger_width - allowance,
                   half_thickness=gripper.half_thickness - allowance, finger_length=gripper.finger_length - allowance)


def padded_hand(clearance: float, gripper: GripperGeometry = GRIPPER) -> GripperGeometry:
    """The hand grown by `clearance` (m) on every face of the fingers, pads included, and on the palm's
    sides: a point within that distance of the real hand lies inside it (the opening shrinks by 2·clearance)."""
    if not 0.0 <= clearance < gripper.max_opening / 2:
        raise ValueError(f"clearance must be in [0, {gripper.max_opening / 2}) m, got {clearance}")
    return replace(gripper, half_outer_width=gripper.half_outer_width + clearance, finger_width=gripper.finger_width + 2 * clearance,
                   half_thickness=gripper.half_thickness + clearance, finger_length=gripper.finger_length + clearance)


def friction_cone_cos(pad_mu: float = GRIPPER.pad_friction, object_mu: float = MU_DYNAMIC) -> float:
    """cos of the friction cone's half-angle for Drake's combined μ = 2 μ₁μ₂ / (μ₁ + μ₂)."""
    mu = 2.0 * pad_mu * object_mu / (pad_mu + object_mu)
    return float(1.0 / np.sqrt(1.0 + mu**2))


def inside_cone(scores: GraspScores, min_cos: float) -> np.ndarray:
    """Mask of grasps with a seen contact on at least one finger and every seen finger's cos α ≥ `min_cos`
    (a finger's cos is 0 when it has no seen contact)."""
    left, right = scores.left_cos, scores.right_cos
    seen = (left > 0) | (right > 0)
    return seen & ((left == 0) | (left >= min_cos)) & ((right == 0) | (right >= min_cos))


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of each rotation in an (..., 3, 3) stack."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def grasp_distance(pose: np.ndarray, others: np.ndarray) -> np.ndarray:
    """d(pose, others[k]) for one (4, 4) pose against (K, 4, 4) poses (see the module docstring)."""
    return grasp_distances(pose[None], others)[0]


def grasp_distances(poses: np.ndarray, others: np.ndarray) -> np.ndarray:
    """d(poses[i], others[k]) for (N, 4, 4) and (K, 4, 4) poses, shape (N, K).

    tr(R_iᵀ R_k) is the elementwise sum of R_i ∘ R_k, and the flipped twin's trace flips the signs of
    the last two columns' terms, so both angles come from two einsums without forming R_iᵀ R_k.
    """
    dt = np.linalg.norm(poses[:, None, :3, 3] - others[None, :, :3, 3], axis=-1)
    columns = np.einsum("nij,kij->nkj", poses[:, :3, :3], others[:, :3, :3])
    trace, flipped = columns.sum(-1), columns @ np.diag(_FLIP)[:3]
    theta = np.arccos(np.clip((np.maximum(trace, flipped) - 1.0) / 2.0, -1.0, 1.0))
    return np.maximum(dt / NMS_TRANSLATION, theta / NMS_ROTATION)


def non_maximum_suppression(grasps: GraspArray, max_grasps: int, collision_free: np.ndarray | None = None) -> np.ndarray:
    """Indices of the accepted grasps, in descending score order (Algorithm 1's loop).

    A grasp is accepted when it is collision-free (if `collision_free` is
    given) and at distance ≥ 1 from every grasp already accepted; the loop
    stops at `max_grasps`.
    """
    if max_grasps < 1:
        raise ValueError(f"max_grasps must be >= 1, got {max_grasps}")
    order = np.argsort(-grasps.scores, kind="stable")
    if collision_free is not None:
        order = order[np.asarray(collision_free, bool)[order]]
    accepted: list[int] = []
    for k in order:
        if len(accepted) == max_grasps:
            break
        if not accepted or grasp_distance(grasps.poses[k], grasps.poses[accepted]).min() >= 1.0:
            accepted.append(int(k))
    return np.array(accepted, dtype=int)


def _repair_moves() -> np.ndarray:
    """(225, 4, 4) moves in the grasp frame: approach offsets × closing-axis shifts × turns about the closing
    axis × tilts of the closing axis (0, ±5°, ±10° about the palm's normal, levelling a hand tilted across a
    thin object on the floor)."""
    moves = []
    for depth, shift, turn, tilt in product((0.0, 0.01, -0.01, -0.02, -0.03), (0.0, -0.01, 0.01),
                                            np.radians([0.0, -20.0, 20.0]), np.radians([0.0, -5.0, 5.0, -10.0, 10.0])):
        c, s, ct, st = np.cos(turn), np.sin(turn), np.cos(tilt), np.sin(tilt)
        about_closing = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        about_palm_normal = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
        move = np.eye(4)
        move[:3, :3] = about_closing @ about_palm_normal
        move[:3, 3] = (depth, shift, 0.0)
        moves.append(move)
    return np.array(moves)


REPAIR_MOVES = _repair_moves()


def _align_moves() -> np.ndarray:
    """(33, 4, 4) moves in the grasp frame: turns about the approach axis (0, ±10°, ... ±50°, smallest
    first) × approach offsets 0, −1 and +1 cm."""
    moves = []
    for depth in (0.0, -0.01, 0.01):
        for turn in np.radians([0.0, -10.0, 10.0, -20.0, 20.0, -30.0, 30.0, -40.0, 40.0, -50.0, 50.0]):
            move = np.eye(4)
            c, s = np.cos(turn), np.sin(turn)
            move[1:3, 1:3] = [[c, -s], [s, c]]
            move[0, 3] = depth
            moves.append(move)
    return np.array(moves)


ALIGN_MOVES = _align_moves()


def align_to_cone(grasps: GraspArray, cloud: np.ndarray, camera: np.ndarray, environment: np.ndarray | None = None,
                  budget: int = ALIGN_BUDGET) -> GraspArray:
    """The `budget` best grasps, each under its move of ALIGN_MOVES that puts its seen contacts inside the
    friction cone, collision-free on `cloud` and holding ≥ REPAIR_MIN_VOXELS voxels, with the best product
    of the seen fingers' cosines; grasps without such a move are dropped (see the module docstring)."""
    normals = _cone_normals(cloud, camera)
    if normals is None or len(grasps) == 0:
        return grasps[np.zeros(0, int)]
    return _aligned(grasps, _collision_judge(cloud, environment, normals), budget)


def _aligned(grasps: GraspArray, judge: GraspEvaluator | _PushJudge, budget: int = ALIGN_BUDGET) -> GraspArray:
    """`align_to_cone` judged by `judge` (the cloud with its camera-facing normals, and the environment). A
    grasp with a point where its palm stands under every move collides under each (`_palm_core_blocked`),
    so its moves are not judged; the others' are judged only until they collide (`skip_collided`)."""
    top = grasps[np.argsort(-grasps.scores, kind="stable")[:budget]]
    top = top[~_palm_core_blocked(top, judge)]
    moved = top.poses[:, None] @ ALIGN_MOVES[None]
    judged = judge.evaluate_moves(top.poses, ALIGN_MOVES, top.widths, skip_collided=True)
    fit = judged.collision_free & inside_cone(judged, friction_cone_cos()) & (judged.occupancy >= np.log(REPAIR_MIN_VOXELS))
    seen = np.where(judged.left_cos > 0, judged.left_cos, 1.0) * np.where(judged.right_cos > 0, judged.right_cos, 1.0)
    return _best_moves(top, moved, fit * (seen + _TIE))


def _palm_core_blocked(grasps: GraspArray, judge: GraspEvaluator | _PushJudge) -> np.ndarray:
    """Mask of the grasps with a point of `judge`'s cloud in balls on their approach axis that lie inside
    the palm under every move of ALIGN_MOVES: the moves turn the hand about that axis and shift it along
    it, so a ball as thick as the palm, within the depths every move's palm covers, is in each (by
    _CORE_MARGIN, beyond float32 rounding), and each move collides."""
    gripper = judge.gripper
    radius = min(gripper.half_thickness, gripper.half_outer_width) - _CORE_MARGIN
    depths = ALIGN_MOVES[:, 0, 3]
    first, last = depths.max() - gripper.palm_depth + radius, depths.min() - radius
    along = np.linspace(first, last, int(np.ceil((last - first) / radius)) + 1) if last >= first else np.zeros(0)
    centres = grasps.poses[:, None, :3, 3] + along[None, :, None] * grasps.poses[:, None, :3, 0]
    return judge.holds_point(centres.reshape(-1, 3), radius).reshape(len(grasps), len(along)).any(axis=1)


def repair(grasps: GraspArray, cloud: np.ndarray, camera: np.ndarray, environment: np.ndarray | None = None,
           budget: int = REPAIR_BUDGET) -> GraspArray:
    """The `budget` best grasps, each under its best collision-free, well-filled move of REPAIR_MOVES on
    `cloud` (see the module docstring), best first; grasps without such a move are dropped."""
    if len(grasps) == 0 or len(cloud) < 3:
        return grasps[np.zeros(0, int)]
    top = grasps[np.argsort(-grasps.scores, kind="stable")[:budget]]
    normals = estimate_normals(np.asarray(cloud, float), REPAIR_NORMAL_RADIUS, viewpoint=np.asarray(camera, float))
    judge = _collision_judge(cloud, environment, normals)
    moved = top.poses[:, None] @ REPAIR_MOVES[None]
    judged = judge.evaluate_moves(top.poses, REPAIR_MOVES, top.widths, skip_collided=True)
    full = judged.collision_free & (judged.occupancy >= np.log(REPAIR_MIN_VOXELS))
    return _best_moves(top, moved, full * (judged.antipodal * judged.occupancy + _TIE * (1.0 + judged.occupancy)))


def _best_moves(top: GraspArray, moved: np.ndarray, merit: np.ndarray) -> GraspArray:
    """Each grasp of `top` under its move (`moved`, (G, M, 4, 4)) of highest `merit` (G·M,), the first of
    equal ones; grasps whose best merit is 0 are dropped."""
    merit = merit.reshape(moved.shape[:2])
    best = merit.argmax(axis=1)
    keep = merit[np.arange(len(top)), best] > 0.0
    return GraspArray(moved[np.arange(len(top)), best][keep], top.scores[keep], top.widths[keep])


def executable_set(grasps: GraspArray, cloud: np.ndarray, min_quality: float, max_grasps: int = MAX_GRASPS,
                   region: tuple[np.ndarray, np.ndarray] | None = None,
                   environment: np.ndarray | None = None, viewpoint: np.ndarray | None = None,
                   cone_camera: np.ndarray | None = None, align: bool = False, allowance: float = 0.0,
                   seen_camera: np.ndarray | None = None) -> GraspArray:
    """Algorithm 1 on a proposer's grasps: best candidates, collision filter on `cloud`, NMS; best first.

    With `region` (a box, e.g. `cloud_ops.bin_interior`), grasps whose closing-region centre lies
    outside it are dropped first: the observed cloud has no object ids, and a grasp centred on a bin
    wall is collision-free against it. `environment` (M, 3) are samples of the known static scene
    (e.g. `scene_cloud.sample_workcell_cloud`: both bins and the table, also where the camera does not see
    them): a grasp is rejected when they enter a finger or the palm, or its closing region. With the
    camera's `viewpoint`, a grasp is also rejected when its hand reaches into the space hidden behind
    the observed surface (s4g_drake.contact.visibility). With `cone_camera` (the camera position), grasps whose
    seen contacts lie inside the friction cone are taken, and the plain set only when there are none (see
    the module docstring); with `align` too, the candidates turned into the cone (`align_to_cone`) are
    tried before that plain set. With
    `seen_camera` (the camera position), each of those tiers is first taken from the grasps whose hand
    stays out of the hidden space, and whole only when none does (the visibility preference). With an
    `allowance` (m), observed points may sit that far inside the hand (`push_hand`). Every test is off
    unless asked for: which run is a SelectionPolicy's choice (`SelectionPolicy.executable`, which adds
    the repair and push fallbacks).
    """
    if max_grasps < 1:
        raise ValueError(f"max_grasps must be >= 1, got {max_grasps}")
    judges = _Judges(cloud, environment, viewpoint, _cone_normals(cloud, cone_camera), allowance, seen_camera)
    return _preferred(grasps, judges, min_quality, max_grasps, region, align)


def on_failed_segments(cloud: np.ndarray, b: BinConfig, grasps: GraspArray, failed: np.ndarray,
                       margin: float = FAILED_REPAIR_MARGIN) -> np.ndarray:
    """Mask of `grasps` whose closing region holds points of a segment of `cloud`'s objects (in bin `b`,
    s4g_drake.world.segmentation) that lies within `margin` of a `failed` grasp's closing region ((K, 4, 4)
    poses): the grasps on the objects those grasps closed on, or beside, even where a failed grasp
    nudged its object by up to `margin`. A repair moves the hand, not the object, so an object it failed
    on fails it again until the object moves."""
    points = object_points(np.asarray(cloud, float).reshape(-1, 3), b)
    labels = segment(points)
    failed = np.asarray(failed, float).reshape(-1, 4, 4)
    if not (labels >= 0).any() or len(failed) == 0 or len(grasps) == 0:
        return np.zeros(len(grasps), bool)
    near = GRIPPER.in_closing_region(points, failed, margin).any(axis=0) & (labels >= 0)
    on_marked = np.isin(labels, labels[near])
    return (GRIPPER.in_closing_region(points, grasps.poses) & on_marked).any(axis=1)


def _without(tiered: TieredSet, drop: np.ndarray) -> TieredSet:
    """The set less the grasps `drop` marks, its tiers' leading counts kept to the grasps left."""
    keep = ~np.asarray(drop, bool)
    return TieredSet(tiered.grasps[keep], int(keep[:tiered.preferred].sum()), int(keep[:tiered.first].sum()))


def repair_candidates(grasps: GraspArray, cloud: np.ndarray, min_quality: float, region: tuple[np.ndarray, np.ndarray] | None,
                      environment: np.ndarray | None, camera: np.ndarray) -> GraspArray:
    """The grasps centred in `region` with quality ≥ `min_quality`, each under its best move (`repair`)."""
    return repair(_qualified(grasps, region, min_quality), cloud, camera, environment)


def _qualified(grasps: GraspArray, region: tuple[np.ndarray, np.ndarray] | None, min_quality: float) -> GraspArray:
    """The grasps centred in `region` with quality ≥ `min_quality`."""
    candidates = _in_region(grasps, region)
    return candidates[candidates.scores >= min_quality]


def _preferred(grasps: GraspArray, judges: _Judges, min_quality: float, max_grasps: int,
               region: tuple[np.ndarray, np.ndarray] | None, align: bool) -> GraspArray:
    """The first non-empty tier: in the friction cone given the cloud's normals (then, with `align`, the
    turned candidates in it), then the plain set; each with its hand in view first (a visibility camera)."""
    coned = judges.normals is not None
    tiers = _two_tiers(grasps, judges, min_quality, max_grasps, region, plain_only_while_empty=coned)
    ordered = [tiers.inside_seen, tiers.inside]
    if align and coned and len(tiers.inside) == 0:
        ordered += _aligned_tier(grasps, judges, min_quality, max_grasps, region)
    return next((tier for tier in [*ordered, tiers.plain_seen] if len(tier)), tiers.plain)


def _cone_normals(cloud: np.ndarray, camera: np.ndarray | None) -> np.ndarray | None:
    """The cloud's normals facing `camera` for the cone test; None without a camera or a cloud to fit."""
    if camera is None or len(cloud) < 3:
        return None
    return estimate_normals(np.asarray(cloud, float), CONE_NORMAL_RADIUS, viewpoint=np.asarray(camera, float))


def _aligned_tier(grasps: GraspArray, judges: _Judges, min_quality: float, max_grasps: int,
                  region: tuple[np.ndarray, np.ndarray] | None) -> list[GraspArray]:
    """Algorithm 1 with the cone test on the qualified candidates turned into the cone (`align_to_cone`):
    those with their hand in view (a visibility camera), and all."""
    qualified = _qualified(grasps, region, min_quality)
    turned = _aligned(qualified, judges.judge) if len(qualified) else qualified
    tiers = _two_tiers(turned, judges, min_quality, max_grasps, region, plain_only_while_empty=True)
    return [tiers.inside_seen, tiers.inside]


class TieredSet(NamedTuple):
    """An executable set in its tiers' order, best first: its leading `preferred` grasps are the in-cone tier,
    its leading `first` the first non-empty tier."""

    grasps: GraspArray
    preferred: int
    first: int


def tiered_executable_set(grasps: GraspArray, cloud: np.ndarray, min_quality: float, max_grasps: int,
                          region: tuple[np.ndarray, np.ndarray] | None, environment: np.ndarray | None,
                          viewpoint: np.ndarray | None, cone_camera: np.ndarray, align: bool = False,
                          allowance: float = 0.0, seen_camera: np.ndarray | None = None) -> TieredSet:
    """The executable set inside the friction cone, then the plain set's grasps at distance ≥ 1 from all
    of those (each tier best first), the in-cone tier's size, and the size of the first non-empty tier,
    which is the set `executable_set` returns (the in-cone tier, else the plain set in view, else the plain
    set). With `align`, an empty first tier is taken from the candidates turned into the cone
    (`align_to_cone`); with `seen_camera`, the first tier holds only the in-cone grasps whose hand stays in
    view where there are any, and each later tier lists those first; with an `allowance`, observed points
    may sit that far inside the hand (`push_hand`)."""
    judges = _Judges(cloud, environment, viewpoint, _cone_normals(cloud, cone_camera), allowance, seen_camera)
    tiers = _two_tiers(grasps, judges, min_quality, max_grasps, region)
    inside = [tiers.inside_seen, tiers.inside]
    if align and len(tiers.inside) == 0 and judges.normals is not None:
        inside = _aligned_tier(grasps, judges, min_quality, max_grasps, region)
    lead = next((tier for tier in inside if len(tier)), inside[-1])
    both = _concatenate_far([lead, inside[-1], tiers.plain_seen, tiers.plain])
    first = len(lead) or len(tiers.plain_seen) or len(both)
    return TieredSet(both, len(lead), first)


def _concatenate_far(tiers: list[GraspArray]) -> GraspArray:
    """The tiers in order, each grasp kept only at distance ≥ 1 from every grasp kept before it."""
    kept = tiers[0]
    for tier in tiers[1:]:
        if len(kept) and len(tier):
            tier = tier[grasp_distances(tier.poses, kept.poses).min(axis=1) >= 1.0]
        kept = GraspArray.concatenate([kept, tier])
    return kept


def _in_region(grasps: GraspArray, region: tuple[np.ndarray, np.ndarray] | None) -> GraspArray:
    """The grasps whose closing-region centre lies in the box `region` (all of them without one)."""
    if region is None:
        return grasps
    centres = GRIPPER.closing_centres(grasps.poses)
    return grasps[np.all((centres >= region[0]) & (centres <= region[1]), axis=1)]


class _Tiers(NamedTuple):
    """Algorithm 1's accepted grasps per tier, best first: in the friction cone and plain, each also
    restricted to the grasps whose hand stays out of the hidden space (`_seen`: all of them without a camera)."""

    inside_seen: GraspArray
    inside: GraspArray
    plain_seen: GraspArray
    plain: GraspArray


class _Judges:
    """The tests of one selection call on `cloud`, each built on first use and then shared by every tier and
    the alignment: the contact model of the cloud (with its cone `normals`) and the `environment`, under a
    push `allowance` (`_collision_judge`); the occlusion test from `viewpoint` (None: off); and the
    visibility preference from `seen_camera` (`_seen`; every grasp passes without it)."""

    def __init__(self, cloud: np.ndarray, environment: np.ndarray | None, viewpoint: np.ndarray | None,
                 normals: np.ndarray | None, allowance: float = 0.0, seen_camera: np.ndarray | None = None) -> None:
        self.cloud, self.environment, self.viewpoint = cloud, environment, viewpoint
        self.normals, self.allowance, self.seen_camera = normals, allowance, seen_camera

    @cached_property
    def judge(self) -> GraspEvaluator | _PushJudge:
        return _collision_judge(self.cloud, self.environment, self.normals, self.allowance)

    @cached_property
    def occlusion(self) -> OcclusionTest | None:
        return OcclusionTest.of(self.cloud, self.viewpoint) if self.viewpoint is not None and len(self.cloud) else None

    @cached_property
    def seen(self) -> Callable[[GraspArray], np.ndarray]:
        judge = self.judge if isinstance(self.judge, GraspEvaluator) else None
        return _seen(self.cloud, self.seen_camera, self.environment, judge)


def _two_tiers(grasps: GraspArray, judges: _Judges, min_quality: float, max_grasps: int,
               region: tuple[np.ndarray, np.ndarray] | None, plain_only_while_empty: bool = False) -> _Tiers:
    """Algorithm 1 with the cone test on the cloud's normals (empty without them) and without it, each also
    with the visibility preference's test, from one pass that evaluates each grasp once for all (`judges`).
    With `plain_only_while_empty`, the plain tiers stop taking grasps once the cone tier has one (its
    caller then needs only the cone tiers). The viewpoint's occlusion test, by contrast, is required of
    every tier."""
    grasps = _in_region(grasps, region)
    order = np.argsort(-grasps.scores, kind="stable")[:CANDIDATES]
    good = grasps[order[grasps.scores[order] >= min_quality]]
    if len(good) == 0:
        return _Tiers(good, good, good, good)
    coned, seeing = judges.normals is not None, judges.seen_camera is not None
    min_cos = friction_cone_cos()

    def clear(batch: GraspArray) -> np.ndarray:
        scores = judges.judge.evaluate(batch.poses, batch.widths, skip_collided=True)
        free = scores.collision_free.copy()
        if judges.occlusion is not None:
            free[free] = judges.occlusion.passes(batch.poses[free], batch.widths[free])
        cone = free & inside_cone(scores, min_cos) if coned else np.zeros(len(batch), bool)
        in_view = np.zeros(len(batch), bool)
        in_view[free] = judges.seen(batch[free])
        return np.column_stack([cone & in_view, cone, free & in_view, free])

    def taking(accepted: list[list[int]]) -> list[bool]:
        plain = not (plain_only_while_empty and accepted[1])
        return [coned and seeing, coned, plain and seeing, plain]

    tiers = [_centred(good[i], judges.judge, lambda batch, t=t: clear(batch)[:, t])
             for t, i in enumerate(_accept_in_order(good, clear, max_grasps, taking, 4))]
    if not seeing:
        tiers[0], tiers[2] = tiers[1], tiers[3]
    return _Tiers(*tiers)


def centre_on_contacts(grasps: GraspArray, scores: GraspScores) -> GraspArray:
    """The grasps moved along their closing axis to midway between their two fingers' outermost contacts
    (`GraspScores.middle` in `scores`, the grasps' scores on a cloud with normals), where both fingers
    have contacts; the others as they are. The coupled fingers close symmetrically about the grasp
    frame, so an object off the middle is pushed by the first finger before the second one touches it."""
    poses = grasps.poses.copy()
    poses[:, :3, 3] += poses[:, :3, 1] * scores.middle[:, None]
    return GraspArray(poses, grasps.scores, grasps.widths)


def _centred(tier: GraspArray, judge: GraspEvaluator | _PushJudge, passes: Callable[[GraspArray], np.ndarray]) -> GraspArray:
    """Each grasp of an accepted tier centred on its seen contacts (`centre_on_contacts`) where the
    centred hand still `passes` the tier's tests and stays at NMS distance ≥ 1 from the tier's other
    grasps (as they stand then), else as accepted: the tier keeps Algorithm 1's spacing."""
    if len(tier) == 0:
        return tier
    moved = centre_on_contacts(tier, judge.evaluate(tier.poses, tier.widths))
    poses = tier.poses.copy()
    for k in np.flatnonzero(passes(moved)):
        others = np.delete(poses, k, axis=0)
        if len(others) == 0 or grasp_distance(moved.poses[k], others).min() >= 1.0:
            poses[k] = moved.poses[k]
    return GraspArray(poses, tier.scores, tier.widths)


def _seen(cloud: np.ndarray, camera: np.ndarray | None, environment: np.ndarray | None,
          judge: GraspEvaluator | None = None) -> Callable[[GraspArray], np.ndarray]:
    """Mask function of the grasps whose hand stays out of the space hidden from `camera` and clears the
    cloud and `environment` by SEEN_CLEARANCE (all grasps without a camera). `judge`, the full hand's
    evaluator of the same cloud and environment, lends its voxel grid. The padded hand's pads stand
    SEEN_CLEARANCE inside the real ones, so it is judged at widths that much narrower on each side."""
    if camera is None or len(cloud) == 0:
        return lambda grasps: np.ones(len(grasps), bool)
    occlusion = OcclusionTest.of(cloud, camera)
    padded = padded_hand(SEEN_CLEARANCE)
    clearance = judge.with_gripper(padded) if judge is not None else _collision_judge(cloud, environment, gripper=padded)

    def passes(grasps: GraspArray) -> np.ndarray:
        narrower = np.maximum(grasps.widths - 2 * SEEN_CLEARANCE, 0.0)
        clear = ~clearance.evaluate(grasps.poses, narrower, skip_collided=True).collided
        return occlusion.passes(grasps.poses, grasps.widths) & clear

    return passes


def _collision_judge(cloud: np.ndarray, environment: np.ndarray | None, normals: np.ndarray | None = None,
                     allowance: float = 0.0, gripper: GripperGeometry = GRIPPER) -> GraspEvaluator | _PushJudge:
    """The observed cloud as one object (id 0) and the environment as another (id -1), judged against
    `gripper`: collision-free then means no point in a finger or the palm, and no environment point in the
    closing region. Without the cloud's `normals` only the collision test is meaningful. With an
    `allowance`, both are judged against `push_hand(allowance)` and the environment also against the full
    hand (`_PushJudge`). The environment joins a cloud as its voxel groups, made once per environment
    (`_environment_part`)."""
    static = np.zeros((0, 3)) if environment is None else np.asarray(environment, float).reshape(-1, 3)
    points = np.concatenate([np.asarray(cloud, float), static])
    ids = np.r_[np.zeros(len(cloud), int), np.full(len(static), -1)]
    up = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    if normals is not None:
        up[:len(cloud)] = normals
    part = _environment_part(static) if len(cloud) and len(static) else None
    judged = (points, up, ids) if part is None else (points[:len(cloud)], up[:len(cloud)], ids[:len(cloud)])
    if allowance == 0.0:
        return GraspEvaluator(*judged, gripper, static=part)
    walls = GraspEvaluator(static, up[len(cloud):], ids[len(cloud):]) if len(static) else None
    return _PushJudge(GraspEvaluator(*judged, push_hand(allowance), static=part), walls)


_ENVIRONMENTS: dict[bytes, VoxelPart] = {}


def _environment_part(static: np.ndarray) -> VoxelPart:
    """The environment's points (id -1, normals up) grouped on the contact model's voxel grid, kept for
    the next calls with the same points (the workcell's: the same at every detection), by their digest."""
    key = hashlib.blake2b(np.ascontiguousarray(static).tobytes(), digest_size=16).digest()
    if key not in _ENVIRONMENTS:
        if len(_ENVIRONMENTS) >= _KEPT_ENVIRONMENTS:
            del _ENVIRONMENTS[next(iter(_ENVIRONMENTS))]
        _ENVIRONMENTS[key] = VoxelPart.of(static, np.tile([0.0, 0.0, 1.0], (len(static), 1)), np.full(len(static), -1))
    return _ENVIRONMENTS[key]


@dataclass(frozen=True)
class _PushJudge:
    """A thinner hand's scores with the known environment still kept out of the full hand."""

    thin: GraspEvaluator
    walls: GraspEvaluator | None

    @property
    def gripper(self) -> GripperGeometry:
        return self.thin.gripper

    def holds_point(self, centres: np.ndarray, radius: float) -> np.ndarray:
        return self.thin.holds_point(centres, radius)

    def evaluate(self, poses: np.ndarray, widths: np.ndarray | None = None, skip_collided: bool = False) -> GraspScores:
        scores = self.thin.evaluate(poses, widths, skip_collided)
        return scores if self.walls is None else _walled(scores, self.walls.evaluate(poses, widths, skip_collided=True))

    def evaluate_moves(self, poses: np.ndarray, moves: np.ndarray, widths: np.ndarray | None = None,
                       skip_collided: bool = False) -> GraspScores:
        scores = self.thin.evaluate_moves(poses, moves, widths, skip_collided)
        return scores if self.walls is None else _walled(scores, self.walls.evaluate_moves(poses, moves, widths, True))


def _walled(scores: GraspScores, walls: GraspScores) -> GraspScores:
    """The thin hand's `scores`, collision-free only where the full hand's `walls` scores did not collide."""
    free = scores.collision_free & ~walls.collided
    return replace(scores, collision_free=free, score=scores.score * free)


def _accept_in_order(good: GraspArray, clear: Callable[[GraspArray], np.ndarray], max_grasps: int,
                     taking: Callable[[list[list[int]]], list[bool]], tiers: int) -> list[np.ndarray]:
    """Per tier, the indices of `good` (sorted best first) that Algorithm 1 accepts, with lazy, budgeted
    tests: `clear` maps grasps to an (n, tiers) mask (column t: passes tier t's test), and `taking(accepted)`
    says which of the `tiers` still take grasps.

    For each tier, only grasps at distance ≥ 1 from every grasp it accepted so far are tested, in batches
    of _BATCH, and at most MAX_CHECKS in all; within a batch the acceptances are sequential, as in the
    plain loop. Each tier so gets what it would alone, while a grasp two tiers test is evaluated once.
    """
    accepted: list[list[int]] = [[] for _ in range(tiers)]
    checks = [0] * tiers
    for start in range(0, len(good), _BATCH):
        open_ = [wanted and checks[t] < MAX_CHECKS and len(accepted[t]) < max_grasps for t, wanted in enumerate(taking(accepted))]
        if not any(open_):
            break
        batch = np.arange(start, min(start + _BATCH, len(good)))
        tested = [_far(good, batch, accepted[t])[:MAX_CHECKS - checks[t]] if open_[t] else batch[:0] for t in range(tiers)]
        for t in range(tiers):
            checks[t] += len(tested[t])
        union = np.unique(np.concatenate(tested))
        if len(union) == 0:
            continue
        passes = clear(good[union])
        for row, k in enumerate(union):
            for t in range(tiers):
                if passes[row, t] and k in tested[t] and len(accepted[t]) < max_grasps and len(_far(good, [k], accepted[t])):
                    accepted[t].append(int(k))
    return [np.array(a, dtype=int) for a in accepted]


def _far(good: GraspArray, indices, accepted: list[int]) -> np.ndarray:
    """The `indices` of grasps at distance ≥ 1 from every accepted one."""
    indices = np.asarray(indices, dtype=int)
    if not accepted or len(indices) == 0:
        return indices
    return indices[grasp_distances(good.poses[indices], good.poses[accepted]).min(axis=1) >= 1.0]


@dataclass(frozen=True, eq=False)
class Selection:
    """The executable set (NMS survivors, best first), the sampling probabilities, the drawn index, and
    whether the set came from the repair fallback.

    `preferred` (None: no tiers) is the size of the leading tier (`tiered_executable_set`, the grasps
    inside the friction cone): the first draw and its probabilities cover it alone, and the grasps after
    it are drawn only once it is spent. With 0 (no grasp in the cone) the draw covers them all.
    `allowance` (m) is the push allowance the set needed (`push_hand`; 0: clear of every observed point).
    """

    executable: GraspArray
    probabilities: np.ndarray
    chosen: int
    repaired: bool = False
    preferred: int | None = None
    allowance: float = 0.0

    @property
    def empty(self) -> bool:
        """Whether no grasp was found (EMPTY_SELECTION; a selection Algorithm 1 makes holds at least one)."""
        return len(self.executable) == 0


EMPTY_SELECTION = Selection(GraspArray.from_grasps([]), np.zeros(0), -1)  # "no grasp found", typed for a port


def sampling_probabilities(scores: np.ndarray, beta: float = SAMPLING_BETA) -> np.ndarray:
    """p_k = exp(β s_k) / Σ exp(β s_l), computed stably."""
    z = beta * (np.asarray(scores, float) - np.max(scores))
    weights = np.exp(z)
    return weights / weights.sum()


def select(grasps: GraspArray, max_grasps: int, rng: np.random.Generator, collision_free: np.ndarray | None = None) -> Selection | None:
    """Algorithm 1: NMS then a weighted draw; None when no grasp survives ("no grasp found")."""
    keep = non_maximum_suppression(grasps, max_grasps, collision_free)
    if len(keep) == 0:
        return None
    executable = grasps[keep]
    probabilities = sampling_probabilities(executable.scores)
    return Selection(executable, probabilities, int(rng.choice(len(keep), p=probabilities)))
