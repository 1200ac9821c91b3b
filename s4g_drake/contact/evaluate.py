"""The gripper contact model: scores of grasp poses against a point cloud.

For a pose h (grasp frame, see s4g_drake/world/grasp.py) and the cloud P:

* antipodal s_a: the contacts are the closing-region points nearest each finger
  that face it — on the left (+y) side the points with outward normal n·y > 0
  within `contact_depth` (5 mm) of the one farthest towards +y, likewise on the
  right. s_a = mean(n·y) over the left contacts × mean(−n·y) over the right
  ones, each mean weighted by the cosine itself (the contact's area projected
  onto the pad); a side without contacts gives 0. Counting only the points that
  face the finger keeps a thin wall's far face out of the near finger's contacts.
* occupancy s_o = min(ln |P_close|, 6), |P_close| being the number of 5 mm
  voxels of the cloud inside the closing region (the paper's count on the
  voxel-downsampled cloud); 0 when it is empty (or holds one voxel).
* collision-free s_c: no cloud point inside a finger or the palm, and the
  closing region holds points of exactly one object (id ≥ 0): none at all,
  two objects, or bin/table points make s_c = 0. The fingers stand at the
  grasp's pre-grasp opening (GripperGeometry.pregrasp_opening of its width),
  or at the full opening for grasps given without widths.
* score s = s_a · s_o · s_c, at most 6.

Everything is judged on the voxel grid: the cloud is reduced to one point per
(voxel, id, facing direction) — mean position, mean normal — so collision and
contacts are resolved to about half a voxel (2.5 mm, within the pad's 3 mm
deformation), while a thin wall keeps both faces and their opposite normals.

Grasps are processed in blocks whose centres share a 6 cm cell: one ball query
gives the block's neighbourhood, one matrix product moves it into every grasp
frame of the block, and per-grasp results come from bincount and ufunc.at.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from s4g_drake.contact.candidates import grasp_candidates
from s4g_drake.contact.normals import check_cloud, segment_sum, smooth_normals
from s4g_drake.contact.pairs import antipodal_pairs
from s4g_drake.world.cloud_ops import packed_keys
from s4g_drake.world.geometry import as_rigid_transforms, perturbations, se3_exp
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GripperGeometry
from s4g_drake.world.scene_record import OTHER_ID

MAX_OCCUPANCY = 6.0
_CELL = 0.06
_BLOCK_ENTRIES = 2_000_000
_FACING = 1e-9


@dataclass(frozen=True, eq=False)
class GraspScores:
    """Per-grasp contact-model results, all (N,) arrays; `score` = antipodal · occupancy · collision_free.

    `collided` is the bare geometric test (a point inside a finger or the palm); `collision_free`
    (s_c) also needs the closing region to hold points of exactly one object. `left_cos` and
    `right_cos` are the two fingers' contact cosines (0 for a finger without contacts); s_a is their
    product. `width` is the closing region's points' extent along the closing axis; `middle` is the
    closing-axis coordinate (grasp frame) midway between the two fingers' outermost contacts, where the
    coupled pads meet the object together (0 unless both fingers have contacts).
    """

    antipodal: np.ndarray
    occupancy: np.ndarray
    collision_free: np.ndarray
    object_id: np.ndarray
    width: np.ndarray
    score: np.ndarray
    collided: np.ndarray
    left_cos: np.ndarray
    right_cos: np.ndarray
    middle: np.ndarray

    def __len__(self) -> int:
        return len(self.score)

    def __getitem__(self, index: Any) -> GraspScores:
        return GraspScores(*(getattr(self, f.name)[index] for f in fields(self)))

    @classmethod
    def concatenate(cls, parts: list[GraspScores]) -> GraspScores:
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


@dataclass(frozen=True)
class _Regions:
    """The hand's grasp-frame regions read from a GripperGeometry, and the bounding box of the fully
    open hand (every opening's hand lies inside it).

    The fingers and the closing region depend on each grasp's opening: for the points `q` (M, 3)
    of grasps whose openings are `half_open` (M,) halved, the closing region is
    0 ≤ x ≤ finger_length, |y| ≤ half_open, |z| ≤ half_thickness, and the fingers are the slabs
    half_open < |y| ≤ half_open + finger_width beside it.
    """

    finger_length: float
    finger_width: float
    half_thickness: float
    palm: tuple[np.ndarray, np.ndarray]
    centre: np.ndarray
    half: np.ndarray

    @classmethod
    def of(cls, gripper: GripperGeometry) -> _Regions:
        finger_centres, finger_halves = gripper.finger_boxes()
        palm_centre, palm_half = gripper.palm_box()
        centres, halves = np.vstack([finger_centres, palm_centre]), np.vstack([finger_halves, palm_half])
        lo, hi = (centres - halves).min(axis=0), (centres + halves).max(axis=0)
        return cls(gripper.finger_length, gripper.finger_width, gripper.half_thickness,
                   (palm_centre - palm_half, palm_centre + palm_half), (lo + hi) / 2, (hi - lo) / 2)

    def _beside_fingers(self, q: np.ndarray) -> np.ndarray:
        return (q[:, 0] >= 0.0) & (q[:, 0] <= self.finger_length) & (np.abs(q[:, 2]) <= self.half_thickness)

    def in_close(self, q: np.ndarray, half_open: np.ndarray) -> np.ndarray:
        return self._beside_fingers(q) & (np.abs(q[:, 1]) <= half_open)

    def in_body(self, q: np.ndarray, half_open: np.ndarray) -> np.ndarray:
        """Inside a finger or the palm."""
        in_finger = self._beside_fingers(q) & (np.abs(q[:, 1]) <= half_open + self.finger_width)
        return in_finger | _in_box(q, *self.palm)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) of the bounding box."""
        signs = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0])).reshape(3, -1).T
        return self.centre + signs * self.half


