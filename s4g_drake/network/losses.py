"""The S4G training loss (paper Sec. 5.1) and the symmetric rotation error used for validation.

L = λ_rot·L_rot + λ_t·L_t + λ_s·L_s, where L_rot and L_t are averaged over the
points with a viable grasp (class > 0; both 0 when there is none) and L_s, a
class-weighted cross-entropy, over every point (weighted mean, as torch does).

L_t is the L2 distance ‖t̂ − t‖ in metres, not its square: grasp origins lie
3–7 cm from their points, and squared metres (~2.5e-3) times λ_t = 20 gave the
translation 0.5 % of the loss, so a first run never learned it (48 mm error
after two epochs, the error of predicting no offset at all). It is taken at the network's anchor
point (`anchor` metres along each grasp's approach axis from its origin, NetworkConfig.translation_anchor),
the point the translation head predicts.

With target sets (rotation (B, N, K, 3, 3), translation (B, N, K, 3) and a target_mask (B, N, K);
s4g_drake.dataset.targets) each point's pose terms are those of the target with the least
λ_rot·L_rot + λ_t·L_t, a multiple-choice loss: a point whose viable grasps differ is pulled toward the
nearest of them, not toward their mean. K = 1 is the paper's loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from s4g_drake.network.config import LossConfig
from s4g_drake.network.model import S4GOutput
from s4g_drake.world.geometry import SYMMETRY_FLIP

_INTEGER_DTYPES = (torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64)


@dataclass(frozen=True, eq=False)
class LossTerms:
    """The total loss and its unweighted terms (scalar tensors; the total keeps the graph; width is 0
    without a width head)."""

    total: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    score: torch.Tensor
    width: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        """Plain numbers for logging."""
        return {name: getattr(self, name).item() for name in ("total", "rotation", "translation", "score", "width")}


def _flip_diagonal(like: torch.Tensor) -> torch.Tensor:
    """(1, −1, −1), the diagonal of the symmetry flip, as a tensor like `like`."""
    return torch.as_tensor(np.diag(SYMMETRY_FLIP)[:3].copy(), dtype=like.dtype, device=like.device)


def symmetric_rotation_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-rotation min over {R_gt, R_gt·diag(1, −1, −1)} of the squared Frobenius distance, shape (...)."""
    direct = (pred - gt).square().sum((-2, -1))
    flipped = (pred - gt * _flip_diagonal(gt)).square().sum((-2, -1))
    return torch.minimum(direct, flipped)


