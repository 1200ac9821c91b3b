"""PointNet++ point operations in plain torch: farthest point sampling, ball query, 3-NN interpolation.

FPS runs on the host with fpsample for every device. The neighbour searches
have two back ends with the same result: scipy k-d trees for CPU tensors, a
dense distance matrix being far too slow there (25600 × 5120 pairs), and
chunked dense torch on any other device, bounded to about CHUNK_ELEMENTS
distances at a time. Indices carry no gradient; features gathered with them do.

Layout: points (B, N, 3) and features (B, N, C), channels last.
"""

from __future__ import annotations

import fpsample
import numpy as np
import torch
from scipy.spatial import cKDTree

CHUNK_ELEMENTS = 1 << 24
INTERPOLATION_EPS = 1e-10
_SMALL_CLOUD = 256


def _flat_index(index: torch.Tensor, n: int) -> torch.Tensor:
    """Per-cloud indices (B, *S) into clouds of n points → indices into the (B·n) stacked points."""
    offset = torch.arange(index.shape[0], device=index.device).view(-1, *([1] * (index.dim() - 1))) * n
    return (index + offset).reshape(-1)


def gather(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, N, C) picked at index (B, *S) → (B, *S, C), differentiable in `values`."""
    b, n, c = values.shape
    return values.reshape(b * n, c).index_select(0, _flat_index(index, n)).view(*index.shape, c)


def _check_xyz(name: str, xyz: torch.Tensor, batch: int | None = None) -> None:
    """ValueError unless xyz is a floating (B, N, 3) tensor with B = `batch` when given."""
    if not isinstance(xyz, torch.Tensor) or not xyz.is_floating_point() or xyz.dim() != 3 or xyz.shape[-1] != 3:
        got = tuple(xyz.shape) if isinstance(xyz, torch.Tensor) else type(xyz).__name__
        raise ValueError(f"{name} must be a floating tensor of shape (B, N, 3), got {got}")
    if batch is not None and xyz.shape[0] != batch:
        raise ValueError(f"{name} has batch size {xyz.shape[0]}, expected {batch}")


def _on_cpu(xyz: torch.Tensor) -> bool:
    """Whether the k-d tree back end serves this tensor (it lives in host memory)."""
    return xyz.device.type == "cpu"


def _distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances (P, R) between (P, 3) and (R, 3) points, computed directly: the matrix-product
    shortcut loses about 0.2 mm near zero in float32, enough to move ball boundaries and 3-NN weights."""
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")


