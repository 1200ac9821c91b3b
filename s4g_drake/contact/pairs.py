"""Antipodal contact pairs: point pairs a parallel gripper could squeeze.

For contacts p_i, p_j with outward normals n_i, n_j the paper's score is
s_a = cos α_i · cos α_j, α_k being the angle between n_k and the line joining the
contacts, pointing away from the other contact: cos α_i = n_i·u and
cos α_j = −n_j·u with u = (p_i − p_j)/|p_i − p_j|. A negative cosine (the normal
facing the other contact) counts as 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from s4g_drake.contact.normals import ball_pairs, check_cloud
from s4g_drake.world.gripper import GRIPPER, GripperGeometry

# s_a ≥ 0.8: two equally tilted contacts lie within 27° of the joining line, so
# the pair holds already at friction μ = tan 27° ≈ 0.5, half the pads'. It also
# keeps out the many marginal pairs (chords across a curved body) that would
# otherwise crowd the good ones out of a random draw.
MIN_PAIR_SCORE = 0.8


@dataclass(frozen=True, eq=False)
class ContactPairs:
    """Point index pairs (i < j) and their antipodal scores s_a."""

    i: np.ndarray
    j: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.score)

    def __getitem__(self, index: Any) -> ContactPairs:
        return ContactPairs(self.i[index], self.j[index], self.score[index])


def antipodal_score(p_i: np.ndarray, n_i: np.ndarray, p_j: np.ndarray, n_j: np.ndarray) -> np.ndarray:
    """s_a = max(cos α_i, 0) · max(cos α_j, 0) for (M, 3) contacts and unit outward normals."""
    u = p_i - p_j
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    return np.maximum((n_i * u).sum(axis=1), 0.0) * np.maximum(-(n_j * u).sum(axis=1), 0.0)


def antipodal_pairs(
    points: np.ndarray, normals: np.ndarray, gripper: GripperGeometry = GRIPPER, min_score: float = MIN_PAIR_SCORE
) -> ContactPairs:
    """Every pair (i < j) no wider than the gripper's max opening with s_a ≥ `min_score`.

    s_a ≥ s needs cos α_i ≥ s, which puts p_j inside the ball of radius
    c = L / (2s) centred at p_i − c·n_i (L the max opening): one ball query per
    point, in chunks, finds every pair with far fewer candidates than the full
    L-ball when s is high.
    """
    points, normals, _ = check_cloud(points, normals)
    if not 0 < min_score <= 1:
        raise ValueError(f"min_score must be in (0, 1], got {min_score}")
    reach = gripper.max_opening / (2 * min_score)
    tree = cKDTree(points)
    found = [_scored(points, normals, i, j, gripper.max_opening, min_score)
             for i, j in ball_pairs(tree, points - reach * normals, reach)]
    return ContactPairs(*(np.concatenate(parts) for parts in zip(*found)))


def _scored(
    points: np.ndarray, normals: np.ndarray, i: np.ndarray, j: np.ndarray, max_width: float, min_score: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The candidate pairs (i < j, within the opening) that score at least `min_score`.

    Each pair is met from both ends, so only i < j is kept; cos α_i ≥ s_a is tested
    next, as it is cheap and drops most of the rest.
    """
    i, j = i[i < j], j[i < j]
    away = points[i] - points[j]
    width = np.sqrt(np.einsum("mk,mk->m", away, away))
    cos_i = np.einsum("mk,mk->m", normals[i], away) / np.maximum(width, 1e-12)
    keep = (width > 0) & (width <= max_width) & (cos_i >= min_score)
    i, j = i[keep], j[keep]
    score = antipodal_score(points[i], normals[i], points[j], normals[j])
    good = score >= min_score
    return i[good], j[good], score[good]
