"""PointNet++ sampling and grouping operators, vectorised over the batch in plain torch.

farthest_point_sample loops over the samples it picks (each pick depends on the previous one) but
is vectorised over batch and points; ball_query and three_nn_interpolate have no Python loops.
They run on whatever device the inputs live on.
"""
from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F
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


def _flat_index(index: Tensor, rows_per_batch: int) -> Tensor:
    """Per-batch indices [B, *S] into rows of a [B * rows_per_batch, C] table."""
    B = index.shape[0]
    offset = torch.arange(B, device=index.device).view(B, *([1] * (index.dim() - 1))) * rows_per_batch
    return index + offset


class _WeightedBagSum(torch.autograd.Function):
    """out[r] = sum_k weight[r, k] * table[index[r, k]], differentiable in the table only.

    The forward is F.embedding_bag's. Its table gradient in aten (``_embedding_bag_dense_backward``)
    is a serial loop: 18 ms of a width-512 GEAL step on 2 threads, 26 ms on one. Here the gradient is
    another embedding_bag forward, which aten runs in parallel and vectorised: the lookups sorted by
    table row (a stable sort, so each row sums its entries in lookup order, the same bits on any
    thread count) make one bag per table row, of the output rows' gradients weighted by the same
    weights.
    """

    @staticmethod
    def forward(ctx, index: Tensor, weight: Tensor, table: Tensor) -> Tensor:
        flat = index.reshape(-1)
        ctx.save_for_backward(flat, weight.reshape(-1))
        ctx.rows, ctx.lookups = table.shape[0], index.shape[1]
        return F.embedding_bag(index, table, mode="sum", per_sample_weights=weight)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: Tensor):
        flat, weight = ctx.saved_tensors
        by_row, order = torch.sort(flat, stable=True)
        counts = torch.bincount(by_row, minlength=ctx.rows)
        starts = torch.cumsum(counts, 0) - counts
        grad_table = F.embedding_bag(torch.div(order, ctx.lookups, rounding_mode="floor"), grad.contiguous(), starts,
                                     mode="sum", per_sample_weights=weight[order].to(grad.dtype))
        return None, None, grad_table


def weighted_bag_sum(index: Tensor, weight: Tensor, table: Tensor) -> Tensor:
    """``F.embedding_bag(index, table, mode="sum", per_sample_weights=weight)`` with a parallel table gradient.

    Args:
        index: LongTensor  # [R, K] rows of table
        weight: Tensor  # [R, K]; constant (a weight that needs a gradient takes F.embedding_bag's path)
        table: Tensor  # [T, C]

    Returns:
        Tensor  # [R, C]
    """
    if weight.requires_grad or index.dim() != 2 or table.dim() != 2:
        return F.embedding_bag(index, table, mode="sum", per_sample_weights=weight)
    return _WeightedBagSum.apply(index, weight, table)


def gather_points(values: Tensor, index: Tensor) -> Tensor:
    """Gather rows of `values` per batch.

    Row lookups through F.embedding on the flattened [B*N, C] table: several times faster on a
    CPU than torch.gather with an index expanded over C (and its backward is an index_add).

    Args:
        values: Tensor  # [B, N, C]
        index: LongTensor  # [B, *S] indices into N

    Returns:
        Tensor  # [B, *S, C]
    """
    B, N, C = values.shape
    return F.embedding(_flat_index(index, N), values.reshape(B * N, C))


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
    # The first K inside indices in index order are the K smallest keys, where points outside the
    # ball get key N (int32 keys halve the memory traffic of the top-k).
    key = torch.where(inside, torch.arange(N, dtype=torch.int32, device=points.device),
                      torch.tensor(N, dtype=torch.int32, device=points.device))
    out = key.topk(K, dim=2, largest=False, sorted=True).values.long() if K < N else \
        key.sort(dim=2).values.long()
    if K > N:  # more slots than points: pad with the sentinel, filled below
        out = torch.cat([out, out.new_full((B, S, K - N), N)], dim=2)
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
    return interpolate_neighbours(idx, weight, source_features)


