"""Darboux-frame grasp candidates on an observed cloud (GPD, PointNetGPD), and the proposer that ranks
them with a trained classifier.

**Frames** (`darboux_frames`). At a sample point p, over its neighbours k within `frame_radius`:

* normal n: the least-variance direction of the neighbours' positions (the smallest-eigenvalue
  eigenvector of their covariance), signed to agree with the cloud's normal at p, which faces the camera;
* binormal b: the tangent direction along which the neighbours' normals n_k vary most, the largest-
  eigenvalue eigenvector of Σ_k (P n_k)(P n_k)ᵀ with P = I − n nᵀ (GPD's normals' covariance, projected
  on the tangent plane): the major principal direction, the direction of largest curvature. On a
  cylinder it runs around the circumference, across the cylinder's axis;
* axis a = n × b: the minor principal direction, GPD's "curvature axis". On a cylinder it is the
  cylinder's own axis. (n, b, a) is a right-handed orthonormal frame.

**Hand orientations** (`hand_rotations`), in our grasp frame (x approach, y closing, z thickness). GPD's
frame [n, b, a] is turned 180° about b (the approach then points into the surface), then by θ about its
z axis, for each θ of `angles` evenly spaced over [−90°, 90°) (GPD: 8):

    x = −cos θ · n + sin θ · b      approach: against the normal at θ = 0, tangent to the surface at ±90°
    y =  cos θ · b + sin θ · n      closing: along the direction of largest curvature at θ = 0
    z = −a                          thickness: along the curvature axis, the axis the hand turns about

**Placements.** The sample point sits at grasp-frame coordinates (d, −o, 0): d past the finger base,
o off the centre line, i.e. origin = p − d·x + o·y. The grid: `offsets` values of o evenly spaced over
±(max_opening/2 − pad_gap) (GPD's finger placements along the closing direction), and the `depths`.

**Search** (GPD's finger placement and hand deepening). Depths are tried deepest first, i.e. smallest d
first: at θ = 0 the sample point lies on the surface facing the hand, so the smaller d, the more of the
object is between the fingers (trying the largest d first, as an earlier version did, picked fingertip
grasps: a median contact depth of 90 % of the finger length for GPD-12's top-10); every offset
at a depth is judged by the contact model on the cloud itself (GraspEvaluator, every id 0):
`collision_free` means no point inside a finger or the palm and points in the closing region. For each
(sample, θ) the deepest depth with a free offset wins, and among its free offsets the middle one (GPD's
`chooseMiddleHand`): at most one candidate per sample and angle. Widths are the contact model's span of
the closing-region points.

**Ranking** (`DarbouxGrasper`): the candidates' features go through a classifier (GPD's CNN or
PointNetGPD) and each grasp's score is its probability of the positive class, in [0, 1]; grasps come
back best first.
"""

from __future__ import annotations

import hashlib
import pickle
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from s4g_drake.contact import GraspEvaluator
from s4g_drake.contact.normals import ball_pairs, estimate_normals, segment_sum
from s4g_drake.grasping.proposer import DetectionTiming, DetectorError, check_cloud, check_position
from s4g_drake.world.cloud_ops import crop, voxel_indices
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GripperGeometry

CHECKPOINT_FORMAT = "s4g_drake.darboux_classifier/1"
_BATCH = 256


