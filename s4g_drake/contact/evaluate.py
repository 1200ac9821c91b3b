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
gives the block's neighbourhood, its points' thickness coordinate in every grasp
frame of the block (one einsum) keeps those within the hand's slab, whose other two
coordinates follow, and per-grasp results come from bincount and ufunc.at. For
callers that read only collision-free grasps, `evaluate(skip_collided=True)` first
probes an occupancy grid of the voxels (a pose holding a whole occupied cell in its
palm or a finger collides) and scores a collided grasp no further; `evaluate_moves`
gathers a pose's neighbourhood once for all the moves tried from it.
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
_ROUNDING = 1e-6  # m: the thickness slab's culling margin for float32 rounding
_MAX_CELLS = 2**26  # the largest occupancy grid (64 MB): a cloud spread wider goes without the collision pre-test
_SURE = 1e-4  # m: how far a sure collision's cell stays inside the hand, beyond any float32 rounding
_SURE_SPACING = 3  # voxels between the cells probed for sure collisions: on the bench's scenes this finds 99 % of a
# random network's collisions and a third of a trained one's, at a 20th of the cost of probing every cell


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

    def inner_grids(self, depth: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
        """Grasp-frame points at least `depth` inside the palm (P, 3) and inside the left finger of a
        closed hand (F, 3; the finger of a hand open to o stands o/2 further along +y, the right one is its
        mirror image), on grids about `spacing` apart (none in a box thinner than 2 × depth)."""
        lo, hi = self.palm
        finger = (np.array([depth, depth, -self.half_thickness + depth]),
                  np.array([self.finger_length - depth, self.finger_width - depth, self.half_thickness - depth]))
        return _grid(lo + depth, hi - depth, spacing), _grid(*finger, spacing)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) of the bounding box."""
        signs = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0])).reshape(3, -1).T
        return self.centre + signs * self.half


def _grid(lo: np.ndarray, hi: np.ndarray, spacing: float) -> np.ndarray:
    """(M, 3) points of a grid filling the box [lo, hi] about `spacing` apart (centred where it is thinner;
    none where it is empty)."""
    if np.any(hi < lo):
        return np.zeros((0, 3))
    axes = [np.linspace(a, b, int(np.ceil((b - a) / spacing)) + 1) if b - a >= spacing else np.array([(a + b) / 2])
            for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _within(rows: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of the columns of (3, N) coordinates `rows` inside the box [lo, hi] (row by row: a reduction
    over the short axis of (N, 3) is several times slower)."""
    inside = (rows[0] >= lo[0]) & (rows[0] <= hi[0])
    inside &= (rows[1] >= lo[1]) & (rows[1] <= hi[1])
    return inside & (rows[2] >= lo[2]) & (rows[2] <= hi[2])