def interpolate_neighbours(idx: Tensor, weight: Tensor, source_features: Tensor) -> Tensor:
    """The interpolation of `three_nn_interpolate` from neighbours found before (three_nn_weights).

    Args:
        idx: LongTensor  # [B, N, k] indices into S
        weight: Tensor  # [B, N, k]
        source_features: Tensor  # [B, S, C]

    Returns:
        Tensor  # [B, N, C]; differentiable in source_features.
    """
    B, N, k = idx.shape
    S, C = source_features.shape[1], source_features.shape[2]
    # A weighted sum of looked-up rows without materialising [B, N, 3, C] (7x faster fwd+bwd).
    out = weighted_bag_sum(_flat_index(idx, S).reshape(B * N, k), weight.reshape(B * N, k).to(source_features.dtype),
                           source_features.reshape(B * S, C))
    return out.reshape(B, N, C)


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


def interpolation_column_weights(idx: Tensor, weight: Tensor, num_sources: int) -> Tensor:
    """How much each source point counts in the mean over targets of a 3-NN interpolation.

    mean_n interp(f)[n] = sum_s c[s] f[s] with c[s] = (1/N) sum of the weights that target points
    give source s; so the mean of an interpolated level is a [S]-weighted sum of the S source rows
    (GAFM's global average pool without materialising the [N, C] interpolation).

    Args:
        idx: LongTensor  # [B, N, k] from three_nn_weights
        weight: Tensor  # [B, N, k] from three_nn_weights
        num_sources: S.

    Returns:
        Tensor  # [B, S], each row sums to 1.
    """
    B, N, _ = idx.shape
    c = weight.new_zeros(B, num_sources).scatter_add_(1, idx.flatten(1), weight.flatten(1))
    return c / N


def multi_level_interpolate(neighbours: list, level_features: list, level_weights: Tensor,
                            base: Tensor | None = None, base_index: Tensor | None = None) -> Tensor:
    """sum_l level_weights[:, l] * three_nn_interpolate(level l), as one weighted lookup.

    The same sum as interpolating every level to the N targets and mixing them (GAFM's fusion),
    without the L intermediate [B, N, C] tensors, their stack and the weighted sum (each a pass over
    B*N*C floats, forward and backward).

    Args:
        neighbours: L pairs (idx LongTensor [B, N, k_l], weight Tensor [B, N, k_l]) from three_nn_weights.
        level_features: L tensors [B, S_l, C].
        level_weights: Tensor  # [B, L] (differentiable: the gradient reaches it through the scaled table rows).
        base: optional Tensor  # [U, N, C] added to the result, row base_index[b] for sample b (a
            per-cloud term such as GEAL's point projection, looked up in the same pass rather than
            gathered to [B, N, C] and added).
        base_index: LongTensor  # [B] with base: which row of base each sample adds.

    Returns:
        Tensor  # [B, N, C]
    """
    if len(neighbours) != len(level_features) or level_weights.shape[-1] != len(level_features):
        raise ValueError(f"multi_level_interpolate: {len(neighbours)} neighbour sets, {len(level_features)} "
                         f"feature levels and {level_weights.shape[-1]} level weights must agree")
    B, N = neighbours[0][0].shape[:2]
    C = level_features[0].shape[-1]
    # Each level's weight scales its (few) rows of the table, not the B*N*k lookup weights: the
    # lookup weights then need no gradient, and autograd skips embedding_bag's per-sample-weight
    # backward (a dot product per looked-up row, B*N*k of them; 13 ms of a 735 ms width-512 step).
    # The level weights' gradient comes from the [B, S_l, C] scaling instead.
    table = torch.cat([features * level_weights[:, level, None, None]
                       for level, features in enumerate(level_features)], dim=1)  # [B, S_total, C]
    S_total = table.shape[1]
    indices, weights, offset = [], [], 0
    for (idx, weight), features in zip(neighbours, level_features):
        indices.append(idx + offset)
        weights.append(weight.to(table.dtype))
        offset += features.shape[1]
    index = _flat_index(torch.cat(indices, dim=2), S_total).reshape(B * N, -1)
    weights = torch.cat(weights, dim=2).reshape(B * N, -1)
    table = table.reshape(B * S_total, C)
    if base is not None:
        if base_index is None or base.dim() != 3 or base.shape[1:] != (N, C) or base_index.shape != (B,):
            raise ValueError(f"multi_level_interpolate: base must be [U, {N}, {C}] with base_index [{B}]")
        rows = B * S_total + base_index[:, None] * N + torch.arange(N, device=index.device)  # [B, N]
        index = torch.cat([index, rows.reshape(B * N, 1)], dim=1)
        weights = torch.cat([weights, weights.new_ones(B * N, 1)], dim=1)
        table = torch.cat([table, base.reshape(-1, C).to(table.dtype)])
    out = weighted_bag_sum(index, weights, table)
    return out.reshape(B, N, C)
