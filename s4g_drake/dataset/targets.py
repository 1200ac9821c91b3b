"""Per-point target sets for the min-over-targets pose loss (`s4g-drake train --targets K`).

A contact pair admits many viable approaches about its closing axis, and a point's stored label is the
best-scored grasp among those with a contact near it: an arbitrary pick among near-equals, so similar
geometry gets different targets and a regressed pose drifts toward their mean, which is no grasp at all.
A point's target set holds its stored label first, then the other viable grasps of its object with a
contact within the labels' association radius (s4g_drake.contact.labels) that score at least
(1 − TARGET_TOLERANCE) × the point's best, best first, up to K in all. The loss then takes, per point,
the target nearest the prediction (s4g_drake.network.losses), as multiple-choice regression does.

A dataset stores each scene's viable grasps but not their contacts; those are recovered from the object
caches the scene was labelled with (`labels.object_grasps`), matched pose by pose, or from their swept
candidates (`ObjectGrasps.swept`) for an object the labels swept.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from s4g_drake.contact.labels import APPROACH_TOLERANCE, ASSOCIATION_RADIUS, ObjectGrasps
from s4g_drake.dataset.store import DatasetError

TARGET_TOLERANCE = APPROACH_TOLERANCE
MATCH_TOLERANCE = 1e-5


@dataclass(frozen=True, eq=False)
class SceneTargets:
    """A scene's viable grasps (world frame) with their contacts (G, 2, 3), scores and owning object."""

    poses: np.ndarray
    contacts: np.ndarray
    scores: np.ndarray
    owner: np.ndarray


def scene_targets(object_poses: np.ndarray, caches: Sequence[ObjectGrasps], poses: np.ndarray, scores: np.ndarray,
                  owner: np.ndarray, name: str = "the scene") -> SceneTargets:
    """The viable grasps `poses` (owned by objects `owner`) with the contacts of the cached grasps they came from.

    Each viable grasp is a cached grasp of its object, or one of its swept candidates, moved to the
    object's pose; a grasp neither reproduces means the caches changed since the data was generated,
    and is refused.
    """
    contacts = np.zeros((len(poses), 2, 3))
    for k in np.unique(owner):
        mine = np.flatnonzero(owner == k)
        contacts[mine] = _matched_contacts(object_poses[k], caches[k], poses[mine], name)
    return SceneTargets(poses, contacts, scores, owner)


def _matched_contacts(X: np.ndarray, cache: ObjectGrasps, poses: np.ndarray, name: str) -> np.ndarray:
    """The world contacts (M, 2, 3) of the grasps `poses` of the object at `X`: those of the cached grasps that
    reproduce them, or else of the swept candidates (computed only then)."""
    query = poses[:, :3].reshape(len(poses), -1)
    for candidates in _cached_then_swept(cache):
        if not len(candidates.grasps):
            continue
        world = X @ candidates.grasps.poses
        distance, match = cKDTree(world[:, :3].reshape(len(world), -1)).query(query)
        if distance.max(initial=0.0) <= MATCH_TOLERANCE:
            return candidates.contacts[match] @ X[:3, :3].T + X[:3, 3]
    raise DatasetError(f"{name}: its grasps are not in the object caches; regenerate the data or restore the caches")


def _cached_then_swept(cache: ObjectGrasps) -> Iterator[ObjectGrasps]:
    yield cache
    yield cache.swept()


def point_targets(points: np.ndarray, ids: np.ndarray, best: np.ndarray, targets: SceneTargets, k: int,
                  radius: float = ASSOCIATION_RADIUS, tolerance: float = TARGET_TOLERANCE) -> np.ndarray:
    """(n, k) grasp indices into `targets` per point, −1 where a set is shorter; column 0 is `best` (n,), the stored label's index (−1: none)."""
    n = len(points)
    out = np.full((n, k), -1)
    out[:, 0] = best
    if k == 1 or not len(targets.poses) or not (best >= 0).any():
        return out
    pairs = cKDTree(points).sparse_distance_matrix(cKDTree(targets.contacts.reshape(-1, 3)), radius, output_type="coo_matrix")
    point, grasp = pairs.row, pairs.col // 2
    keep = (best[point] >= 0) & (ids[point] == targets.owner[grasp]) & (grasp != best[point])
    keep &= targets.scores[grasp] >= (1.0 - tolerance) * targets.scores[np.maximum(best[point], 0)]
    point, grasp = point[keep], grasp[keep]
    order = np.lexsort((grasp, -targets.scores[grasp], point))
    point, grasp = point[order], grasp[order]
    unique = np.ones(len(point), bool)
    unique[1:] = (np.diff(point) != 0) | (np.diff(grasp) != 0)
    point, grasp = point[unique], grasp[unique]
    rank = np.arange(len(point)) - np.searchsorted(point, point)
    fits = rank < k - 1
    out[point[fits], 1 + rank[fits]] = grasp[fits]
    return out


def label_indices(poses: np.ndarray, rotation: np.ndarray, translation: np.ndarray, score_class: np.ndarray) -> np.ndarray:
    """Index (n,) of each positive point's stored label among the scene's viable `poses` (−1 for negatives)."""
    best = np.full(len(score_class), -1)
    positive = np.flatnonzero(score_class > 0)
    if not len(positive):
        return best
    if not len(poses):
        raise DatasetError("a view has positive points but its scene has no viable grasps")
    labels = np.concatenate([rotation[positive].reshape(len(positive), -1), translation[positive]], axis=1)
    table = np.concatenate([poses[:, :3, :3].reshape(len(poses), -1), poses[:, :3, 3]], axis=1)
    distance, match = cKDTree(table).query(labels)
    if distance.max() > MATCH_TOLERANCE:
        raise DatasetError("a view's labels are not among its scene's viable grasps; the data is damaged")
    best[positive] = match
    return best
