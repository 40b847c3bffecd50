"""PointNet++ sampling and grouping operators, vectorised over the batch in plain torch.

farthest_point_sample loops over the samples it picks (each pick depends on the previous one) but
is vectorised over batch and points; ball_query and three_nn_interpolate have no Python loops.
They run on whatever device the inputs live on.
"""
from __future__ import annotations

import contextlib

import torch
from torch import Tensor


@contextlib.contextmanager
def _single_thread():
    """Run tiny per-iteration ops on one thread.

    FPS issues thousands of ops on ~16k elements; splitting each over an OpenMP team costs more in
    barriers than it gains, and on a loaded machine a descheduled team member stalls every op
    (measured 7x slower with 2 threads under load, equal when idle).
    """
    previous = torch.get_num_threads()
    if previous > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if previous > 1:
            torch.set_num_threads(previous)


def _check_points(name: str, points: Tensor) -> None:
    if not isinstance(points, Tensor) or points.dim() != 3 or points.shape[-1] != 3:
        shape = tuple(points.shape) if isinstance(points, Tensor) else type(points).__name__
        raise ValueError(f"{name} must be a tensor [B, N, 3], got {shape}")


@torch.no_grad()
def farthest_point_sample(points: Tensor, num_samples: int) -> Tensor:
    """Iterative farthest-point sampling, starting from point 0 of every cloud.

    Args:
        points: Tensor  # [B, N, 3]
        num_samples: S, number of indices to pick (1 <= S <= N).

    Returns:
        LongTensor  # [B, S] indices into N; pick i is the point farthest from picks 0..i-1.
    """
    _check_points("points", points)
    B, N, _ = points.shape
    if not 1 <= num_samples <= N:
        raise ValueError(f"num_samples must be in [1, N={N}], got {num_samples}")
    # Coordinate-major layout [B, 3, N]: the per-iteration distance is three contiguous
    # row operations instead of a reduction over a size-3 innermost dim (about 3x faster).
    pts = points.detach().float().transpose(1, 2).contiguous()
    picks = torch.zeros(B, num_samples, dtype=torch.long, device=points.device)
    min_dist = torch.full((B, N), float("inf"), device=points.device)
    current = torch.zeros(B, 1, dtype=torch.long, device=points.device)
    with _single_thread():
        for i in range(num_samples):
            picks[:, i:i + 1] = current
            centre = torch.gather(pts, 2, current.unsqueeze(1).expand(B, 3, 1))  # [B, 3, 1]
            dist = (pts - centre).square_().sum(1)  # [B, N]
            torch.minimum(min_dist, dist, out=min_dist)
            current = min_dist.argmax(dim=1, keepdim=True)
    return picks


def gather_points(values: Tensor, index: Tensor) -> Tensor:
    """Gather rows of `values` per batch.

    Args:
        values: Tensor  # [B, N, C]
        index: LongTensor  # [B, *S] indices into N

    Returns:
        Tensor  # [B, *S, C]
    """
    B, N, C = values.shape
    flat = index.reshape(B, -1)
    out = torch.gather(values, 1, flat.unsqueeze(-1).expand(-1, -1, C))
    return out.reshape(*index.shape, C)


def square_distance(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise squared distances.

    Args:
        a: Tensor  # [B, S, 3]
        b: Tensor  # [B, N, 3]

    Returns:
        Tensor  # [B, S, N], clamped at 0 (the expanded form can go slightly negative).
    """
    d = (a * a).sum(-1, keepdim=True) - 2.0 * a @ b.transpose(1, 2) + (b * b).sum(-1).unsqueeze(1)
    return d.clamp_min_(0.0)


@torch.no_grad()
def ball_query(points: Tensor, centroids: Tensor, radius: float, num_neighbours: int) -> Tensor:
    """Indices of the first `num_neighbours` points (in index order) within `radius` of each centroid.

    Same semantics as PointNet++'s CUDA op: slots left over when fewer points lie inside the ball
    are filled with the first point found. A centroid that is itself one of `points` always finds
    at least itself; a ball with no point at all returns index 0 everywhere.

    Args:
        points: Tensor  # [B, N, 3]
        centroids: Tensor  # [B, S, 3]
        radius: ball radius (> 0).
        num_neighbours: K, slots per ball.

    Returns:
        LongTensor  # [B, S, K]
    """
    _check_points("points", points)
    _check_points("centroids", centroids)
    if radius <= 0 or num_neighbours < 1:
        raise ValueError(f"radius must be > 0 and num_neighbours >= 1, got {radius}, {num_neighbours}")
    B, N, _ = points.shape
    S = centroids.shape[1]
    K = num_neighbours
    inside = square_distance(centroids.float(), points.float()) <= radius * radius  # [B, S, N]
    # The rank of each inside point among the inside points of its ball, in index order.
    rank = inside.cumsum(dim=2, dtype=torch.int32) - 1
    keep = inside & (rank < K)
    # Scatter kept indices into their rank slot; everything else goes to a dump slot K.
    slot = torch.where(keep, rank, torch.full_like(rank, K)).long()
    out = torch.full((B, S, K + 1), N, dtype=torch.long, device=points.device)
    src = torch.arange(N, device=points.device).expand(B, S, N)
    out.scatter_(2, slot, src)
    out = out[..., :K]
    first = out[..., :1]
    first = torch.where(first == N, torch.zeros_like(first), first)
    return torch.where(out == N, first.expand_as(out), out)


def three_nn_interpolate(target_xyz: Tensor, source_xyz: Tensor, source_features: Tensor,
                         eps: float = 1e-8) -> Tensor:
    """Inverse-distance interpolation from the 3 nearest source points (PointNet++ feature propagation).

    Args:
        target_xyz: Tensor  # [B, N, 3] where features are wanted
        source_xyz: Tensor  # [B, S, 3] where features are known
        source_features: Tensor  # [B, S, C]
        eps: added to distances so coincident points get a finite weight.

    Returns:
        Tensor  # [B, N, C]; differentiable in source_features. With S == 1 the single feature is
        copied; with S == 2 the two nearest are used.
    """
    idx, weight = three_nn_weights(target_xyz, source_xyz, eps)
    gathered = gather_points(source_features, idx)  # [B, N, k, C]
    return (gathered * weight.unsqueeze(-1).to(gathered.dtype)).sum(dim=2)


@torch.no_grad()
def three_nn_weights(target_xyz: Tensor, source_xyz: Tensor, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """Indices and normalised inverse-distance weights of the (up to) 3 nearest source points.

    Args:
        target_xyz: Tensor  # [B, N, 3]
        source_xyz: Tensor  # [B, S, 3]

    Returns:
        (LongTensor [B, N, k], Tensor [B, N, k]) with k = min(3, S); weights sum to 1 over k.
    """
    _check_points("target_xyz", target_xyz)
    _check_points("source_xyz", source_xyz)
    k = min(3, source_xyz.shape[1])
    d2 = square_distance(target_xyz.float(), source_xyz.float())  # [B, N, S]
    idx = d2.topk(k, dim=2, largest=False).indices
    # Recompute the k chosen distances exactly from coordinates: the expanded |a|^2-2ab+|b|^2 form
    # loses ~1e-7 absolute, which would give a coincident point a weight well below 1.
    diff = target_xyz.float().unsqueeze(2) - gather_points(source_xyz.float(), idx)  # [B, N, k, 3]
    inv = 1.0 / (diff.square().sum(-1).sqrt() + eps)
    return idx, inv / inv.sum(dim=2, keepdim=True)