def darboux_frames(points: np.ndarray, normals: np.ndarray, indices: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normal, curvature axis and binormal (each (S, 3)) at the points `indices` (module docstring).

    `normals` (N, 3) orient the frame normals and give the normals' covariance. A point with fewer than
    3 neighbours keeps its own normal.
    """
    indices = np.asarray(indices, dtype=np.intp)
    centres = points[indices]
    sums = np.zeros((len(indices), 22))
    for i, k in ball_pairs(cKDTree(points), centres, radius):
        d = points[k] - centres[i]
        n = normals[k]
        outer = (d[:, :, None] * d[:, None, :]).reshape(-1, 9), (n[:, :, None] * n[:, None, :]).reshape(-1, 9)
        sums += segment_sum(i, np.concatenate([np.ones((len(d), 1)), d, *outer], axis=1), len(indices))
    count = np.maximum(sums[:, :1], 1.0)
    mean = sums[:, 1:4] / count
    covariance = sums[:, 4:13].reshape(-1, 3, 3) / count[:, :, None] - mean[:, :, None] * mean[:, None, :]
    normal = np.linalg.eigh(covariance)[1][:, :, 0]
    own = normals[indices]
    normal *= np.where((normal * own).sum(axis=1) < 0, -1.0, 1.0)[:, None]
    normal = np.where(sums[:, :1] >= 3, normal, own)
    tangent = np.eye(3) - normal[:, :, None] * normal[:, None, :]
    spread = tangent @ (sums[:, 13:].reshape(-1, 3, 3) / count[:, :, None]) @ tangent
    binormal = _perpendicular_unit(np.linalg.eigh(spread)[1][:, :, 2], normal)
    return normal, np.cross(normal, binormal), binormal


def _perpendicular_unit(v: np.ndarray, n: np.ndarray) -> np.ndarray:
    """v made perpendicular to the unit n and normalised; any perpendicular where v is parallel to n."""
    v = v - (v * n).sum(axis=1, keepdims=True) * n
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    v = np.where(np.linalg.norm(v, axis=1, keepdims=True) < 1e-9, np.cross(n, helper), v)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def hand_angles(count: int) -> np.ndarray:
    """`count` angles (rad) evenly spaced over [−90°, 90°), GPD's hand orientations."""
    return np.linspace(-np.pi / 2, np.pi / 2, count + 1)[:-1]


def hand_rotations(normal: np.ndarray, axis: np.ndarray, binormal: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Grasp-frame rotations (S, A, 3, 3) of every frame at every angle (module docstring)."""
    c, s = np.cos(angles)[None, :, None], np.sin(angles)[None, :, None]
    n, b = normal[:, None], binormal[:, None]
    x = -c * n + s * b
    y = c * b + s * n
    z = np.broadcast_to(-axis[:, None], x.shape)
    return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True, eq=False)
class HandCandidates:
    """Collision-free candidates: poses (M, 4, 4) and the widths (M,) measured in their closing regions."""

    poses: np.ndarray
    widths: np.ndarray

    def __len__(self) -> int:
        return len(self.widths)


@dataclass(frozen=True)
class DarbouxSampler:
    """GPD's candidate search (module docstring) on a cloud that faces a camera.

    samples: cloud points drawn at random as sample points (the paper's protocol: 1000).
    angles: hand orientations about the curvature axis, over [−90°, 90°).
    offsets: placements of the sample point along the closing direction.
    depths: how far past the finger base the sample point may sit (m), tried smallest (deepest grasp) first.
    frame_radius: the neighbourhood of a Darboux frame (m).
    normal_radius: the neighbourhood of the per-point PCA normals (m).
    voxel: the voxel grid of the preprocessing and the contact model (m), the dataset's.
    pad_gap: how far the outermost placements keep the sample point inside a pad (m).
    """

    samples: int = 1000
    angles: int = 8
    offsets: int = 5
    depths: tuple[float, ...] = (0.015, 0.035, 0.055, 0.075)
    frame_radius: float = 0.02
    normal_radius: float = 0.015
    voxel: float = 0.005
    pad_gap: float = 0.005
    gripper: GripperGeometry = GRIPPER

    def __post_init__(self) -> None:
        checks = [
            (self.samples >= 1 and self.angles >= 1 and self.offsets >= 1, "samples, angles and offsets must be >= 1"),
            (len(self.depths) >= 1 and all(0 <= d <= self.gripper.finger_length for d in self.depths), "depths must lie within the finger length"),
            (min(self.frame_radius, self.normal_radius, self.voxel) > 0, "radii and voxel must be > 0"),
            (0 <= self.pad_gap < self.gripper.max_opening / 2, "need 0 <= pad_gap < half the max opening"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"DarbouxSampler: {message}")
        object.__setattr__(self, "depths", tuple(sorted(float(d) for d in self.depths)))

    def settings(self) -> dict:
        """The fields other than the gripper, as plain values for a checkpoint."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items() if k != "gripper"}

    def preprocess(self, points_world: np.ndarray, workspace: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """Finite-checked, workspace-cropped points on the voxel grid (the dataset's view preprocessing)."""
        points = check_cloud(points_world)
        if workspace is not None:
            points = points[crop(points, np.asarray(workspace[0]), np.asarray(workspace[1]))]
        return points[voxel_indices(points, self.voxel)] if len(points) else points

    def normals(self, cloud: np.ndarray, camera_position: np.ndarray) -> np.ndarray:
        """PCA normals (N, 3) over `normal_radius`, facing the camera."""
        return estimate_normals(cloud, self.normal_radius, viewpoint=check_position(camera_position))

    def candidates(self, cloud: np.ndarray, normals: np.ndarray, rng: np.random.Generator, samples: int | None = None) -> HandCandidates:
        """The search at `samples` (default `self.samples`) random cloud points, rows grouped by sample then angle."""
        chosen = rng.choice(len(cloud), min(samples or self.samples, len(cloud)), replace=False)
        rotations = hand_rotations(*darboux_frames(cloud, normals, chosen, self.frame_radius), hand_angles(self.angles)).reshape(-1, 3, 3)
        points = np.repeat(cloud[chosen], self.angles, axis=0)
        evaluator = GraspEvaluator(cloud, normals, np.zeros(len(cloud), int), self.gripper, self.voxel)
        reach = self.gripper.max_opening / 2 - self.pad_gap
        offsets = np.linspace(-reach, reach, self.offsets) if self.offsets > 1 else np.zeros(1)
        poses, widths = np.zeros((len(rotations), 4, 4)), np.zeros(len(rotations))
        found = np.zeros(len(rotations), bool)
        for depth in self.depths:
            todo = np.flatnonzero(~found)
            if todo.size == 0:
                break
            R = np.repeat(rotations[todo], len(offsets), axis=0)
            origins = np.repeat(points[todo], len(offsets), axis=0) - depth * R[:, :, 0] + np.tile(offsets, len(todo))[:, None] * R[:, :, 1]
            trial = _poses(R, origins)
            scores = evaluator.evaluate(trial)
            free = scores.collision_free.reshape(len(todo), len(offsets))
            hit = free.any(axis=1)
            pick = np.flatnonzero(hit) * len(offsets) + _middle_true(free[hit])
            poses[todo[hit]], widths[todo[hit]] = trial[pick], scores.width[pick]
            found[todo[hit]] = True
        return HandCandidates(poses[found], widths[found])


def _middle_true(mask: np.ndarray) -> np.ndarray:
    """Column of the middle True entry of each row (the lower middle for an even count); rows hold one or more."""
    rank = np.cumsum(mask, axis=1)
    target = (mask.sum(axis=1) + 1) // 2
    return np.argmax(mask & (rank == target[:, None]), axis=1)


def _poses(rotations: np.ndarray, origins: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(rotations), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = origins
    return poses


@dataclass(frozen=True, eq=False)
class ClosingPoints:
    """The cloud points inside each of `count` grasps' closing regions, sorted by grasp then cloud index:
    grasp index (K,), grasp-frame coordinates q (K, 3) and grasp-frame normals (K, 3)."""

    grasp: np.ndarray
    q: np.ndarray
    normals: np.ndarray
    count: int

    def bounds(self) -> np.ndarray:
        """Row offsets (count + 1,): grasp g's points are rows bounds[g]:bounds[g + 1]."""
        return np.searchsorted(self.grasp, np.arange(self.count + 1))


def closing_points(cloud: np.ndarray, normals: np.ndarray, poses: np.ndarray, gripper: GripperGeometry = GRIPPER) -> ClosingPoints:
    """The points of `cloud` (with `normals`) inside each pose's closing region, from chunked ball queries."""
    centre, half = gripper.closing_region()
    R, t = poses[:, :3, :3], poses[:, :3, 3]
    parts = []
    for g, k in ball_pairs(cKDTree(cloud), t + R @ centre, float(np.linalg.norm(half))):
        q = np.einsum("nij,ni->nj", R[g], cloud[k] - t[g])
        inside = np.all(np.abs(q - centre) <= half, axis=1)
        parts.append((g[inside], k[inside], q[inside]))
    if not parts:
        return ClosingPoints(np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros((0, 3)), len(poses))
    g, k, q = (np.concatenate(column) for column in zip(*parts))
    order = np.lexsort((k, g))
    g, k, q = g[order], k[order], q[order]
    return ClosingPoints(g, q, np.einsum("nij,ni->nj", R[g], normals[k]), len(poses))


@dataclass(frozen=True, eq=False)
class ClassifierCheckpoint:
    """What a Darboux-candidate classifier was trained with: its kind, weights, input and sampler settings."""

    kind: str
    model: dict
    input: dict
    sampler: dict
    data_seed: int | None
    card_hash: str
    path: Path | None = None
    sha256: str | None = None

    def payload(self, **extra) -> dict:
        """The dictionary `torch.save` writes; `extra` adds training records (epoch, metrics)."""
        return {"format": CHECKPOINT_FORMAT, "kind": self.kind, "model": self.model, "input": self.input,
                "sampler": self.sampler, "data_seed": self.data_seed, "card_hash": self.card_hash, **extra}

    @classmethod
    def load(cls, path: Path, kind: str) -> ClassifierCheckpoint:
        """Read a checkpoint of `kind`; a clear DetectorError for a missing, foreign or other-kind file."""
        path = Path(path)
        if not path.is_file():
            raise DetectorError(f"checkpoint {path} does not exist")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=False)
            if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
                raise ValueError("not a Darboux-classifier checkpoint")
            found = cls(payload["kind"], payload["model"], dict(payload["input"]), dict(payload["sampler"]),
                        payload["data_seed"], payload["card_hash"], path, hashlib.sha256(path.read_bytes()).hexdigest())
        except (KeyError, TypeError, RuntimeError, ValueError, OSError, EOFError, pickle.UnpicklingError) as error:
            raise DetectorError(f"{path} is not a GPD/PointNetGPD checkpoint this version can load ({error})") from None
        if found.kind != kind:
            raise DetectorError(f"{path} holds a {found.kind!r} classifier, not {kind!r}")
        return found

    def restore(self, network: Callable[[dict], torch.nn.Module]) -> torch.nn.Module:
        """The network built from the stored input settings, with the stored weights, in eval mode."""
        try:
            model = network(self.input)
            model.load_state_dict(self.model)
        except (KeyError, TypeError, RuntimeError, ValueError) as error:
            raise DetectorError(f"{self.path}: weights do not fit a {self.kind} network ({error})") from None
        return model.eval()

    def make_sampler(self) -> DarbouxSampler:
        """The candidate search the classifier was trained on."""
        try:
            return DarbouxSampler(**{**self.sampler, "depths": tuple(self.sampler["depths"])})
        except (KeyError, TypeError, ValueError) as error:
            raise DetectorError(f"{self.path}: unusable sampler settings ({error})") from None


Featurize = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ClassifierSpec:
    """One kind of candidate classifier: its default input settings, and from input settings its
    network (two logits: negative, positive) and its featurizer `(cloud, normals, poses) -> batch`."""

    kind: str
    input: dict
    network: Callable[[dict], torch.nn.Module]
    featurizer: Callable[[dict], Featurize]


class DarbouxGrasper:
    """Darboux candidates ranked by a trained classifier's positive probability; a `proposer.Proposer`.

    The checkpoint is read (and refused with a DetectorError) here, before any work; its input and
    sampler settings, not `spec`'s defaults, decide the features and the candidate search.
    """

    def __init__(self, checkpoint: Path, spec: ClassifierSpec, seed: int = 0, min_quality: float = 0.0):
        self.checkpoint = ClassifierCheckpoint.load(checkpoint, spec.kind)
        self.model = self.checkpoint.restore(spec.network)
        self.featurize = spec.featurizer(self.checkpoint.input)
        self.sampler = self.checkpoint.make_sampler()
        self.seed, self.min_quality = seed, min_quality
        self.timing = DetectionTiming()

    @property
    def checkpoint_path(self) -> Path | None:
        return self.checkpoint.path

    @property
    def checkpoint_sha256(self) -> str | None:
        return self.checkpoint.sha256

    @property
    def data_seed(self) -> int | None:
        return self.checkpoint.data_seed

    def propose(self, points_world: np.ndarray, camera_position: np.ndarray, workspace: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[GraspArray, np.ndarray]:
        """The candidates (world poses, positive probabilities in [0, 1], widths), best first, and the cloud used."""
        start = time.perf_counter()
        camera = check_position(camera_position)
        cloud = self.sampler.preprocess(points_world, workspace)
        if len(cloud) == 0:
            return GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), cloud
        normals = self.sampler.normals(cloud, camera)
        candidates = self.sampler.candidates(cloud, normals, np.random.default_rng(self.seed))
        features = self.featurize(cloud, normals, candidates.poses)
        self.timing.preprocessing = 1000 * (time.perf_counter() - start)
        start = time.perf_counter()
        scores = positive_probability(self.model, features)
        self.timing.forward = 1000 * (time.perf_counter() - start)
        order = np.argsort(-scores, kind="stable")
        return GraspArray(candidates.poses[order], scores[order], candidates.widths[order]), cloud


@torch.no_grad()
def positive_probability(model: torch.nn.Module, features: np.ndarray) -> np.ndarray:
    """The model's softmax probability of the positive class (index 1) per example, in batches."""
    model.eval()
    parts = [torch.softmax(model(torch.from_numpy(features[s:s + _BATCH])), dim=1)[:, 1] for s in range(0, len(features), _BATCH)]
    return torch.cat(parts).double().numpy() if parts else np.zeros(0)
