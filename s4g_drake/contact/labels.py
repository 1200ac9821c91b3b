"""Grasp labels (S4G Sec. 4): per-object grasp caches, scene analysis, association to viewed points.

1. **Object cache.** Each object's surface is sampled densely with its true
   outward normals; the contact model (s4g_drake.contact) proposes and scores
   grasps on the object alone, in the object frame. The result is stored next
   to the object (`grasps.npz`), keyed by the mesh and the parameters, and
   reused by every scene: the paper's trick for fast generation.
2. **Scene analysis.** The cached grasps are moved into the scene and judged
   again against the complete scene cloud (every other object, the bin, the
   table), with the robustness minimum over the se(3) perturbations, the hand
   open to each grasp's pre-grasp opening (the width it was labelled with).
   The cache keeps a random draw of its pairs' approaches and depths, so in
   clutter an object can lose every cached grasp to a neighbour or a wall
   while other approaches of the same pairs stay free. An object left without
   a label gets the sweep: every cached contact pair at every approach and
   depth (`ObjectGrasps.swept`), judged the same way.
3. **Association.** A viewed point of object k takes the best viable grasp of
   object k with a contact within ASSOCIATION_RADIUS of it; a point with none
   is a negative (score 0, class 0). With a camera position (the "view" rule),
   it takes instead, among those within APPROACH_TOLERANCE of the best score,
   the grasp whose approach is nearest the camera ray through the point: one
   contact pair admits many viable approaches about its closing axis, and the
   best-scored one is an arbitrary pick among them, so the "best" rule gives the
   network targets that visible geometry does not decide.
4. **Score classes.** class 0 = no viable grasp, classes 1..K-1 split the
   viable scores at thresholds taken from the cache's score distribution.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from s4g_drake.contact import GraspEvaluator, sample_grasps
from s4g_drake.contact.candidates import DEFAULT_APPROACHES, DEFAULT_DEPTH_FRACTIONS, grasp_candidates
from s4g_drake.contact.pairs import ContactPairs
from s4g_drake.contact.evaluate import lowest_hand_point
from s4g_drake.world.geometry import perturbations
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GripperGeometry
from s4g_drake.world.objects.model import ObjectModel

CACHE_NAME = "grasps.npz"
CACHE_VERSION = 2  # 2: the robust score only on a uniform draw of the plainly viable candidates (sample_grasps' max_grasps)
ASSOCIATION_RADIUS = 0.01
OBJECT_SPACING = 0.003
MAX_PAIRS = 1500
MAX_CACHED = 3000
GROUND_MARGIN = 0.005
N_CLASSES = 3
APPROACH_TOLERANCE = 0.2
APPROACH_RULES = ("best", "view")


@dataclass(frozen=True, eq=False)
class ObjectGrasps:
    """An object's viable grasps in its own frame, with their two contact points (N, 2, 3)."""

    grasps: GraspArray
    contacts: np.ndarray

    def save(self, path: Path, key: str) -> None:
        tmp = path.with_name(f".{path.name}.tmp.npz")
        np.savez_compressed(tmp, key=key, contacts=self.contacts, **self.grasps.as_arrays())
        tmp.replace(path)

    def swept(self, gripper: GripperGeometry = GRIPPER) -> ObjectGrasps:
        """Every distinct contact pair of these grasps at every approach and depth (`grasp_candidates`'
        defaults), unscored (score 0): the candidates the cache drew its grasps from, for its pairs."""
        pairs = np.unique(self.contacts.reshape(-1, 6), axis=0).reshape(-1, 2, 3)
        index = np.arange(len(pairs))
        candidates = grasp_candidates(pairs.reshape(-1, 3), ContactPairs(2 * index, 2 * index + 1, np.ones(len(pairs))), gripper)
        return ObjectGrasps(candidates.grasps, pairs[candidates.pair])

    @classmethod
    def load(cls, path: Path, key: str) -> ObjectGrasps | None:
        """The cache at `path`, or None when it is missing, unreadable or for other parameters."""
        try:
            with np.load(path) as data:
                if str(data["key"]) != key:
                    return None
                return cls(GraspArray(data["poses"], data["scores"], data["widths"]), data["contacts"])
        except (OSError, KeyError, ValueError):
            return None


