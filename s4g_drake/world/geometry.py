"""SE(3) helpers for grasp poses: the exponential map, the robustness perturbations,
the gripper's 180° symmetry and the 6D rotation representation.

Twists are ordered ξ = (ω, v): rotation first, then translation. All functions
are batched over a leading axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

ROTATION_TOLERANCE = 1e-5
_SMALL_ANGLE = 1e-2
# Right-multiplying a pose by this turns it 180° about its own approach (x) axis.
SYMMETRY_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])
SYMMETRY_FLIP.setflags(write=False)


def as_rigid_transforms(poses: Any, name: str = "poses") -> np.ndarray:
    """`poses` as a float (N, 4, 4) array of proper rigid transforms, or a ValueError naming the problem."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (N, 4, 4), got {poses.shape}")
    if not np.isfinite(poses).all():
        raise ValueError(f"{name} contain NaN or inf")
    if np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(initial=0.0) > ROTATION_TOLERANCE:
        raise ValueError(f"{name} must have the bottom row [0, 0, 0, 1]")
    R = poses[:, :3, :3]
    orthogonality = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(initial=0.0)
    if orthogonality > ROTATION_TOLERANCE or (np.linalg.det(R) <= 0).any():
        raise ValueError(f"{name} must hold proper rotations (RᵀR = I within {ROTATION_TOLERANCE}, det R = +1)")
    return poses