def _chunk(rows: int, columns: int) -> int:
    """How many rows of a rows × columns distance block fit in CHUNK_ELEMENTS (at least one)."""
    return max(1, min(rows, CHUNK_ELEMENTS // max(columns, 1)))


def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Indices (B, n) of n points of each cloud picked by farthest point sampling, in FPS order, on xyz's device.

    Always fpsample on the host, whatever the device: its QuickFPS takes about
    11 ms for 25600 → 5120 points, where a torch loop needs n sequential
    steps of several kernels each, and one back end gives the same centroids
    on every device. Deterministic for a given cloud; vanilla FPS from index 0
    below _SMALL_CLOUD points, otherwise QuickFPS, whose k-d tree fixes the
    start (fpsample 1.0 does not honour `start_idx` there).
    """
    _check_xyz("xyz", xyz)
    if not 1 <= n <= xyz.shape[1]:
        raise ValueError(f"cannot sample {n} points from clouds of {xyz.shape[1]}")
    clouds = xyz.detach().to("cpu", torch.float32).numpy()
    height = 3 if xyz.shape[1] < 4096 else 5
    picks = [
        fpsample.fps_sampling(c, n, start_idx=0)
        if len(c) < _SMALL_CLOUD
        else fpsample.bucket_fps_kdline_sampling(c, n, height, start_idx=0)
        for c in clouds
    ]
    return torch.from_numpy(np.stack(picks).astype(np.int64)).to(xyz.device)


def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """Indices (B, S, k) of up to k points of xyz (B, N, 3) within `radius` of each centre (B, S, 3).

    As in PointNet++: the first k such points in index order (spread out when
    xyz is itself in FPS order), the rest of the row padded with the first
    one. A centre with no point in its ball gets its nearest point throughout.
    """
    _check_xyz("xyz", xyz)
    _check_xyz("centres", centres, xyz.shape[0])
    if radius <= 0 or k < 1:
        raise ValueError(f"ball query needs radius > 0 and k >= 1, got radius={radius}, k={k}")
    query = _ball_query_kdtree if _on_cpu(xyz) else _ball_query_dense
    return torch.stack([query(x.detach(), c.detach(), radius, k) for x, c in zip(xyz, centres)])


def _first_k(row: np.ndarray, col: np.ndarray, rows: int, columns: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """From (row, col) pairs: the k smallest cols of each row, padded by the row's first; rows with none flagged."""
    key = np.sort(row.astype(np.int64) * columns + col)
    row, col = np.divmod(key, columns)
    start = np.searchsorted(row, np.arange(rows))
    rank = np.arange(len(row)) - start[row]
    keep = rank < k
    out = np.full((rows, k), -1, dtype=np.int64)
    out[row[keep], rank[keep]] = col[keep]
    return np.where(out < 0, out[:, :1], out), out[:, 0] < 0


def _ball_query_kdtree(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """One cloud's ball query from k-d tree pairs within the radius, in chunks of centres."""
    points = xyz.to(torch.float64).numpy()
    tree = cKDTree(points)
    pieces = -(-len(centres) // _chunk(len(centres), len(points)))
    blocks = []
    for block in np.array_split(centres.to(torch.float64).numpy(), pieces):
        pairs = cKDTree(block).sparse_distance_matrix(tree, radius, output_type="ndarray")
        out, empty = _first_k(pairs["i"], pairs["j"], len(block), len(points), k)
        if empty.any():
            out[empty] = tree.query(block[empty])[1][:, None]
        blocks.append(out)
    return torch.from_numpy(np.concatenate(blocks))


def _ball_query_dense(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """One cloud's ball query from chunked dense distances: the k smallest in-ball indices by top-k."""
    n = xyz.shape[0]
    k_found = min(k, n)
    index = torch.arange(n, device=xyz.device)
    blocks = []
    for block in centres.split(_chunk(len(centres), n)):
        distance = _distances(block, xyz)
        key = torch.where(distance <= radius, index, n)
        found = torch.topk(key, k_found, largest=False, sorted=True).values
        first = torch.where(found[:, 0] < n, found[:, 0], distance.argmin(-1))
        found = torch.where(found < n, found, first[:, None])
        blocks.append(torch.cat([found, first[:, None].expand(-1, k - k_found)], 1))
    return torch.cat(blocks)


def three_nn(known_xyz: torch.Tensor, query_xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Squared distances and indices (B, Q, 3) of each query point's 3 nearest known points, nearest first."""
    _check_xyz("known_xyz", known_xyz)
    _check_xyz("query_xyz", query_xyz, known_xyz.shape[0])
    if known_xyz.shape[1] < 3:
        raise ValueError(f"3-NN needs at least 3 known points, got {known_xyz.shape[1]}")
    search = _three_nn_kdtree if _on_cpu(known_xyz) else _three_nn_dense
    found = [search(known.detach(), query.detach()) for known, query in zip(known_xyz, query_xyz)]
    return torch.stack([d for d, _ in found]).to(query_xyz.dtype), torch.stack([i for _, i in found])


def _three_nn_kdtree(known: torch.Tensor, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One cloud's 3-NN by a k-d tree query on torch's thread count."""
    distance, index = cKDTree(known.to(torch.float64).numpy()).query(
        query.to(torch.float64).numpy(), k=3, workers=torch.get_num_threads()
    )
    return torch.from_numpy(distance**2), torch.from_numpy(index.astype(np.int64))


def _three_nn_dense(known: torch.Tensor, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One cloud's 3-NN by top-k over chunked dense distances."""
    found = [
        torch.topk(_distances(block, known).square(), 3, largest=False, sorted=True)
        for block in query.split(_chunk(len(query), len(known)))
    ]
    return torch.cat([f.values for f in found]), torch.cat([f.indices for f in found])


def three_nn_weights(known_xyz: torch.Tensor, query_xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices and weights (B, Q, 3) of each query point's 3 nearest known points: inverse squared distances,
    normalised to sum to 1 (PointNet++'s eq. 2 with p = 2), exact at a query point that coincides with a known one."""
    d2, index = three_nn(known_xyz, query_xyz)
    weight = 1.0 / (d2 + INTERPOLATION_EPS)
    return index, weight / weight.sum(-1, keepdim=True)


def blend(known_feats: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Features (B, Q, C) blended from known_feats (B, N, C) at 3-NN indices and weights (B, Q, 3).

    PointNet++'s feature propagation with `three_nn_weights`. The weights form a sparse (B·Q) × (B·N)
    matrix with 3 entries a row, so the blend is one sparse product, differentiable in known_feats,
    and never stores the (B, Q, 3, C) gathered features.
    """
    if known_feats.dim() != 3 or index.shape != weight.shape or index.shape[::2] != (known_feats.shape[0], 3):
        raise ValueError(f"blend needs features (B, N, C) and indices and weights (B, Q, 3), got {tuple(known_feats.shape)}, "
                         f"{tuple(index.shape)} and {tuple(weight.shape)}")
    (b, n, c), q = known_feats.shape, index.shape[1]
    rows = torch.arange(b * q, device=index.device).repeat_interleave(3)
    matrix = torch.sparse_coo_tensor(
        torch.stack([rows, _flat_index(index, n)]), weight.to(known_feats.dtype).reshape(-1), (b * q, b * n),
        check_invariants=False,
    )
    return torch.sparse.mm(matrix, known_feats.reshape(b * n, c)).view(b, q, c)