def cache_key(obj: ObjectModel, gripper: GripperGeometry = GRIPPER) -> str:
    """Hash of the object's mesh bytes, the gripper's dimensions, the robustness set and the cache and candidate parameters."""
    h = hashlib.sha256(obj.visual_mesh.read_bytes())
    h.update(json.dumps([CACHE_VERSION, gripper.geometry_key(), OBJECT_SPACING, MAX_PAIRS, MAX_CACHED, DEFAULT_APPROACHES,
                         list(DEFAULT_DEPTH_FRACTIONS), np.round(perturbations(), 12).tolist()]).encode())
    return h.hexdigest()[:20]


def build_object_grasps(obj: ObjectModel, seed: int = 0, gripper: GripperGeometry = GRIPPER) -> ObjectGrasps:
    """Propose and score grasps on the object alone (object frame); keep at most MAX_CACHED."""
    rng = np.random.default_rng(seed)
    mesh = obj.load_mesh()
    count = max(int(mesh.area / OBJECT_SPACING**2), 500)
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=rng)
    normals = mesh.face_normals[faces]
    sampled = sample_grasps(points, normals, np.zeros(len(points), int), rng, gripper=gripper, max_pairs=MAX_PAIRS,
                            max_grasps=MAX_CACHED)
    return ObjectGrasps(sampled.grasps, sampled.contacts)


def object_grasps(obj: ObjectModel, gripper: GripperGeometry = GRIPPER) -> ObjectGrasps:
    """The object's cached grasps, built and stored beside its mesh on first use."""
    key = cache_key(obj, gripper)
    path = obj.visual_mesh.parent / CACHE_NAME
    cached = ObjectGrasps.load(path, key)
    if cached is None:
        cached = build_object_grasps(obj, gripper=gripper)
        cached.save(path, key)
    return cached


@dataclass(frozen=True, eq=False)
class SceneGrasps:
    """The viable grasps of a scene (world frame), with the index of the object each belongs to."""

    grasps: GraspArray
    contacts: np.ndarray
    owner: np.ndarray


def analyse_scene(
    poses: np.ndarray,
    caches: Sequence[ObjectGrasps],
    evaluator: GraspEvaluator,
    ground_z: float | None = None,
    robust: bool = True,
    include: np.ndarray | None = None,
    sweep: bool = True,
) -> SceneGrasps:
    """Move each object's cached grasps to its pose and re-score them against the complete scene.

    With `include` (a mask over the objects), only those objects' grasps are scored; the others stay
    in the scene as obstacles, and each grasp's owner is still its object's index in `poses`.

    A grasp stays viable only if its robust score is > 0 and its closing region
    holds the points of its own object alone (`robust` False: its plain score, at its own pose only). With `ground_z` (the table top, below which nothing
    is free), grasps whose hand reaches more than GROUND_MARGIN below it are dropped unscored: a
    settled object rules out most of its cached approaches that way, and the test costs nothing.
    With `sweep`, an object left without a viable grasp is judged again on its swept candidates
    (`ObjectGrasps.swept`, the module docstring); their collisions are found first, cheaply, since
    most of them meet the neighbour or the wall that took the cached ones.
    """
    chosen = [k for k in range(len(poses)) if include is None or include[k]]
    found = _scene_grasps(poses, caches, chosen, evaluator, ground_z, robust)
    if sweep:
        bare = sorted(set(chosen) - set(found.owner.tolist()))
        swept = _scene_grasps(poses, {k: caches[k].swept(evaluator.gripper) for k in bare}, bare, evaluator, ground_z, robust,
                              plain_first=True)
        found = _joined(found, swept)
    return found


def _scene_grasps(poses: np.ndarray, caches: Sequence[ObjectGrasps] | dict[int, ObjectGrasps], chosen: Sequence[int],
                  evaluator: GraspEvaluator, ground_z: float | None, robust: bool, plain_first: bool = False) -> SceneGrasps:
    """The viable grasps of objects `chosen` (`analyse_scene`); with `plain_first`, only the grasps the plain
    score accepts, found with the collision pre-test, get the robust score."""
    world, widths, contacts, owner = [], [], [], []
    for k in chosen:
        X, cache = poses[k], caches[k]
        world.append(X @ cache.grasps.poses)
        widths.append(cache.grasps.widths)
        contacts.append(cache.contacts @ X[:3, :3].T + X[:3, 3])
        owner.append(np.full(len(cache.grasps), k))
    if not world or not sum(len(w) for w in world):
        return _no_grasps()
    world_poses, widths = np.concatenate(world), np.concatenate(widths)
    contacts, owner = np.concatenate(contacts), np.concatenate(owner)
    keep = np.ones(len(world_poses), bool)
    if ground_z is not None:
        keep = lowest_hand_point(world_poses, evaluator.gripper, widths) >= ground_z - GROUND_MARGIN
    if plain_first and keep.any():
        plain = evaluator.evaluate(world_poses[keep], widths[keep], skip_collided=True)
        keep[keep] = (plain.score > 0) & (plain.object_id == owner[keep])
    if not keep.any():
        return _no_grasps()
    world_poses, widths, contacts, owner = world_poses[keep], widths[keep], contacts[keep], owner[keep]
    scores = evaluator.evaluate_robust(world_poses, widths=widths) if robust else evaluator.evaluate(world_poses, widths)
    viable = (scores.score > 0) & (scores.object_id == owner)
    grasps = GraspArray(world_poses[viable], scores.score[viable], widths[viable])
    return SceneGrasps(grasps, contacts[viable], owner[viable])