def _geodesic_angle(m: torch.Tensor) -> torch.Tensor:
    """Rotation angle (radians) of (..., 3, 3) rotations, via atan2 so it stays accurate near 0 and π."""
    cos = (m.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    vee = torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    return torch.atan2(vee.norm(dim=-1) / 2, cos)


def symmetric_rotation_error_deg(pred_R: torch.Tensor, gt_R: torch.Tensor) -> torch.Tensor:
    """Per-rotation geodesic angle in degrees to the nearer of R_gt and R_gt·diag(1, −1, −1), shape (...)."""
    if pred_R.shape != gt_R.shape or pred_R.shape[-2:] != (3, 3):
        raise ValueError(
            f"rotations must be matching (..., 3, 3) tensors, got {tuple(pred_R.shape)} and {tuple(gt_R.shape)}"
        )
    relative = gt_R.transpose(-2, -1) @ pred_R
    flipped = relative * _flip_diagonal(relative)[:, None]
    return torch.rad2deg(torch.minimum(_geodesic_angle(relative), _geodesic_angle(flipped)))


def s4g_loss(
    output: S4GOutput,
    score_class: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    config: LossConfig | None = None,
    anchor: float = 0.0,
    target_mask: torch.Tensor | None = None,
    width: torch.Tensor | None = None,
) -> LossTerms:
    """The S4G loss of per-point predictions against labels score_class (B, N), rotation (B, N, 3, 3), translation (B, N, 3).

    Target sets (see the module docstring) come as rotation (B, N, K, 3, 3), translation (B, N, K, 3) and
    `target_mask` (B, N, K). The translation term compares the anchor points, `anchor` metres along each
    approach axis. With a width head, `width` (B, N) are the labels' widths: the term is their mean
    absolute error (m) over the viable points, against each point's stored label (the grasps of one
    target set share its contact pair, hence its width).
    """
    config = config or LossConfig()
    rotation, translation, target_mask = _as_target_sets(rotation, translation, target_mask)
    _check_labels(output, score_class, rotation, translation, target_mask, len(config.class_weights))
    weights = torch.as_tensor(config.class_weights, dtype=output.logits.dtype, device=output.logits.device)
    score = F.cross_entropy(output.logits.flatten(0, 1), score_class.flatten().long(), weight=weights)
    viable = score_class > 0
    count = viable.sum().clamp(min=1)
    rot_k, trans_k = pose_terms(output, rotation, translation, anchor)
    nearest = nearest_target(rot_k, trans_k, target_mask, config)[..., None]
    rot = (rot_k.gather(-1, nearest)[..., 0] * viable).sum() / count
    trans = (trans_k.gather(-1, nearest)[..., 0] * viable).sum() / count
    total = config.rotation_weight * rot + config.translation_weight * trans + config.score_weight * score
    spread = torch.zeros((), device=total.device)
    if output.width is not None:
        if width is None:
            raise ValueError("the network has a width head but the batch has no width labels")
        spread = ((output.width - width).abs() * viable).sum() / count
        total = total + config.width_weight * spread
    return LossTerms(total, rot.detach(), trans.detach(), score.detach(), spread.detach())


def pose_terms(output: S4GOutput, rotation: torch.Tensor, translation: torch.Tensor, anchor: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """L_rot and L_t (B, N, K) of each point's prediction against each of its targets (B, N, K, 3, 3), (B, N, K, 3)."""
    predicted_r, predicted_t = output.rotation[:, :, None], output.translation[:, :, None]
    offset = anchor_point(predicted_t, predicted_r, anchor) - anchor_point(translation, rotation, anchor)
    return symmetric_rotation_loss(predicted_r, rotation), offset.square().sum(-1).add(1e-12).sqrt()


def nearest_target(rot_k: torch.Tensor, trans_k: torch.Tensor, target_mask: torch.Tensor, config: LossConfig) -> torch.Tensor:
    """Index (B, N) of each point's target with the least λ_rot·L_rot + λ_t·L_t among those in `target_mask`."""
    cost = config.rotation_weight * rot_k + config.translation_weight * trans_k
    return cost.masked_fill(~target_mask, float("inf")).argmin(-1)


def _as_target_sets(rotation: torch.Tensor, translation: torch.Tensor, target_mask: torch.Tensor | None):
    """Single labels (B, N, 3, 3), (B, N, 3) as one-target sets; target sets, with their mask, pass through."""
    if target_mask is None:
        rotation, translation = rotation.unsqueeze(2), translation.unsqueeze(2)
        target_mask = torch.ones(rotation.shape[:3], dtype=torch.bool, device=rotation.device)
    return rotation, translation, target_mask


def anchor_point(translation: torch.Tensor, rotation: torch.Tensor, anchor: float) -> torch.Tensor:
    """The point `anchor` metres along the approach axis (the rotation's first column) from the grasp origin."""
    return translation + anchor * rotation[..., :, 0]


def _check_labels(output: S4GOutput, score_class: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor,
                  target_mask: torch.Tensor, n_classes: int) -> None:
    """ValueError unless the labels match the predictions' shapes and hold valid, finite values."""
    batch = output.logits.shape[:2]
    if output.logits.shape[-1] != n_classes:
        raise ValueError(
            f"the loss has {n_classes} class weights but the logits have {output.logits.shape[-1]} classes"
        )
    if score_class.shape != batch or score_class.dtype not in _INTEGER_DTYPES:
        raise ValueError(
            f"score_class must be an integer tensor of shape {tuple(batch)}, got {score_class.dtype} {tuple(score_class.shape)}"
        )
    k = rotation.shape[2] if rotation.dim() == 5 else -1
    if rotation.shape != (*batch, k, 3, 3) or translation.shape != (*batch, k, 3) or target_mask.shape != (*batch, k):
        raise ValueError(
            f"rotation and translation labels must have shapes {(*batch, 3, 3)} and {(*batch, 3)} (or target sets "
            f"{(*batch, 'K', 3, 3)}, {(*batch, 'K', 3)} with a mask {(*batch, 'K')}), got {tuple(rotation.shape)} and {tuple(translation.shape)}"
        )
    if target_mask.dtype != torch.bool or not target_mask.any(-1).all():
        raise ValueError("target_mask must be boolean with at least one target per point")
    if score_class.numel() and (score_class.min() < 0 or score_class.max() >= n_classes):
        raise ValueError(f"score_class values must lie in [0, {n_classes})")
    if not (torch.isfinite(rotation).all() and torch.isfinite(translation).all()):
        raise ValueError("rotation or translation labels contain NaN or inf")
