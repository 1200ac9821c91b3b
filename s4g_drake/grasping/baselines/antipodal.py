"""AntipodalSampler: grasps sampled on the observed cloud's own normals, the non-learned baseline.

It follows the clutter-clearing grasp sampler of R. Tedrake's "Robotic Manipulation" (chapter on
clutter), in our grasp frame (x approach, y closing, z = x × y; origin at the finger base):

1. Preprocess: reject non-finite input, crop to the workspace, keep one point per 5 mm voxel, and
   estimate open3d normals from the neighbours within `normal_radius` (at most `normal_neighbours`),
   each turned to face the camera.
2. Frames: at each of `samples` cloud points p (normal n) the closing axis is y = n. Taking y = −n
   instead gives the same grasps turned 180° about x, so one sign covers both. The approach x sweeps
   `rolls` angles about y, (k + ½)·360°/rolls from x₀, the most downward approach
   (x₀ ∝ −ẑ + (ẑ·n) n). Any approach with x_z > `max_approach_z` is dropped: nothing comes from
   below the table, and a near-horizontal approach only pinches a flat top with one finger inside
   the body that the camera cannot see.
3. Placement: p sits `pad_gap` inside the near (left, +y) pad and `depth` into the closing region
   (origin = p − d·x − (opening/2 − pad_gap)·y). The depth d is pushed as deep as `max_depth` where
   the gripper would otherwise come within `floor_clearance` of the support, which is the
   `support_percentile`-th percentile of the cloud's heights (the table or bin floor). Poses that
   still come too close are dropped.
4. Centring: each pose shifts along y so that its closing region's points sit midway between the
   fingers. Poses the shift brings within the clearance of the support are dropped.
5. Collisions: the contact model on the cloud (GraspEvaluator, every id 0, the cloud's normals) keeps
   the `collision_free` poses: no point inside a finger or the palm, and points in the closing region.
   Widths are its measured span of those points.
6. Score, in [0, 1]:

       s = a₊ · a₋ · v,    v = (1 − x_z) / 2,
       a± = Σ c² / Σ c over the contacts of side ±.

   Contacts on side ± are the closing-region points whose normal faces that finger,
   c = ±n·y ≥ `min_contact_cosine`, and that lie within `contact_depth` of the one farthest towards
   ±y. This is the contact model's cosine weighted by itself, the contact's area as projected onto the
   pad. A side with no such point gets a± = `min_contact_cosine`. On a single view that is usually
   the far side, hidden behind the object, and the missing evidence neither vetoes a grasp nor
   rewards it. The contact model's own s_a is 0 there, which would make nearly every grasp on a
   single view score 0. The factor v is 1 for a straight-down approach and 0.5 for a horizontal one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import open3d
from scipy.spatial import cKDTree

from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.normals import ball_pairs
from s4g_drake.grasping.proposer import DetectionTiming, check_cloud, check_position
from s4g_drake.world.cloud_ops import crop, voxel_indices
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GripperGeometry

_TOLERANCE = 1e-9  # metres of round-off allowed on the support clearance after centring


@dataclass
class AntipodalSampler:
    """The antipodal-sampling proposer (see the module docstring); plugs in wherever S4GDetector.propose does.

    samples: cloud points drawn as grasp centres (all of them when the cloud is smaller).
    rolls: approach angles about the closing axis per point, 360°/rolls apart (30°).
    seed: the draw of the points; equal seeds and clouds give equal grasps.
    voxel: edge of the voxel grid (m), also the contact model's.
    normal_radius, normal_neighbours: open3d's neighbourhood for the normals (m, count).
    depth: how far the point lies past the finger base, at least (m).
    max_depth: how deep the point may be pushed to clear the support (m), 1 cm short of the tips.
    pad_gap: how far the point lies inside the near pad before centring (m).
    max_approach_z: the highest allowed world-z component of the approach axis, in [−1, 0) (about 12° below horizontal).
    support_percentile: the percentile of the cloud's heights taken as the support (table, bin floor).
    floor_clearance: how close the gripper may come to the support (m), above the depth noise.
    min_contact_cosine: the least n·y a contact needs (60°), and the value of an unseen side.
    contact_depth: how deep the contacts on one side reach from the outermost one (m).
    min_quality: the executable set's score threshold (s4g_drake.grasping.selection).
    """

    samples: int = 1000
    rolls: int = 12
    seed: int = 0
    voxel: float = 0.005
    normal_radius: float = 0.015
    normal_neighbours: int = 30
    depth: float = 0.03
    max_depth: float = 0.08
    pad_gap: float = 0.005
    max_approach_z: float = -0.2
    support_percentile: float = 1.0
    floor_clearance: float = 0.015
    min_contact_cosine: float = 0.5
    contact_depth: float = 0.005
    min_quality: float = 0.0
    gripper: GripperGeometry = GRIPPER
    timing: DetectionTiming = field(default_factory=DetectionTiming)

    def __post_init__(self) -> None:
        checks = [
            (self.samples >= 1 and self.rolls >= 1, "samples and rolls must be >= 1"),
            (self.voxel > 0 and self.normal_radius > 0 and self.normal_neighbours >= 3, "voxel and normal_radius must be > 0 and normal_neighbours >= 3"),
            (0 <= self.depth <= self.max_depth <= self.gripper.finger_length, "need 0 <= depth <= max_depth <= finger length"),
            (0 <= self.pad_gap < self.gripper.max_opening / 2, "need 0 <= pad_gap < half the max opening"),
            (-1 <= self.max_approach_z < 0, "max_approach_z must be in [-1, 0)"),
            (0 <= self.support_percentile <= 100 and self.floor_clearance >= 0, "need a percentile in [0, 100] and floor_clearance >= 0"),
            (0 < self.min_contact_cosine <= 1 and self.contact_depth > 0, "need 0 < min_contact_cosine <= 1 and contact_depth > 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"AntipodalSampler: {message}")

    def propose(self, points_world: np.ndarray, camera_position: np.ndarray, workspace: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[GraspArray, np.ndarray]:
        """Every surviving candidate (world poses, scores in [0, 1], measured widths) and the cloud used."""
        start = time.perf_counter()
        cloud = self._preprocess(points_world, workspace)
        normals = camera_normals(cloud, check_position(camera_position), self.normal_radius, self.normal_neighbours)
        self.timing.preprocessing = 1000 * (time.perf_counter() - start)
        start = time.perf_counter()
        grasps = self._grasps(cloud, normals) if len(cloud) else _no_grasps()
        self.timing.forward = 1000 * (time.perf_counter() - start)
        return grasps, cloud

    def _preprocess(self, points: np.ndarray, workspace: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """Finite-checked, workspace-cropped points on the voxel grid."""
        points = check_cloud(points)
        if workspace is not None:
            points = points[crop(points, np.asarray(workspace[0]), np.asarray(workspace[1]))]
        return points[voxel_indices(points, self.voxel)]

    def _grasps(self, cloud: np.ndarray, normals: np.ndarray) -> GraspArray:
        """Candidates at the drawn points → placed → centred → collision filter → scores."""
        rng = np.random.default_rng(self.seed)
        chosen = rng.choice(len(cloud), min(self.samples, len(cloud)), replace=False)
        rotations = approach_frames(normals[chosen], self.rolls)
        centres = np.repeat(cloud[chosen], self.rolls, axis=0)
        upright = rotations[:, 2, 0] <= self.max_approach_z
        rotations, centres = rotations[upright], centres[upright]
        floor = np.percentile(cloud[:, 2], self.support_percentile) + self.floor_clearance
        origins, placed = self._place(rotations, centres, floor)
        rotations, origins = rotations[placed], origins[placed]
        slab = _slab(cloud, normals, rotations, origins, self.gripper, self.pad_gap)
        shift = slab.centring(len(rotations), self.gripper.max_opening / 2)
        origins = origins + shift[:, None] * rotations[:, :, 1]
        clear = _lowest(rotations, origins, self.gripper) >= floor - _TOLERANCE
        poses = _poses(rotations[clear], origins[clear])
        quality = (self._alignment(slab, shift) * (1 - rotations[:, 2, 0]) / 2)[clear]
        contact = GraspEvaluator(cloud, normals, np.zeros(len(cloud), int), self.gripper, self.voxel, self.contact_depth).evaluate(poses)
        free = contact.collision_free
        return GraspArray(poses[free], quality[free], contact.width[free])

    def _place(self, rotations: np.ndarray, centres: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
        """Origins putting each centre inside the near pad at `depth`, pushed deeper to clear `floor`,
        and the mask of those that could be placed within `max_depth`."""
        at_base = centres - (self.gripper.max_opening / 2 - self.pad_gap) * rotations[:, :, 1]
        descent = -rotations[:, 2, 0]
        depth = np.maximum(self.depth, (floor - _lowest(rotations, at_base, self.gripper)) / descent)
        return at_base - depth[:, None] * rotations[:, :, 0], depth <= self.max_depth

    def _alignment(self, slab: _Slab, shift: np.ndarray) -> np.ndarray:
        """a₊ · a₋ of each centred pose (module docstring)."""
        n = len(shift)
        y = slab.y - shift[slab.grasp]
        centred = np.abs(y) <= self.gripper.max_opening / 2
        grasp, y, facing = slab.grasp[centred], y[centred], slab.facing[centred]
        sides = [self._side(grasp, sign * y, sign * facing, n) for sign in (1.0, -1.0)]
        return sides[0] * sides[1]

    def _side(self, grasp: np.ndarray, reach: np.ndarray, cosine: np.ndarray, n: int) -> np.ndarray:
        """a of one side: Σ c² / Σ c over its contacts, `min_contact_cosine` where it has none."""
        front = cosine >= self.min_contact_cosine
        extreme = _segment_max(grasp[front], reach[front], n)
        contact = front & (reach >= extreme[grasp] - self.contact_depth)
        weight = np.bincount(grasp[contact], weights=cosine[contact], minlength=n)
        squares = np.bincount(grasp[contact], weights=cosine[contact] ** 2, minlength=n)
        return np.where(weight > 0, squares / np.maximum(weight, 1e-12), self.min_contact_cosine)


@dataclass(frozen=True)
class _Slab:
    """Cloud points near each candidate's closing region: candidate index, grasp-frame y, n·y.

    The region is widened by half an opening beyond the near pad and by `pad_gap` beyond the far
    one, because centring moves it no farther than that: the slab holds every point the centred
    closing region can hold.
    """

    grasp: np.ndarray
    y: np.ndarray
    facing: np.ndarray

    def centring(self, n: int, half_opening: float) -> np.ndarray:
        """The shift along y that centres each closing region's points between the fingers.

        The drawn point lies in its own closing region, so no region is empty.
        """
        inside = np.abs(self.y) <= half_opening
        grasp, y = self.grasp[inside], self.y[inside]
        return (_segment_max(grasp, y, n) - _segment_max(grasp, -y, n)) / 2


def camera_normals(points: np.ndarray, camera: np.ndarray, radius: float, neighbours: int) -> np.ndarray:
    """Unit open3d normals (N, 3) from the neighbours within `radius` (at most `neighbours`), facing `camera`."""
    if len(points) == 0:
        return np.zeros((0, 3))
    cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(points))
    cloud.estimate_normals(open3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=neighbours))
    cloud.orient_normals_towards_camera_location(camera)
    return np.asarray(cloud.normals)


def approach_frames(normals: np.ndarray, rolls: int) -> np.ndarray:
    """Rotations (S·rolls, 3, 3), `rolls` per normal n: y = n, x rolled about y to (k + ½)·360°/rolls from
    the most downward direction perpendicular to n; rows grouped by normal."""
    x0 = np.array([0.0, 0.0, -1.0]) + normals[:, 2:] * normals
    level = np.linalg.norm(x0, axis=1) < 1e-6
    x0[level] = np.array([1.0, 0.0, 0.0]) - normals[level, :1] * normals[level]
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    side = np.cross(normals, x0)
    angles = (np.arange(rolls) + 0.5) * 2 * np.pi / rolls
    x = np.cos(angles)[None, :, None] * x0[:, None] + np.sin(angles)[None, :, None] * side[:, None]
    y = np.broadcast_to(normals[:, None], x.shape)
    return np.stack([x, y, np.cross(x, y)], axis=-1).reshape(-1, 3, 3)


def _slab(cloud: np.ndarray, normals: np.ndarray, rotations: np.ndarray, origins: np.ndarray, gripper: GripperGeometry, pad_gap: float) -> _Slab:
    """The cloud points in each pose's slab (see _Slab), from chunked ball queries."""
    half = gripper.max_opening / 2
    lo = np.array([0.0, -half - pad_gap, -gripper.half_thickness])
    hi = np.array([gripper.finger_length, 2 * half, gripper.half_thickness])
    centres = origins + rotations @ ((lo + hi) / 2)
    parts = []
    for grasp, point in ball_pairs(cKDTree(cloud), centres, float(np.linalg.norm(hi - lo) / 2)):
        R = rotations[grasp]
        q = np.einsum("nij,ni->nj", R, cloud[point] - origins[grasp])
        inside = np.all((q >= lo) & (q <= hi), axis=1)
        facing = np.einsum("ni,ni->n", normals[point[inside]], R[inside, :, 1])
        parts.append((grasp[inside], q[inside, 1], facing))
    if not parts:
        return _Slab(np.zeros(0, int), np.zeros(0), np.zeros(0))
    return _Slab(*(np.concatenate(column) for column in zip(*parts)))


def _segment_max(group: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Per-group maximum of `values` over n groups, −inf for a group without any."""
    out = np.full(n, -np.inf)
    np.maximum.at(out, group, values)
    return out


def _lowest(rotations: np.ndarray, origins: np.ndarray, gripper: GripperGeometry) -> np.ndarray:
    """World height of each pose's lowest gripper point: the low corner of palm, fingers and closing region."""
    lo = np.array([-gripper.palm_depth, -gripper.half_outer_width, -gripper.half_thickness])
    hi = np.array([gripper.finger_length, gripper.half_outer_width, gripper.half_thickness])
    heights = rotations[:, 2, :]
    return origins[:, 2] + np.minimum(heights * lo, heights * hi).sum(axis=1)


def _poses(rotations: np.ndarray, origins: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(rotations), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = origins
    return poses


def _no_grasps() -> GraspArray:
    return GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))