def _joined(first: SceneGrasps, second: SceneGrasps) -> SceneGrasps:
    """Both scenes' grasps, `first`'s first."""
    if not len(second.grasps):
        return first
    return SceneGrasps(GraspArray.concatenate([first.grasps, second.grasps]), np.concatenate([first.contacts, second.contacts]), np.concatenate([first.owner, second.owner]))


def _no_grasps() -> SceneGrasps:
    return SceneGrasps(GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), np.zeros((0, 2, 3)), np.zeros(0, int))


@dataclass(frozen=True, eq=False)
class PointLabels:
    """Per viewed point: its grasp's score (0 if none), class, rotation (3×3), translation (world) and
    width (m; 0 if none)."""

    score: np.ndarray
    score_class: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    grasp_index: np.ndarray
    width: np.ndarray


def associate(points: np.ndarray, ids: np.ndarray, scene: SceneGrasps, thresholds: np.ndarray, radius: float = ASSOCIATION_RADIUS,
              camera: np.ndarray | None = None, tolerance: float = APPROACH_TOLERANCE) -> PointLabels:
    """Give each viewed point a viable grasp of its own object with a contact within `radius`.

    Without `camera`, the best-scored one; with it, the one nearest the camera ray among those scoring
    at least (1 − `tolerance`) × the point's best (the module docstring's "view" rule).
    """
    n = len(points)
    best = np.full(n, -1)
    if len(scene.grasps) and n:
        tree = cKDTree(scene.contacts.reshape(-1, 3))
        pairs = cKDTree(points).sparse_distance_matrix(tree, radius, output_type="coo_matrix")
        point, contact = pairs.row, pairs.col
        grasp = contact // 2
        same = ids[point] == scene.owner[grasp]
        point, grasp = point[same], grasp[same]
        score = scene.grasps.scores[grasp]
        if camera is None:
            order = np.lexsort((-score, point))
        else:
            best_score = np.zeros(n)
            np.maximum.at(best_score, point, score)
            ray = points[point] - np.asarray(camera, float)
            alignment = np.einsum("ij,ij->i", scene.grasps.poses[grasp, :3, 0], ray) / np.linalg.norm(ray, axis=1)
            eligible = score >= (1.0 - tolerance) * best_score[point]
            order = np.lexsort((-alignment, ~eligible, point))
        point, grasp = point[order], grasp[order]
        first = np.flatnonzero(np.diff(point, prepend=-1))
        best[point[first]] = grasp[first]
    has = best >= 0
    score = np.where(has, scene.grasps.scores[np.maximum(best, 0)] if len(scene.grasps) else 0.0, 0.0)
    rotation = np.tile(np.eye(3), (n, 1, 1))
    translation, width = np.zeros((n, 3)), np.zeros(n)
    if has.any():
        rotation[has] = scene.grasps.poses[best[has], :3, :3]
        translation[has] = scene.grasps.poses[best[has], :3, 3]
        width[has] = scene.grasps.widths[best[has]]
    return PointLabels(score, score_classes(score, thresholds), rotation, translation, best, width)


def score_classes(scores: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Class 0 for no viable grasp (score 0); then 1 + the number of thresholds the score reaches."""
    classes = 1 + np.searchsorted(np.asarray(thresholds), scores, side="right")
    return np.where(scores > 0, classes, 0).astype(np.int8)


def class_thresholds(caches: Sequence[ObjectGrasps], n_classes: int = N_CLASSES) -> np.ndarray:
    """Quantiles of the cached viable scores that split them into n_classes − 1 equal-count classes."""
    scores = np.concatenate([c.grasps.scores for c in caches]) if caches else np.zeros(0)
    if len(scores) == 0:
        raise ValueError("no viable grasp in any object cache: cannot set score-class thresholds")
    return np.quantile(scores, np.linspace(0, 1, n_classes)[1:-1])
