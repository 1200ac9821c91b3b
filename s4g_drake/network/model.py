"""S4GNet: the paper's single-shot grasp network (Sec. 5.1), a PointNet++ segmentation backbone with per-point heads.

For every input point it predicts score-class logits, a rotation (6D → Gram–Schmidt)
and a translation given as an offset from the point. Input is xyz only. The translation head
predicts the grasp's anchor point (`NetworkConfig.translation_anchor`, on the approach axis);
`poses_at` turns it into the grasp frame's origin.

Frame contract: the caller passes each cloud in the world frame (z up) minus
the cloud's own mean (`centre_batch`), subtracts the same mean from the label
translations for training, and adds it back to predicted translations. The
backbone sees only relative coordinates except at its last skip link, so the
centring fixes the offset of that link while keeping gravity's direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from s4g_drake.network.config import NetworkConfig, validate_network_config
from s4g_drake.network.neighbourhoods import Neighbourhoods, check_neighbourhoods, find_neighbourhoods
from s4g_drake.network.ops import blend, gather
from s4g_drake.world.geometry import rotation_from_6d
from s4g_drake.world.gripper import GRIPPER


def centre_batch(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Points minus each cloud's mean (B, N, 3), and the means (B, 1, 3) to add back (the frame contract)."""
    mean = points.mean(dim=1, keepdim=True)
    return points - mean, mean


@dataclass(frozen=True, eq=False)
class S4GOutput:
    """Per-point predictions: logits (B, N, C), rotation (B, N, 3, 3), translation (B, N, 3) in the input frame,
    and width (B, N) in metres when the network has a width head (None otherwise)."""

    logits: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    width: torch.Tensor | None = None


class PointMLP(nn.Module):
    """A shared MLP over the last axis: (linear, batch norm, ReLU) per width, i.e. 1×1 conv + BN + ReLU."""

    def __init__(self, in_channels: int, widths: list[int]):
        super().__init__()
        layers: list[nn.Module] = []
        for width in widths:
            layers += [nn.Linear(in_channels, width, bias=False), nn.BatchNorm1d(width), nn.ReLU(inplace=True)]
            in_channels = width
        self.layers = nn.Sequential(*layers)
        self.out_channels = in_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., C_in) → (..., C_out), batch norm taken over every leading position."""
        return self.layers(x.reshape(-1, x.shape[-1])).view(*x.shape[:-1], self.out_channels)


class SetAbstraction(nn.Module):
    """FPS centroids and their balls (s4g_drake.network.neighbourhoods) → shared MLP on [relative xyz / radius,
    features] → max-pool over the ball.

    Training pools with `max`, whose backward routes each gradient to one member by index, about twice
    as fast as `amax`'s, which spreads it over tied members by masks; a tie is a repeated member (padding,
    or a point drawn twice), whose identical rows make the weights' gradients equal either way.
    Relative coordinates are divided by the radius so they are O(1) at every level. In eval mode a
    ball's repeated members (padding, or copies of one point when a cloud was drawn with replacement,
    as the detector does to reach 25600 points) go through the MLP once: the max over a multiset is the
    max over its set, so the output is the same and the first layer does about 40 % less work.
    """

    def __init__(self, in_channels: int, radius: float, widths: list[int]):
        super().__init__()
        self.radius = radius
        self.mlp = PointMLP(in_channels + 3, widths)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None, sample: torch.Tensor,
                ball: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3), (B, N, C) or None, FPS indices (B, S), ball members (B, S, k) → centroids (B, S, 3),
        features (B, S, C')."""
        centres = gather(xyz, sample)
        if not self.training:
            return centres, self._pool_distinct(xyz, feats, centres, ball)
        grouped = (gather(xyz, ball) - centres[:, :, None]) / self.radius
        if feats is not None:
            grouped = torch.cat([grouped, gather(feats, ball)], -1)
        return centres, self.mlp(grouped).max(2).values

    def _pool_distinct(self, xyz: torch.Tensor, feats: torch.Tensor | None, centres: torch.Tensor, ball: torch.Tensor) -> torch.Tensor:
        """The max-pooled MLP over each ball's distinct members.

        At the first level (no features) points with equal coordinates count as one; deeper levels
        hold FPS centroids, which are distinct points, so equal indices suffice there.
        """
        (b, n, _), s = xyz.shape, centres.shape[1]
        members = ball if feats is not None else gather(_first_copies(xyz)[..., None], ball)[..., 0]
        members = members.sort(-1).values
        keep = torch.ones_like(members, dtype=torch.bool)
        keep[..., 1:] = members[..., 1:] != members[..., :-1]
        group = torch.arange(b * s, device=xyz.device).view(b, s, 1).expand_as(members)[keep]
        point = (torch.arange(b, device=xyz.device).view(b, 1, 1) * n + members)[keep]  # into the B·N stacked points
        if feats is None:
            out = self.mlp((xyz.reshape(b * n, 3)[point] - centres.reshape(b * s, 3)[group]) / self.radius)
        else:
            out = self._mlp_split_first(xyz.reshape(b * n, 3), feats.reshape(b * n, -1), centres.reshape(b * s, 3), point, group)
        pooled = out.new_full((b * s, out.shape[-1]), float("-inf"))
        return pooled.scatter_reduce_(0, group[:, None].expand_as(out), out, "amax").view(b, s, -1)

    def _mlp_split_first(self, xyz, feats, centres, point, group) -> torch.Tensor:
        """The MLP on rows [(xyz[point] − centres[group]) / r, feats[point]], its first (linear) layer split.

        That layer is W_x·(x − c)/r + W_f·f = (W_x·x/r + W_f·f) − W_x·c/r: the first term is taken once
        per point and the second once per centroid, instead of once per (centroid, member) row, which
        removes about a quarter of the deeper levels' work.
        """
        first, rest = self.mlp.layers[0], self.mlp.layers[1:]
        w_x, w_f = first.weight[:, :3] / self.radius, first.weight[:, 3:]
        per_point = torch.addmm(first.bias, xyz, w_x.T) if first.bias is not None else xyz @ w_x.T
        per_point = per_point + feats @ w_f.T
        return rest(per_point[point] - (centres @ w_x.T)[group])