def _in_box(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of the rows of (..., 3) `q` inside the axis-aligned box [lo, hi]."""
    inside = (q[..., 0] >= lo[0]) & (q[..., 0] <= hi[0])
    inside &= (q[..., 1] >= lo[1]) & (q[..., 1] <= hi[1])
    return inside & (q[..., 2] >= lo[2]) & (q[..., 2] <= hi[2])


@dataclass(frozen=True)
class _Occupancy:
    """The voxel grid's occupied cells, a dense boolean array over the cloud's box of cells: every
    voxel-cloud point lies in its voxel's cell, so a hand holding a whole occupied cell holds a point."""

    lowest: np.ndarray
    occupied: np.ndarray
    size: float

    @classmethod
    def of(cls, cells: np.ndarray, size: float) -> _Occupancy | None:
        """The grid of the points' integer `cells` (N, 3), with a free cell all round (where the points
        beyond it are clipped to); None where it would exceed _MAX_CELLS."""
        lowest = cells.min(axis=0) - 1
        shape = cells.max(axis=0) - lowest + 2
        if np.prod(shape.astype(float)) > _MAX_CELLS:
            return None
        occupied = np.zeros(shape, bool)
        occupied[tuple((cells - lowest).T)] = True
        return cls(lowest, occupied, size)

    def any_occupied(self, poses: np.ndarray, samples: np.ndarray, fingers: int, half_open: np.ndarray) -> np.ndarray:
        """Whether each of (N, 4, 4) `poses` has one of the grasp-frame `samples` (3, S) in an occupied
        cell, the last 2 × `fingers` of them (the left finger's, then the right one's) moved out along the
        closing axis by each pose's `half_open` (N,). Coordinates are in cells from the lowest, float32
        (about 1e-7 cells of rounding)."""
        scale = np.float32(1.0 / self.size)
        frames = poses.astype(np.float32) * scale
        rows = frames[:, :3, :3].reshape(-1, 3)
        cells = np.einsum("kj,js->ks", rows, samples.astype(np.float32)).reshape(len(poses), 3, -1)
        closing = frames[:, :3, 1] * half_open.astype(np.float32)[:, None]
        if fingers:
            cells[:, :, -2 * fingers:-fingers] += closing[:, :, None]
            cells[:, :, -fingers:] -= closing[:, :, None]
        cells += (frames[:, :3, 3] - self.lowest.astype(np.float32))[:, :, None]
        flat = np.zeros(cells.shape[::2], np.int32)
        for axis, (size, stride) in enumerate(zip(self.occupied.shape, self.occupied.strides)):
            index = np.floor(cells[:, axis]).astype(np.int32)
            flat += np.clip(index, 0, size - 1, out=index) * np.int32(stride)
        return self.occupied.reshape(-1)[flat].any(axis=1)


@dataclass(frozen=True, eq=False)
class VoxelPart:
    """A cloud's points grouped on the voxel grid by (voxel, id, facing), in the groups' key order: each
    group's cell, id, facing, point count, mean position and mean normal. A part that stays the same from
    call to call (the known workcell) is grouped once and judged with each new cloud (`GraspEvaluator`'s
    `static`): the groups of two parts with distinct ids are those of their union.

    Facing is the signed axis along which the normal points most, so a thin
    wall's two faces, or an edge's two faces, never merge into one point.
    """

    cells: np.ndarray
    ids: np.ndarray
    facing: np.ndarray
    count: np.ndarray
    centroids: np.ndarray
    normals: np.ndarray
    size: float

    @classmethod
    def of(cls, points: np.ndarray, normals: np.ndarray, ids: np.ndarray, size: float = 0.005) -> VoxelPart:
        """The groups of (N, 3) points with unit normals and integer ids on the grid of voxel `size`."""
        points, normals, ids = check_cloud(points, normals, ids)
        cells = np.floor(points / size).astype(np.int64)
        _, voxel = np.unique(packed_keys(cells), return_inverse=True)
        axis = np.argmax(np.abs(normals), axis=1)
        facing = 2 * axis + (normals[np.arange(len(normals)), axis] < 0)
        keys = packed_keys(np.stack([voxel, ids, facing], axis=1))
        _, first, group, count = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
        mean_normal = segment_sum(group, normals, len(count))
        mean_normal /= np.maximum(np.linalg.norm(mean_normal, axis=1, keepdims=True), 1e-12)
        centroids = segment_sum(group, points, len(count)) / count[:, None]
        return cls(cells[first], ids[first], facing[first], count, centroids, mean_normal, size)

    def merged(self, other: VoxelPart) -> VoxelPart:
        """The groups of both parts (on one grid, with distinct ids) in the key order of their union's."""
        if other.size != self.size or np.intersect1d(self.ids, other.ids).size:
            raise ValueError("parts to merge need the same voxel size and distinct ids")
        arrays = [np.concatenate([getattr(self, f.name), getattr(other, f.name)]) for f in fields(self)[:-1]]
        cells, ids, facing = arrays[:3]
        order = np.lexsort((facing, ids, cells[:, 2], cells[:, 1], cells[:, 0]))
        return VoxelPart(*(values[order] for values in arrays), self.size)


@dataclass(frozen=True)
class _VoxelCloud:
    """The cloud on a voxel grid: one point per `VoxelPart` group — its mean position (float32; also as
    homogeneous rows [x, y, z, 1]) and mean normal — and, per voxel, its largest group as the representative."""

    points: np.ndarray
    normals: np.ndarray
    ids: np.ndarray
    representative: np.ndarray
    tree: cKDTree
    homogeneous: np.ndarray
    occupancy: _Occupancy | None

    @classmethod
    def of(cls, part: VoxelPart) -> _VoxelCloud:
        voxel = packed_keys(part.cells)
        order = np.lexsort((-part.count, voxel))
        leads = np.r_[True, np.diff(voxel[order]) != 0]
        representative = np.zeros(len(part.count), dtype=bool)
        representative[order[leads]] = True
        points = part.centroids.astype(np.float32)
        homogeneous = np.column_stack([points, np.ones(len(points), np.float32)])
        tree = cKDTree(part.centroids, balanced_tree=False)  # a third of the balanced tree's build time
        return cls(points, part.normals, part.ids, representative, tree, homogeneous, _Occupancy.of(part.cells, part.size))


@dataclass(frozen=True)
class _Local:
    """Cloud points inside the gripper boxes of a block of grasps: grasp index, point index, grasp-frame q."""

    grasp: np.ndarray
    point: np.ndarray
    q: np.ndarray

    def __getitem__(self, mask: np.ndarray) -> _Local:
        return _Local(self.grasp[mask], self.point[mask], self.q[mask])


def _frames(poses: np.ndarray) -> np.ndarray:
    """(N, 4, 3) float32 maps of homogeneous world points [p, 1] to each pose's grasp frame, Rᵀ(p − t)."""
    frames = np.empty((len(poses), 4, 3), np.float32)
    frames[:, :3] = poses[:, :3, :3]
    frames[:, 3] = -np.einsum("gjk,gj->gk", poses[:, :3, :3], poses[:, :3, 3])
    return frames


def _joined(found: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> _Local:
    """One _Local of (grasp, point, (3, M) q rows) parts."""
    if not found:
        return _Local(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)))
    grasp, point, q = (np.concatenate(column, axis=-1) for column in zip(*found))
    return _Local(grasp, point, q.T.astype(float))