def _in_box(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of the rows of (..., 3) `q` inside the axis-aligned box [lo, hi]."""
    inside = (q[..., 0] >= lo[0]) & (q[..., 0] <= hi[0])
    inside &= (q[..., 1] >= lo[1]) & (q[..., 1] <= hi[1])
    return inside & (q[..., 2] >= lo[2]) & (q[..., 2] <= hi[2])


@dataclass(frozen=True)
class _VoxelCloud:
    """The cloud on a voxel grid: one point per (voxel, id, facing) group — its mean position
    (float32) and mean normal — and, per voxel, its largest group as the representative.

    Facing is the signed axis along which the normal points most, so a thin
    wall's two faces, or an edge's two faces, never merge into one point.
    """

    points: np.ndarray
    normals: np.ndarray
    ids: np.ndarray
    representative: np.ndarray
    tree: cKDTree

    @classmethod
    def of(cls, points: np.ndarray, normals: np.ndarray, ids: np.ndarray, size: float) -> _VoxelCloud:
        _, voxel = np.unique(packed_keys(np.floor(points / size).astype(np.int64)), return_inverse=True)
        axis = np.argmax(np.abs(normals), axis=1)
        facing = 2 * axis + (normals[np.arange(len(normals)), axis] < 0)
        keys = packed_keys(np.stack([voxel, ids, facing], axis=1))
        _, first, group, count = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
        mean_normal = segment_sum(group, normals, len(count))
        mean_normal /= np.maximum(np.linalg.norm(mean_normal, axis=1, keepdims=True), 1e-12)
        centroids = segment_sum(group, points, len(count)) / count[:, None]
        order = np.lexsort((-count, voxel[first]))
        leads = np.r_[True, np.diff(voxel[first][order]) != 0]
        representative = np.zeros(len(count), dtype=bool)
        representative[order[leads]] = True
        return cls(centroids.astype(np.float32), mean_normal, ids[first], representative, cKDTree(centroids))


@dataclass(frozen=True)
class _Local:
    """Cloud points inside the gripper boxes of a block of grasps: grasp index, point index, grasp-frame q."""

    grasp: np.ndarray
    point: np.ndarray
    q: np.ndarray

    def __getitem__(self, mask: np.ndarray) -> _Local:
        return _Local(self.grasp[mask], self.point[mask], self.q[mask])


def _segment_extreme(g: np.ndarray, values: np.ndarray, n: int, ufunc: np.ufunc, empty: float) -> np.ndarray:
    """Per-group maximum or minimum (`ufunc`) of `values`, `empty` for groups without any."""
    out = np.full(n, empty)
    ufunc.at(out, g, values)
    return out


class GraspEvaluator:
    """Scores grasp poses against one cloud (see the module docstring for the model).

    `normals` are outward unit normals, smoothed by :func:`smooth_normals` as in
    the paper; `ids` label each point (objects ≥ 0, TABLE_ID, BIN_ID, OTHER_ID).
    """

    def __init__(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        ids: np.ndarray,
        gripper: GripperGeometry = GRIPPER,
        voxel: float = 0.005,
        contact_depth: float = 0.005,
    ) -> None:
        if ids is None:
            raise ValueError("GraspEvaluator needs point ids")
        if voxel <= 0 or contact_depth <= 0:
            raise ValueError(f"voxel and contact_depth must be > 0, got {voxel} and {contact_depth}")
        self.gripper = gripper
        self.voxel = voxel
        self.contact_depth = contact_depth
        self._regions = _Regions.of(gripper)
        self._cloud = _VoxelCloud.of(*check_cloud(points, normals, ids), voxel)

    def with_gripper(self, gripper: GripperGeometry) -> GraspEvaluator:
        """The same cloud judged against another hand, sharing its voxel grid (no rebuild)."""
        other = copy.copy(self)
        other.gripper, other._regions = gripper, _Regions.of(gripper)
        return other

    def evaluate(self, poses: np.ndarray, widths: np.ndarray | None = None) -> GraspScores:
        """Scores of (N, 4, 4) grasp poses; with `widths` (N,), each hand at its pre-grasp opening."""
        poses = as_rigid_transforms(poses)
        return self._evaluate(poses, np.eye(4)[None], self._openings(widths, len(poses)))

    def evaluate_robust(self, poses: np.ndarray, twists: np.ndarray | None = None,
                        widths: np.ndarray | None = None) -> GraspScores:
        """Scores with `score` = min over the perturbed poses h·exp(ξ̂_j) of s_a·s_o·s_c.

        `twists` (M, 6) default to :func:`perturbations`; the unperturbed pose is
        always included, so the robust score never exceeds the plain one. The
        other fields are those of the unperturbed poses. The hand keeps its
        opening (from `widths`, as in :meth:`evaluate`) at every perturbed pose.
        """
        twists = perturbations() if twists is None else np.asarray(twists, dtype=float)
        moves = se3_exp(twists)[np.any(twists != 0, axis=1)]
        poses = as_rigid_transforms(poses)
        return self._evaluate(poses, np.concatenate([np.eye(4)[None], moves]), self._openings(widths, len(poses)))

    def _openings(self, widths: np.ndarray | None, n: int) -> np.ndarray:
        """Each grasp's pad-to-pad opening: the full one without widths, else the hand's pre-grasp opening."""
        if widths is None:
            return np.full(n, self.gripper.max_opening)
        widths = np.asarray(widths, dtype=float).reshape(-1)
        if len(widths) != n:
            raise ValueError(f"{len(widths)} widths for {n} grasp poses")
        self.gripper.check_widths(widths)
        return self.gripper.pregrasp_opening(widths)

    def _evaluate(self, poses: np.ndarray, moves: np.ndarray, openings: np.ndarray) -> GraspScores:
        """Scores at `poses` (moves[0] is the identity), the score the minimum over poses · moves.

        Every move keeps the gripper inside its bounding box grown by `slack`,
        the farthest any corner moves, so one neighbourhood serves them all.
        """
        corners = self._regions.corners()
        moved = corners @ moves[:, :3, :3].transpose(0, 2, 1) + moves[:, None, :3, 3]
        slack = float(np.linalg.norm(moved - corners, axis=2).max())
        centres = poses[:, :3, :3] @ self._regions.centre + poses[:, :3, 3]
        radius = float(np.linalg.norm(self._regions.half + slack))
        blocks = list(self._blocks(centres, radius)) if len(poses) else []
        if not blocks:
            return GraspScores(*(np.zeros(0, dtype) for dtype in (float, float, bool, int, float, float, bool, float, float, float)))
        parts = [self._evaluate_block(poses[grasps], openings[grasps] / 2, near, moves, slack) for grasps, near in blocks]
        order = np.concatenate([grasps for grasps, _ in blocks])
        return GraspScores.concatenate(parts)[np.argsort(order)]

    def _blocks(self, centres: np.ndarray, radius: float) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Blocks of grasps whose centres share a cell, each with the cloud points that can reach them."""
        _, cell = np.unique(packed_keys(np.floor(centres / _CELL).astype(np.int64)), return_inverse=True)
        order = np.argsort(cell, kind="stable")
        for group in np.split(order, np.flatnonzero(np.diff(cell[order])) + 1):
            lo, hi = centres[group].min(axis=0), centres[group].max(axis=0)
            reach = radius + np.linalg.norm(hi - lo) / 2
            near = np.asarray(self._cloud.tree.query_ball_point((lo + hi) / 2, reach), dtype=np.intp)
            size = max(1, _BLOCK_ENTRIES // max(len(near), 1))
            for start in range(0, len(group), size):
                yield group[start:start + size], near

    def _evaluate_block(self, poses: np.ndarray, half_open: np.ndarray, near: np.ndarray, moves: np.ndarray,
                        slack: float) -> GraspScores:
        """Scores of one block (hands open to `half_open` × 2); a grasp leaves the later moves once its score is 0."""
        if len(moves) > 1:
            near = near[self._inside(self._transform(poses, near), slack).any(axis=1)]
        base = self._score(poses, half_open, self._local(poses, near))
        score = base.score.copy()
        for move in moves[1:]:
            alive = np.flatnonzero(score > 0)
            if alive.size == 0:
                break
            moved = poses[alive] @ move
            score[alive] = np.minimum(score[alive], self._score(moved, half_open[alive], self._local(moved, near)).score)
        return replace(base, score=score)

    def _transform(self, poses: np.ndarray, near: np.ndarray) -> np.ndarray:
        """The points `near` in every grasp frame of the block, relative to the bounding-box centre.

        (U, 3, G) values Rᵀ(p − t) − centre from one matrix product; the axis
        sits in the middle so each coordinate is contiguous across grasps.
        """
        R = poses[:, :3, :3]
        offset = np.einsum("gji,gj->ig", R, poses[:, :3, 3]) + self._regions.centre[:, None]
        q = self._cloud.points[near] @ R.transpose(1, 2, 0).reshape(3, -1).astype(np.float32)
        return q.reshape(len(near), 3, len(poses)) - offset.astype(np.float32)

    def _inside(self, q: np.ndarray, grow: float = 0.0) -> np.ndarray:
        """(U, G) mask of the transformed points inside the bounding box grown by `grow`."""
        half = self._regions.half + grow
        inside = np.abs(q[:, 0]) <= half[0]
        inside &= np.abs(q[:, 1]) <= half[1]
        inside &= np.abs(q[:, 2]) <= half[2]
        return inside

    def _local(self, poses: np.ndarray, near: np.ndarray) -> _Local:
        """The (grasp, point) pairs inside each grasp's bounding box, with their grasp-frame coordinates."""
        q = self._transform(poses, near)
        point, grasp = np.nonzero(self._inside(q))
        return _Local(grasp, near[point], q[point, :, grasp] + self._regions.centre)

    def _score(self, poses: np.ndarray, half_open: np.ndarray, local: _Local) -> GraspScores:
        """Contact-model scores of poses, hands open to `half_open` × 2, from the points inside their gripper boxes."""
        n, cloud = len(poses), self._cloud
        point_half_open = half_open[local.grasp]
        in_close = self._regions.in_close(local.q, point_half_open)
        # A point on a pad face belongs to the closing region: contact, not collision.
        collided = np.bincount(local.grasp[self._regions.in_body(local.q, point_half_open) & ~in_close], minlength=n) > 0
        close = local[in_close]
        occupied = np.bincount(close.grasp[cloud.representative[close.point]], minlength=n)
        occupancy = np.minimum(np.log(np.maximum(occupied, 1)), MAX_OCCUPANCY)
        ids = cloud.ids[close.point]
        lowest = _segment_extreme(close.grasp, ids, n, np.minimum, np.iinfo(np.int64).max)
        highest = _segment_extreme(close.grasp, ids, n, np.maximum, np.iinfo(np.int64).min)
        single = (lowest == highest) & (lowest >= 0)
        y = close.q[:, 1]
        span = _segment_extreme(close.grasp, y, n, np.maximum, -np.inf)
        span -= _segment_extreme(close.grasp, y, n, np.minimum, np.inf)
        normal_y = (cloud.normals[close.point] * poses[close.grasp, :3, 1]).sum(axis=1)
        (left, left_reach), (right, right_reach) = (self._side(close.grasp, y, normal_y, sign, n) for sign in (1.0, -1.0))
        antipodal = left * right
        collision_free = single & ~collided
        both = np.isfinite(left_reach) & np.isfinite(right_reach)
        middle = np.zeros(n)
        middle[both] = (left_reach[both] - right_reach[both]) / 2
        return GraspScores(antipodal, occupancy, collision_free, np.where(single, lowest, OTHER_ID),
                           np.where(np.isfinite(span), span, 0.0), antipodal * occupancy * collision_free, collided,
                           left, right, middle)

    def _side(self, g: np.ndarray, y: np.ndarray, normal_y: np.ndarray, sign: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """cos α over one finger's contacts (the facing points within contact_depth of the extreme one), and
        how far that extreme one reaches towards the finger (sign · y; −inf without contacts).

        Each contact is weighted by cos α, its area as projected onto the pad: a
        surface running along the closing axis, which the pad does not press,
        barely counts. A point faces the finger when cos α > _FACING, so a normal
        perpendicular to the closing axis up to rounding is no contact.
        """
        facing = sign * normal_y
        front = facing > _FACING
        reach = sign * y
        extreme = _segment_extreme(g[front], reach[front], n, np.maximum, -np.inf)
        contact = front & (reach >= extreme[g] - self.contact_depth)
        weight = np.bincount(g[contact], weights=facing[contact], minlength=n)
        return np.bincount(g[contact], weights=facing[contact] ** 2, minlength=n) / np.maximum(weight, 1e-12), extreme


def complete_scene_judge(points: np.ndarray, normals: np.ndarray, ids: np.ndarray) -> GraspEvaluator:
    """The judge of a complete scene's cloud (every object, the bin and the table: s4g_drake.world.scene_cloud): the
    contact model of the real hand, which labels the training data, judges Table 1 and the clearing's
    grasps, and gives the oracle its grasps."""
    return GraspEvaluator(points, normals, ids)


def lowest_hand_point(poses: np.ndarray, gripper: GripperGeometry = GRIPPER, widths: np.ndarray | None = None) -> np.ndarray:
    """World height (N,) of the lowest point of each pose's hand: the palm and the fingers, these at the
    pre-grasp opening of `widths`, or at the full opening without them.

    The lowest point of a box is one of its corners, so the minimum over the palm's 8 corners and
    the fingers' 8 outer corners is exact.
    """
    poses = np.asarray(poses, float).reshape(-1, 4, 4)
    openings = np.full(len(poses), gripper.max_opening) if widths is None else gripper.pregrasp_opening(widths)
    signs = np.array(np.meshgrid([0.0, 1.0], [-1.0, 1.0], [-1.0, 1.0], indexing="ij")).reshape(3, -1).T
    palm = np.column_stack([-gripper.palm_depth * signs[:, 0], gripper.half_outer_width * signs[:, 1],
                            gripper.half_thickness * signs[:, 2]])
    rows = poses[:, 2, :3]
    lowest_palm = (rows @ palm.T).min(axis=1)
    finger_y = (openings / 2 + gripper.finger_width)[:, None] * signs[None, :, 1]
    finger_z = (rows[:, 0:1] * gripper.finger_length * signs[None, :, 0] + rows[:, 1:2] * finger_y
                + rows[:, 2:3] * gripper.half_thickness * signs[None, :, 2])
    return poses[:, 2, 3] + np.minimum(lowest_palm, finger_z.min(axis=1))


@dataclass(frozen=True, eq=False)
class SampledGrasps:
    """Viable grasps and, per grasp, its two contact points (N, 2, 3): the antipodal pair it came from."""

    grasps: GraspArray
    contacts: np.ndarray


def sample_grasps(
    points: np.ndarray,
    normals: np.ndarray,
    ids: np.ndarray,
    rng: np.random.Generator,
    evaluator: GraspEvaluator | None = None,
    gripper: GripperGeometry = GRIPPER,
    max_pairs: int = 2000,
    twists: np.ndarray | None = None,
    max_grasps: int | None = None,
) -> SampledGrasps:
    """Viable grasps (robust score > 0) on a cloud: smoothed normals → antipodal pairs → candidates → scores.

    `normals` are the cloud's outward normals, smoothed here. Pairs join points
    of one object (same id ≥ 0); at most `max_pairs` of them, drawn at random,
    become candidates. They are scored by `evaluator` (say, the complete scene),
    or by one built on this cloud itself — as for an object's grasp cache.
    Each grasp's width is its pair's distance, and the hand is judged at that width's pre-grasp opening.
    With `max_grasps`, at most that many viable grasps, drawn uniformly from them: every candidate gets
    the cheap plain score, and only those it accepts, in random order, the robust one, until enough
    are viable (the robust score is never above the plain one, so this draws from the same set).
    """
    points, normals, ids = check_cloud(points, normals, ids)
    if evaluator is not None and evaluator.gripper != gripper:
        raise ValueError("the evaluator was built for another gripper")
    smoothed = smooth_normals(points, normals, gripper.finger_width, gripper.pad_thickness)
    evaluator = GraspEvaluator(points, smoothed, ids, gripper) if evaluator is None else evaluator
    pairs = antipodal_pairs(points, smoothed, gripper)
    pairs = pairs[(ids[pairs.i] == ids[pairs.j]) & (ids[pairs.i] >= 0)]
    if len(pairs) > max_pairs:
        pairs = pairs[rng.choice(len(pairs), max_pairs, replace=False)]
    candidates = grasp_candidates(points, pairs, gripper)
    poses, widths = candidates.grasps.poses, candidates.grasps.widths
    viable, score = _robust_draw(evaluator, poses, widths, twists, max_grasps, rng)
    pair = candidates.pair[viable]
    contacts = np.stack([points[pairs.i[pair]], points[pairs.j[pair]]], axis=1)
    return SampledGrasps(GraspArray(poses[viable], score, widths[viable]), contacts)


def _robust_draw(evaluator: GraspEvaluator, poses: np.ndarray, widths: np.ndarray, twists: np.ndarray | None,
                 limit: int | None, rng: np.random.Generator, chunk: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """Sorted indices of robustly viable poses (all of them, or `limit` drawn uniformly) and their robust scores."""
    if limit is None:
        scores = evaluator.evaluate_robust(poses, twists, widths).score
        return np.flatnonzero(scores > 0), scores[scores > 0]
    plain = np.flatnonzero(evaluator.evaluate(poses, widths).score > 0)
    order = rng.permutation(plain)
    kept, kept_scores = [], []
    for start in range(0, len(order), chunk):
        block = order[start:start + chunk]
        scores = evaluator.evaluate_robust(poses[block], twists, widths[block]).score
        kept.append(block[scores > 0])
        kept_scores.append(scores[scores > 0])
        if sum(len(k) for k in kept) >= limit:
            break
    index, score = (np.concatenate(kept)[:limit], np.concatenate(kept_scores)[:limit]) if kept else (np.zeros(0, int), np.zeros(0))
    order = np.argsort(index)
    return index[order], score[order]