def skew(w: np.ndarray) -> np.ndarray:
    """(N, 3) vectors → (N, 3, 3) matrices with skew(w) @ u = w × u."""
    S = np.zeros((len(w), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    return S - S.transpose(0, 2, 1)


def _series_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A = sin θ/θ, B = (1 − cos θ)/θ², C = (θ − sin θ)/θ³, by Taylor series below 0.01 rad."""
    small = theta < _SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    t2 = theta**2
    A = np.where(small, 1 - t2 / 6 + t2**2 / 120, np.sin(t) / t)
    B = np.where(small, 0.5 - t2 / 24 + t2**2 / 720, (1 - np.cos(t)) / t**2)
    C = np.where(small, 1 / 6 - t2 / 120 + t2**2 / 5040, (t - np.sin(t)) / t**3)
    return A, B, C


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Exponential map of (N, 6) twists (ω, v) to (N, 4, 4) rigid transforms, in closed form.

    R = I + A·Ŵ + B·Ŵ², t = (I + B·Ŵ + C·Ŵ²)·v (Rodrigues), with a series for small |ω|.
    """
    xi = np.asarray(xi, dtype=float)
    if xi.ndim != 2 or xi.shape[1] != 6:
        raise ValueError(f"twists must have shape (N, 6), got {xi.shape}")
    if not np.isfinite(xi).all():
        raise ValueError("twists contain NaN or inf")
    W = skew(xi[:, :3])
    W2 = W @ W
    A, B, C = (c[:, None, None] for c in _series_coefficients(np.linalg.norm(xi[:, :3], axis=1)))
    T = np.tile(np.eye(4), (len(xi), 1, 1))
    T[:, :3, :3] += A * W + B * W2
    T[:, :3, 3] = ((np.eye(3) + B * W + C * W2) @ xi[:, 3:, None])[:, :, 0]
    return T


def _so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ω (N, 3), |ω| ∈ [0, π], of (N, 3, 3) rotations.

    Below π/2 the axis comes from the antisymmetric part R − Rᵀ; above, from the
    symmetric part R + Rᵀ (its sign from R − Rᵀ), so both ends stay accurate.
    """
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    small = theta < np.pi / 2
    A = _series_coefficients(np.where(small, theta, 0.0))[0]
    outer = R + R.transpose(0, 2, 1) - 2 * np.where(small, 0.0, cos)[:, None, None] * np.eye(3)
    column = np.argmax(np.diagonal(outer, axis1=1, axis2=2), axis=1)
    axis = outer[np.arange(len(R)), :, column]
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
    axis *= np.where((axis * vee).sum(axis=1) < 0, -1.0, 1.0)[:, None]
    return np.where(small[:, None], vee / (2 * A[:, None]), theta[:, None] * axis)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`se3_exp`: (N, 4, 4) rigid transforms → (N, 6) twists (ω, v), |ω| ≤ π."""
    T = as_rigid_transforms(T, "transforms")
    omega = _so3_log(T[:, :3, :3])
    W = skew(omega)
    theta = np.linalg.norm(omega, axis=1)
    A, B, _ = _series_coefficients(theta)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    D = np.where(small, 1 / 12 + theta**2 / 720, (1 - A / (2 * B)) / safe**2)
    V_inv = np.eye(3) - 0.5 * W + D[:, None, None] * (W @ W)
    return np.concatenate([omega, (V_inv @ T[:, :3, 3:])[:, :, 0]], axis=1)


@dataclass(frozen=True)
class ErrorBudget:
    """The execution error a grasp label must survive: hand-eye calibration plus control.

    Calibration: a checkerboard hand-eye calibration of a head camera leaves about 2 mm and 0.9°.
    Control: the simulated clearing's hand stood 0.18 mm and 0.6° (p90) off its planned grasp when the
    approach ended. The robustness set's sizes are their sums, rounded up to the next 0.5 mm and 0.5°.
    """

    calibration_m: float = 0.002
    calibration_deg: float = 0.9
    control_m: float = 0.00018
    control_deg: float = 0.6

    @property
    def shift(self) -> float:
        """The perturbation set's translation (m)."""
        return math.ceil(round((self.calibration_m + self.control_m) / 0.0005, 9)) * 0.0005

    @property
    def turn_deg(self) -> float:
        """The perturbation set's rotation (degrees)."""
        return math.ceil(round((self.calibration_deg + self.control_deg) / 0.5, 9)) * 0.5


EXECUTION_BUDGET = ErrorBudget()
# Named robustness sets, (translation m, rotation deg): the default sized to the execution's error budget,
# and the S4G release's 9 poses (±5 mm along the closing and thickness axes, no turns).
ROBUSTNESS_SETS: dict[str, tuple[float, float]] = {
    "execution": (EXECUTION_BUDGET.shift, EXECUTION_BUDGET.turn_deg),
    "s4g": (0.005, 0.0),
}
ROBUST_SHIFT, ROBUST_TURN_DEG = ROBUSTNESS_SETS["execution"]


def perturbations(translation: float = ROBUST_SHIFT, rotation_deg: float = ROBUST_TURN_DEG) -> np.ndarray:
    """The robustness set: (15, 6) twists in the grasp's own frame, the identity first.

    * the 3 × 3 grid of shifts {−t, 0, +t} along the closing (y, "width") and
      thickness (z, "height") axes — the S4G release's 9 poses, identity included;
    * ±rotation_deg about the grasp's x, y and z axes, about the grasp origin (the finger base, the
      point the IK places).

    The defaults come from :data:`EXECUTION_BUDGET` (2.5 mm, 1.5°): a set much larger than the
    execution's error rules out grasps that would hold (about the finger base a turn moves a fingertip
    contact 8 cm away sideways by 8 cm · sin θ). :data:`ROBUSTNESS_SETS` names the S4G release's set
    too. A size of 0 drops its (then identical) twists.

    A perturbed pose is h_j = h · exp(ξ̂_j): the twist is expressed in the grasp
    frame, so "+5 mm along y" moves the gripper along its own closing axis. This
    is the paper's exp(ξ̂_j)·h with the twist given in the world frame as
    Ad_h ξ_j, since h · exp(ξ̂) · h⁻¹ = exp((Ad_h ξ)^).
    """
    if translation < 0 or rotation_deg < 0:
        raise ValueError("perturbation sizes must be >= 0")
    steps = np.array([-translation, 0.0, translation])
    shifts = np.zeros((9, 6))
    shifts[:, 4:] = np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(9, 2)
    turns = np.zeros((6, 6))
    turns[:, :3] = np.kron(np.eye(3), [[1.0], [-1.0]]) * np.deg2rad(rotation_deg)
    moves = np.concatenate([shifts, turns])
    return np.concatenate([np.zeros((1, 6)), moves[np.any(moves != 0, axis=1)]])


def symmetric_poses(poses: np.ndarray) -> np.ndarray:
    """The same physical grasps turned 180° about their approach axis: h · diag(1, −1, −1, 1)."""
    return np.asarray(poses, dtype=float) @ SYMMETRY_FLIP


def _namespace(a: Any) -> Any:
    """numpy for arrays, torch for tensors (imported only when a tensor arrives)."""
    if isinstance(a, np.ndarray):
        return np
    import torch

    if isinstance(a, torch.Tensor):
        return torch
    raise TypeError(f"expected a numpy array or a torch tensor, got {type(a).__name__}")


def rotation_from_6d(a: Any, eps: float = 1e-12) -> Any:
    """(…, 6) vectors a = [a1, a2] → (…, 3, 3) rotations R = [b1, b2, b3] by Gram–Schmidt.

    b1 = N(a1), b2 = N(a2 − ⟨a2, b1⟩ b1), b3 = b1 × b2 (Zhou et al.'s continuous
    6D representation, as in the paper). One code path serves numpy arrays and
    torch tensors (differentiable); `eps` keeps N() finite for degenerate input.
    """
    xp = _namespace(a)
    if a.shape[-1] != 6:
        raise ValueError(f"6D rotations must have a last axis of 6, got shape {tuple(a.shape)}")

    def normalise(v: Any) -> Any:
        return v / xp.sqrt((v * v).sum(-1)[..., None] + eps)

    b1 = normalise(a[..., :3])
    a2 = a[..., 3:]
    b2 = normalise(a2 - (a2 * b1).sum(-1)[..., None] * b1)
    b3 = b1[..., [1, 2, 0]] * b2[..., [2, 0, 1]] - b1[..., [2, 0, 1]] * b2[..., [1, 2, 0]]
    return xp.stack([b1, b2, b3], -1)