def _segment_extreme(g: np.ndarray, values: np.ndarray, n: int, ufunc: np.ufunc, empty: float) -> np.ndarray:
    """Per-group maximum or minimum (`ufunc`) of `values`, `empty` for groups without any."""
    out = np.full(n, empty)
    ufunc.at(out, g, values)
    return out


class GraspEvaluator:
    """Scores grasp poses against one cloud (see the module docstring for the model).

    `normals` are outward unit normals, smoothed by :func:`smooth_normals` as in
    the paper; `ids` label each point (objects ≥ 0, TABLE_ID, BIN_ID, OTHER_ID).
    `static`, a part grouped beforehand on the same voxel grid (`VoxelPart.of`) with ids other than
    the points', is judged with them as if they came together.
    """

    def __init__(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        ids: np.ndarray,
        gripper: GripperGeometry = GRIPPER,
        voxel: float = 0.005,
        contact_depth: float = 0.005,
        static: VoxelPart | None = None,
    ) -> None:
        if ids is None:
            raise ValueError("GraspEvaluator needs point ids")
        if voxel <= 0 or contact_depth <= 0:
            raise ValueError(f"voxel and contact_depth must be > 0, got {voxel} and {contact_depth}")
        self.gripper = gripper
        self.voxel = voxel
        self.contact_depth = contact_depth
        self._regions = _Regions.of(gripper)
        part = VoxelPart.of(points, normals, ids, voxel)
        self._cloud = _VoxelCloud.of(part if static is None else part.merged(static))

    def with_gripper(self, gripper: GripperGeometry) -> GraspEvaluator:
        """The same cloud judged against another hand, sharing its voxel grid (no rebuild)."""
        other = copy.copy(self)
        other.gripper, other._regions = gripper, _Regions.of(gripper)
        return other

    def evaluate(self, poses: np.ndarray, widths: np.ndarray | None = None, skip_collided: bool = False) -> GraspScores:
        """Scores of (N, 4, 4) grasp poses; with `widths` (N,), each hand at its pre-grasp opening. With
        `skip_collided`, a grasp whose hand holds a point gets `collided` and no other score (all 0, as
        for an empty hand): cheaper where most grasps collide, for callers that read only the free ones."""
        poses = as_rigid_transforms(poses)
        openings = self._openings(widths, len(poses))
        sure = self._sure_collisions(poses, openings) if skip_collided else np.zeros(len(poses), bool)
        scores = self._score(poses, openings / 2, self._gathered(poses, ~sure), skip_collided)
        return replace(scores, collided=scores.collided | sure)

    def evaluate_moves(self, poses: np.ndarray, moves: np.ndarray, widths: np.ndarray | None = None,
                       skip_collided: bool = False) -> GraspScores:
        """`evaluate` of every pose under every move, poses[n] @ moves[m] in row n·M + m, each hand at its
        pose's opening. A pose's neighbourhood is gathered once, in the box that bounds its hand under every
        move, and turned into each move's frame (once for the moves that share a rotation)."""
        poses, moves = as_rigid_transforms(poses), as_rigid_transforms(moves, "moves")
        openings = np.repeat(self._openings(widths, len(poses)), len(moves))
        moved = (poses[:, None] @ moves[None]).reshape(-1, 4, 4)
        sure = self._sure_collisions(moved, openings) if skip_collided else np.zeros(len(moved), bool)
        scores = self._score(moved, openings / 2, self._moved_local(poses, moves, moved, ~sure), skip_collided)
        return replace(scores, collided=scores.collided | sure)

    def _moved_local(self, poses: np.ndarray, moves: np.ndarray, moved: np.ndarray, live: np.ndarray) -> _Local:
        """`_local` of the `live` ones (N·M,) of the `moved` poses, poses[n] @ moves[m] (grasp index n·M + m):
        the pairs found in each pose's frame, their coordinates then computed in the moved frame as `_local`
        does (the same rounding: a point on a face of the hand falls on the same side)."""
        base = self._base_pairs(poses, moves, live)
        rotations, group = np.unique(moves[:, :3, :3].reshape(len(moves), 9), axis=0, return_inverse=True)
        found = [self._turned(base, moves, np.flatnonzero(group.reshape(-1) == r), live) for r in range(len(rotations))]
        grasp, point = (np.concatenate(column) for column in zip(*found))
        q = np.einsum("nj,njk->kn", self._cloud.homogeneous[point], _frames(moved)[grasp])
        inside = _within(q, self._regions.centre - self._regions.half, self._regions.centre + self._regions.half)
        return _Local(grasp[inside], point[inside], q[:, inside].T.astype(float))

    def _base_pairs(self, poses: np.ndarray, moves: np.ndarray, live: np.ndarray) -> _Local:
        """The pairs of the poses with a `live` move and the points inside the box that bounds their hand
        under every move, with the points' coordinates in the poses' frames."""
        corners = self._regions.corners()
        reach = np.concatenate([corners @ move[:3, :3].T + move[:3, 3] for move in moves])
        box = ((reach.min(axis=0) + reach.max(axis=0)) / 2, (reach.max(axis=0) - reach.min(axis=0)) / 2)
        bases = np.flatnonzero(live.reshape(len(poses), len(moves)).any(axis=1))
        centres = poses[bases, :3, :3] @ box[0] + poses[bases, :3, 3]
        blocks = self._blocks(centres, float(np.linalg.norm(box[1]))) if len(bases) else []
        return _joined([(bases[grasps][base], near[point], q) for grasps, near in blocks
                        for point, base, q in [self._pairs(poses[bases[grasps]], near, box=box)]])

    def _turned(self, pairs: _Local, moves: np.ndarray, members: np.ndarray,
                live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(grasp, point) of the `pairs` of base poses and points that may lie inside the bounding box of the
        `live` moved hands, for the `members` of `moves`, which share one rotation R: q' = Rᵀ(q − t), within
        _ROUNDING. The pairs of poses without a live member are dropped first, then those outside every
        member's box."""
        base, point, q = pairs.grasp, pairs.point, np.ascontiguousarray(pairs.q.T, np.float32)
        alive = live.reshape(-1, len(moves))[:, members]
        kept = np.flatnonzero(alive.any(axis=1)[base])
        rotation = moves[members[0], :3, :3]
        offsets = (moves[members, :3, 3] @ rotation).astype(np.float32)
        turned = np.einsum("kj,jn->kn", np.ascontiguousarray(rotation.T, np.float32), np.ascontiguousarray(q[:, kept]))
        lo, hi = self._regions.centre - self._regions.half - _ROUNDING, self._regions.centre + self._regions.half + _ROUNDING
        union = _within(turned, lo + offsets.min(axis=0), hi + offsets.max(axis=0))
        kept, turned = kept[union], np.ascontiguousarray(turned[:, union])
        found = []
        for k, (m, offset) in enumerate(zip(members, offsets)):
            inside = np.flatnonzero(_within(turned - offset[:, None], lo, hi) & alive[base[kept], k])
            found.append((base[kept[inside]] * len(moves) + m, point[kept[inside]]))
        return tuple(np.concatenate(column) for column in zip(*found))

    def holds_point(self, centres: np.ndarray, radius: float) -> np.ndarray:
        """Mask of the balls of `radius` about (N, 3) `centres` that hold a point of the voxel cloud: a ball
        inside a hand's finger or palm that holds one is a collision, found without judging the hand."""
        if len(centres) == 0:
            return np.zeros(0, bool)
        return np.isfinite(self._cloud.tree.query(centres, distance_upper_bound=radius)[0])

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

    def _sure_collisions(self, poses: np.ndarray, openings: np.ndarray) -> np.ndarray:
        """Mask of the poses whose palm or fingers hold a whole occupied cell of the voxel grid: cells
        about points a cell's diagonal (and _SURE) inside them, a grid cell apart. These collide."""
        if self._cloud.occupancy is None or len(poses) == 0:
            return np.zeros(len(poses), bool)
        palm, finger = self._regions.inner_grids(self.voxel * np.sqrt(3.0) + _SURE, _SURE_SPACING * self.voxel)
        samples = np.ascontiguousarray(np.concatenate([palm, finger, finger * [1.0, -1.0, 1.0]]).T)
        return self._cloud.occupancy.any_occupied(poses, samples, len(finger), openings / 2)

    def _gathered(self, poses: np.ndarray, live: np.ndarray) -> _Local:
        """`_local` of the `live` ones of `poses` (grasp indices into them), from every block at once."""
        index = np.flatnonzero(live)
        centres = poses[index, :3, :3] @ self._regions.centre + poses[index, :3, 3]
        blocks = self._blocks(centres, float(np.linalg.norm(self._regions.half))) if len(index) else []
        return _joined([(index[grasps][grasp], near[point], q) for grasps, near in blocks
                        for point, grasp, q in [self._pairs(poses[index[grasps]], near)]])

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
            kept = np.zeros(len(near), bool)
            kept[self._pairs(poses, near, slack)[0]] = True
            near = near[kept]
        base = self._score(poses, half_open, self._local(poses, near))
        score = base.score.copy()
        for move in moves[1:]:
            alive = np.flatnonzero(score > 0)
            if alive.size == 0:
                break
            moved = poses[alive] @ move
            score[alive] = np.minimum(score[alive], self._score(moved, half_open[alive], self._local(moved, near)).score)
        return replace(base, score=score)

    def _pairs(self, poses: np.ndarray, near: np.ndarray, grow: float = 0.0,
               box: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position in `near`, grasp) pairs of the points inside each grasp's bounding box grown by `grow`
        (or the grasp-frame `box`, centre and half-extents), point-major, with their grasp-frame
        coordinates as (3, M) float32 rows (einsum is several times faster on rows than on (M, 3)).

        The thickness coordinate, across the box's thinnest side, is found for every pair and the others
        only for the pairs within that slab. Both come from einsum, not a BLAS product, whose threads
        stall on a busy machine (100 times slower on the shared 2-core one)."""
        frames = _frames(poses)
        centre, half = (self._regions.centre, self._regions.half) if box is None else box
        half = half + grow
        points = self._cloud.homogeneous[near]
        thickness = np.ascontiguousarray(frames[:, :, 2].T)
        thickness[3] -= centre[2]
        z = np.abs(np.einsum("uj,jg->ug", points, thickness))
        point, grasp = np.divmod(np.flatnonzero(z <= half[2] + _ROUNDING), len(poses))
        q = np.einsum("nj,njk->kn", points[point], frames[grasp])
        inside = _within(q, centre - half, centre + half)
        return point[inside], grasp[inside], q[:, inside]

    def _local(self, poses: np.ndarray, near: np.ndarray) -> _Local:
        """The (grasp, point) pairs inside each grasp's bounding box, with their grasp-frame coordinates."""
        point, grasp, q = self._pairs(poses, near)
        return _Local(grasp, near[point], q.T.astype(float))

    def _score(self, poses: np.ndarray, half_open: np.ndarray, local: _Local, skip_collided: bool = False) -> GraspScores:
        """Contact-model scores of poses, hands open to `half_open` × 2, from the points inside their gripper boxes
        (with `skip_collided`, those of the collided grasps left out after the collision test)."""
        n, cloud = len(poses), self._cloud
        point_half_open = half_open[local.grasp]
        in_close = self._regions.in_close(local.q, point_half_open)
        # A point on a pad face belongs to the closing region: contact, not collision.
        collided = np.bincount(local.grasp[self._regions.in_body(local.q, point_half_open) & ~in_close], minlength=n) > 0
        if skip_collided:
            in_close &= ~collided[local.grasp]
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