def _first_copies(xyz: torch.Tensor) -> torch.Tensor:
    """For each point of (B, N, 3) clouds, the index of the first point of its cloud with the same coordinates."""
    index = []
    for cloud in xyz.detach().to("cpu", torch.float32).numpy():
        _, first, inverse = np.unique(cloud.view(np.uint32), axis=0, return_index=True, return_inverse=True)
        index.append(first[inverse.reshape(-1)])
    return torch.from_numpy(np.stack(index).astype(np.int64)).to(xyz.device)


class FeaturePropagation(nn.Module):
    """The coarse features blended at the dense points (3-NN inverse-distance weights), concatenated with the
    skip link, then a shared MLP."""

    def __init__(self, in_channels: int, widths: list[int]):
        super().__init__()
        self.mlp = PointMLP(in_channels, widths)

    def forward(self, skip: torch.Tensor, sparse_feats: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """Features (B, N_dense, C') at the dense points, from 3-NN indices and weights (B, N_dense, 3)."""
        return self.mlp(torch.cat([blend(sparse_feats, index, weight), skip], -1))


def fold_batch_norm(model: nn.Module) -> nn.Module:
    """Fold every eval-mode PointMLP's batch norm into its linear layer, in place; returns the model.

    Linear → BN → ReLU becomes Linear (with bias) → ReLU: the same function in eval mode, one pass
    less over every feature map. Only for inference: the folded model cannot train.
    """
    for mlp in (m for m in model.modules() if isinstance(m, PointMLP)):
        layers = list(mlp.layers)
        folded: list[nn.Module] = []
        for linear, norm, relu in zip(layers[0::3], layers[1::3], layers[2::3]):
            scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
            fused = nn.Linear(linear.in_features, linear.out_features, bias=True)
            with torch.no_grad():
                fused.weight.copy_(linear.weight * scale[:, None])
                fused.bias.copy_(norm.bias - norm.running_mean * scale)
            folded += [fused, relu]
        mlp.layers = nn.Sequential(*folded)
    return model


def _head(in_channels: int, widths: list[int], outputs: int, dropout: float = 0.0) -> nn.Sequential:
    """A per-point head: shared MLP, optional dropout, and a linear output layer."""
    mlp = PointMLP(in_channels, widths)
    return nn.Sequential(mlp, nn.Dropout(dropout), nn.Linear(mlp.out_channels, outputs))


class S4GNet(nn.Module):
    """The grasp network of `config`: SA layers down, FP layers back up to every input point, three heads."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        validate_network_config(config)
        self.config = config
        levels = [3] + [mlp[-1] for mlp in config.sa_mlps]
        self.sa = nn.ModuleList(
            SetAbstraction(0 if i == 0 else levels[i], radius, widths)
            for i, (radius, widths) in enumerate(zip(config.sa_radii, config.sa_mlps))
        )
        self.fp = nn.ModuleList()
        coarse = levels[-1]
        for skip, widths in zip(reversed(levels[:-1]), config.fp_mlps):
            self.fp.append(FeaturePropagation(coarse + skip, widths))
            coarse = widths[-1]
        self.score_head = _head(coarse, config.head_mlp, config.n_classes, config.score_dropout)
        self.rotation_head = _head(coarse, config.head_mlp, 6)
        self.translation_head = _head(coarse, config.head_mlp, 3)
        nn.init.zeros_(self.translation_head[-1].weight)
        nn.init.zeros_(self.translation_head[-1].bias)
        self.width_head = _head(coarse, config.head_mlp, 1) if config.width_head else None
        self.anchor = config.translation_anchor * GRIPPER.finger_length

    def forward(self, points: torch.Tensor, neighbourhoods: Neighbourhoods | None = None) -> S4GOutput:
        """Predictions for clouds `points` (B, N, 3), N ≥ sa_centroids[0], centred as the module docstring says;
        their neighbourhoods are searched here unless given."""
        x = self.features(points, neighbourhoods=neighbourhoods)
        return S4GOutput(self.score_head(x).float(), *self.poses_at(x, points), self.width_at(x))

    def width_at(self, features: torch.Tensor) -> torch.Tensor | None:
        """The width head (metres, within the hand's stroke) on chosen points' features (..., C); None without one."""
        if self.width_head is None:
            return None
        return torch.sigmoid(self.width_head(features).float()[..., 0]) * GRIPPER.max_opening

    def features(self, points: torch.Tensor, at: torch.Tensor | None = None,
                 neighbourhoods: Neighbourhoods | None = None) -> torch.Tensor:
        """The backbone's per-point features (B, N, C) that the three heads read, or (B, M, C) at indices `at` (B, M).

        `at` restricts the last feature propagation to those input points: the detector asks only for
        the distinct points of a cloud drawn with replacement, whose copies would get equal features.
        Given `neighbourhoods` (of all points, so without `at`) skip the search.
        """
        self._check_points(points)
        if neighbourhoods is None:
            neighbourhoods = find_neighbourhoods(points, self.config, at)
        elif at is not None:
            raise ValueError("features: give either `at` or precomputed neighbourhoods, not both")
        else:
            check_neighbourhoods(neighbourhoods, points, self.config)
        xyz, feats = [points], [points]
        for layer, sample, ball in zip(self.sa, neighbourhoods.samples, neighbourhoods.balls):
            centres, level_feats = layer(xyz[-1], None if len(xyz) == 1 else feats[-1], sample, ball)
            xyz.append(centres)
            feats.append(level_feats)
        if at is not None:
            feats[0] = gather(points, at)
        x = feats[-1]
        for i, (layer, index, weight) in enumerate(zip(self.fp, neighbourhoods.blend_index, neighbourhoods.blend_weight)):
            x = layer(feats[-2 - i], x, index, weight)
        return x

    def poses_at(self, features: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotation (..., 3, 3) and translation (..., 3) heads on chosen points' features (..., C) only.

        In eval mode every head is per point, so this equals `forward` restricted to those points: the
        detector scores every point and runs the pose heads on the best few hundred. Outputs are
        float32 also under bf16 autocast (s4g_drake.network.precision).
        """
        rotation = rotation_from_6d(self.rotation_head(features).float())
        anchor = points + self.translation_head(features).float()
        return rotation, anchor - self.anchor * rotation[..., :, 0]

    def _check_points(self, points: torch.Tensor) -> None:
        """ValueError unless points is a finite (B, N, 3) tensor of the parameters' dtype with enough points."""
        dtype = next(self.parameters()).dtype
        if not isinstance(points, torch.Tensor) or points.dtype != dtype or points.dim() != 3 or points.shape[-1] != 3:
            got = f"{points.dtype} {tuple(points.shape)}" if isinstance(points, torch.Tensor) else type(points).__name__
            raise ValueError(f"points must be a {dtype} tensor of shape (B, N, 3), got {got}")
        if points.shape[1] < self.config.sa_centroids[0]:
            raise ValueError(f"clouds need at least {self.config.sa_centroids[0]} points, got {points.shape[1]}")
        if not torch.isfinite(points).all():
            raise ValueError("points contain NaN or inf")
