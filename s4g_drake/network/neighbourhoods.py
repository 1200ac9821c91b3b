"""The index structure of one S4GNet pass: FPS centroids, ball members and 3-NN blends of every level.

It depends only on the (centred) cloud and the config's centroid counts, radii and neighbour counts,
not on any weight, so it can be searched away from the training step (in a DataLoader worker:
s4g_drake.network.training_data.WithNeighbourhoods) and handed to `S4GNet.forward`, which then runs the
same arithmetic as when it searches them itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

from s4g_drake.network.config import NetworkConfig
from s4g_drake.network.ops import ball_query, farthest_point_sample, gather, three_nn_weights


class Neighbourhoods(NamedTuple):
    """Per SA level (input first): FPS indices (B, S) into that level's points and ball members (B, S, k);
    per FP layer (coarsest first): 3-NN indices and weights (B, Q, 3) into the coarser level's points."""

    samples: tuple[torch.Tensor, ...]
    balls: tuple[torch.Tensor, ...]
    blend_index: tuple[torch.Tensor, ...]
    blend_weight: tuple[torch.Tensor, ...]

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Neighbourhoods:
        """The same structure with `fn` applied to every tensor (a device move, a batch row)."""
        return Neighbourhoods(*(tuple(fn(t) for t in field) for field in self))


def find_neighbourhoods(points: torch.Tensor, config: NetworkConfig, at: torch.Tensor | None = None) -> Neighbourhoods:
    """The neighbourhoods of clouds `points` (B, N, 3); `at` (B, M) restricts the last blend to those points."""
    xyz, samples, balls = [points], [], []
    for centroids, radius, k in zip(config.sa_centroids, config.sa_radii, config.sa_neighbours):
        sample = farthest_point_sample(xyz[-1], centroids)
        centres = gather(xyz[-1], sample)
        balls.append(ball_query(xyz[-1], centres, radius, k))
        samples.append(sample)
        xyz.append(centres)
    if at is not None:
        xyz[0] = gather(points, at)
    blends = [three_nn_weights(xyz[i + 1], xyz[i]) for i in reversed(range(len(samples)))]
    return Neighbourhoods(tuple(samples), tuple(balls), tuple(i for i, _ in blends), tuple(w for _, w in blends))


def check_neighbourhoods(neighbourhoods: Neighbourhoods, points: torch.Tensor, config: NetworkConfig) -> None:
    """ValueError unless `neighbourhoods` has the shapes `find_neighbourhoods(points, config)` gives."""
    b, n = points.shape[:2]
    levels = [n] + list(config.sa_centroids)
    expected = (
        [(b, s) for s in config.sa_centroids]
        + [(b, s, k) for s, k in zip(config.sa_centroids, config.sa_neighbours)]
        + 2 * [(b, q, 3) for q in reversed(levels[:-1])]
    )
    got = [tuple(t.shape) for field in neighbourhoods for t in field]
    if got != expected:
        raise ValueError(f"neighbourhoods do not fit points (B, N) = ({b}, {n}) under this config: shapes {got}, expected {expected}")
