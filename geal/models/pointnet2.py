"""PointNet++ MSG backbone (SPEC §4): three multi-scale set-abstraction levels, then feature
propagation back to every input point.

Shared MLPs run channel-last (Linear + BatchNorm1d over flattened rows), which on a CPU is faster
than the usual 1x1 Conv2d over [B, C, S, K] because the matmul needs no transposes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor, nn

from geal.models.config import GEALConfig
from geal.models.linear import Linear, linear
from geal.models.point_ops import (ball_query, farthest_point_sample, gather_points,
                                   interpolate_neighbours, three_nn_weights)


def _map(tree, fn: Callable):
    return fn(tree) if isinstance(tree, Tensor) else tuple(_map(t, fn) for t in tree)


def _zip(trees: list, fn: Callable):
    first = trees[0]
    if isinstance(first, Tensor):
        return fn(trees)
    return tuple(_zip([t[i] for t in trees], fn) for i in range(len(first)))


@dataclass(frozen=True)
class CloudGeometry:
    """Everything PointNet++ derives from a batch of clouds' coordinates alone: the sampled
    centroids, their ball-query groups and the 3-NN neighbours of feature propagation. None of it
    depends on what the network learns, so a cloud seen again (every epoch) may reuse it
    (geal.models.geometry_cache).

    Attributes:
        xyz: 4 tensors [U, S_l, 3]: the input points (l = 0), then the SA1..SA3 centroids.
        groups: per SA level, per radius: LongTensor [U, S_l, K] ball-query indices into level l - 1.
        fp_neighbours: for FP3, FP2, FP1: (idx LongTensor [U, S_fine, k], weight [U, S_fine, k]) of
            three_nn_weights(fine, coarse).
        level_neighbours: per SA level: the 3-NN of every input point among its centroids (GEAL's
            multi-level fusion; level 1's is FP1's).
    """

    xyz: tuple
    groups: tuple
    fp_neighbours: tuple
    level_neighbours: tuple

    def _fields(self) -> tuple:
        return (self.xyz, self.groups, self.fp_neighbours, self.level_neighbours)

    def map(self, fn: Callable[[Tensor], Tensor]) -> "CloudGeometry":
        """The same geometry with `fn` applied to every tensor."""
        return CloudGeometry(*_map(self._fields(), fn))

    @staticmethod
    def cat(parts: Sequence["CloudGeometry"]) -> "CloudGeometry":
        """Geometries of several batches of clouds as one batch (concatenated along the first dim)."""
        return CloudGeometry(*_zip([p._fields() for p in parts], lambda ts: torch.cat(ts, dim=0)))


class SharedMLP(nn.Module):
    """Linear -> BatchNorm -> ReLU layers applied to the last dim of a tensor of any rank."""

    def __init__(self, in_dim: int, widths: Sequence[int]):
        super().__init__()
        layers: list[nn.Module] = []
        for width in widths:
            layers += [Linear(in_dim, width, bias=False), nn.BatchNorm1d(width), nn.ReLU(inplace=True)]
            in_dim = width
        self.layers = nn.Sequential(*layers)
        self.out_dim = in_dim

    def forward(self, x: Tensor) -> Tensor:  # [..., C_in] -> [..., C_out]
        shape = x.shape[:-1]
        return self.layers(x.reshape(-1, x.shape[-1])).reshape(*shape, self.out_dim)

    def forward_after_first(self, x: Tensor) -> Tensor:
        """Run every layer but the first Linear (its output is given): [..., W_0] -> [..., C_out]."""
        shape = x.shape[:-1]
        return self.layers[1:](x.reshape(-1, x.shape[-1])).reshape(*shape, self.out_dim)


class SetAbstractionMSG(nn.Module):
    """FPS centroids, then per radius: ball query, relative coordinates + features, MLP, max-pool."""

    def __init__(self, npoint: int, radii: Sequence[float], nsample: Sequence[int], in_dim: int,
                 mlps: Sequence[Sequence[int]]):
        super().__init__()
        self.npoint, self.radii, self.nsample = npoint, tuple(radii), tuple(nsample)
        self.mlps = nn.ModuleList(SharedMLP(in_dim + 3, widths) for widths in mlps)
        self.out_dim = sum(m.out_dim for m in self.mlps)

    @torch.no_grad()
    def sample(self, xyz: Tensor) -> tuple[Tensor, tuple]:
        """The centroids (farthest-point sampling) and, per radius, their ball-query groups.

        Args:
            xyz: Tensor  # [B, N, 3]

        Returns:
            (new_xyz [B, S, 3], tuple of LongTensor [B, S, K] per radius)
        """
        new_xyz = gather_points(xyz, farthest_point_sample(xyz, self.npoint))
        return new_xyz, tuple(ball_query(xyz, new_xyz, r, k) for r, k in zip(self.radii, self.nsample))

    def forward(self, xyz: Tensor, features: Tensor | None, new_xyz: Tensor | None = None,
                groups: Sequence[Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """
        Args:
            xyz: Tensor  # [B, N, 3]
            features: Tensor | None  # [B, N, C]
            new_xyz, groups: the output of `sample(xyz)`, or None to compute it.

        Returns:
            (new_xyz [B, S, 3], new_features [B, S, out_dim])
        """
        if new_xyz is None or groups is None:
            new_xyz, groups = self.sample(xyz)
        pooled = []
        for idx, mlp in zip(groups, self.mlps):  # idx [B, S, K] per radius
            # The first layer is linear in [x_j - c, f_j], so it is applied once per point and
            # once per centroid, then gathered: W [x_j - c, f_j] = (Wx x_j + Wf f_j) - Wx c.
            # Same result as grouping first, at a fraction of the cost (N rows, not S*K rows).
            first: Linear = mlp.layers[0]
            w_xyz, w_feat = first.weight[:, :3], first.weight[:, 3:]
            per_point = xyz @ w_xyz.t()
            if features is not None:
                per_point = per_point + linear(features, w_feat)
            grouped = gather_points(per_point, idx) - (new_xyz @ w_xyz.t()).unsqueeze(2)
            pooled.append(mlp.forward_after_first(grouped).amax(dim=2))
        return new_xyz, torch.cat(pooled, dim=-1)


class FeaturePropagation(nn.Module):
    """3-NN inverse-distance interpolation from a coarse level, concat skip features, MLP."""

    def __init__(self, in_dim: int, widths: Sequence[int]):
        super().__init__()
        self.mlp = SharedMLP(in_dim, widths)
        self.out_dim = self.mlp.out_dim

    def forward(self, xyz_fine: Tensor, xyz_coarse: Tensor, feat_fine: Tensor | None,
                feat_coarse: Tensor, neighbours: tuple | None = None) -> Tensor:
        """neighbours: three_nn_weights(xyz_fine, xyz_coarse) if known, else None to compute them."""
        # The first layer is linear in [interp(f_coarse), f_fine], and the interpolation is a
        # weighted sum of coarse rows: W_c interp(f_coarse) = interp(W_c f_coarse). So the coarse
        # part is projected at the S coarse points and interpolated afterwards (S rows, not N; the
        # [N, C_coarse + C_fine] concatenation is never built). Same result up to float rounding.
        first = self.mlp.layers[0]
        C = feat_coarse.shape[-1]
        idx, weight = neighbours if neighbours is not None else three_nn_weights(xyz_fine, xyz_coarse)
        hidden = interpolate_neighbours(idx, weight, linear(feat_coarse, first.weight[:, :C]))
        if feat_fine is not None:
            hidden = hidden + linear(feat_fine, first.weight[:, C:])
        return self.mlp.forward_after_first(hidden)


class PointNet2MSG(nn.Module):
    """PointNet++ MSG encoder-decoder returning per-point features and the multi-scale levels.

    Forward returns a dict:
        "point_features": Tensor [B, N, out_dim] (out_dim = fp1_mlp[-1], 512 by default),
        "levels": list of (xyz [B, S_l, 3], features [B, S_l, C_l]) for SA1, SA2, SA3
            (fine to coarse: 512/128/64 centroids with 320/512/512 channels by default).
    """

    def __init__(self, config: GEALConfig):
        super().__init__()
        c = config
        self.sa1 = SetAbstractionMSG(c.sa1_npoint, c.sa1_radii, c.sa1_nsample, 0, c.sa1_mlps)
        self.sa2 = SetAbstractionMSG(c.sa2_npoint, c.sa2_radii, c.sa2_nsample, self.sa1.out_dim, c.sa2_mlps)
        self.sa3 = SetAbstractionMSG(c.sa3_npoint, c.sa3_radii, c.sa3_nsample, self.sa2.out_dim, c.sa3_mlps)
        self.fp3 = FeaturePropagation(self.sa3.out_dim + self.sa2.out_dim, c.fp3_mlp)
        self.fp2 = FeaturePropagation(self.fp3.out_dim + self.sa1.out_dim, c.fp2_mlp)
        self.fp1 = FeaturePropagation(self.fp2.out_dim + 3, c.fp1_mlp)
        self.level_dims = (self.sa1.out_dim, self.sa2.out_dim, self.sa3.out_dim)
        self.out_dim = self.fp1.out_dim

    def _check(self, xyz: Tensor) -> None:
        if xyz.dim() != 3 or xyz.shape[-1] != 3:
            raise ValueError(f"points must be [B, N, 3], got {tuple(xyz.shape)}")
        if xyz.shape[1] < self.sa1.npoint:
            raise ValueError(f"points has N={xyz.shape[1]} points; this model needs at least "
                             f"sa1_npoint={self.sa1.npoint}")

    @torch.no_grad()
    def geometry(self, xyz: Tensor) -> CloudGeometry:
        """The CloudGeometry of clouds xyz [B, N, 3] (N >= sa1_npoint, finite)."""
        self._check(xyz)
        levels, groups = [xyz], []
        for sa in (self.sa1, self.sa2, self.sa3):
            centres, grouped = sa.sample(levels[-1])
            levels.append(centres)
            groups.append(grouped)
        x0, x1, x2, x3 = levels
        fp = (three_nn_weights(x2, x3), three_nn_weights(x1, x2), three_nn_weights(x0, x1))
        return CloudGeometry(tuple(levels), tuple(groups), fp,
                             (fp[2], three_nn_weights(x0, x2), three_nn_weights(x0, x3)))

    def forward(self, xyz: Tensor, geometry: CloudGeometry | None = None) -> dict:
        """
        Args:
            xyz: Tensor  # [B, N, 3], N >= sa1_npoint, finite.
            geometry: `self.geometry(xyz)` if known (a cache), else None to compute it.

        Returns:
            the dict of the class docstring, plus "geometry" (the CloudGeometry used).
        """
        self._check(xyz)
        g = geometry if geometry is not None else self.geometry(xyz)
        if g.xyz[0].shape != xyz.shape:
            raise ValueError(f"geometry is of clouds {tuple(g.xyz[0].shape)}, not of points {tuple(xyz.shape)}")
        _, x1, x2, x3 = g.xyz
        xyz1, f1 = self.sa1(xyz, None, x1, g.groups[0])
        xyz2, f2 = self.sa2(xyz1, f1, x2, g.groups[1])
        xyz3, f3 = self.sa3(xyz2, f2, x3, g.groups[2])
        u2 = self.fp3(xyz2, xyz3, f2, f3, g.fp_neighbours[0])
        u1 = self.fp2(xyz1, xyz2, f1, u2, g.fp_neighbours[1])
        u0 = self.fp1(xyz, xyz1, xyz, u1, g.fp_neighbours[2])
        return {"point_features": u0, "levels": [(xyz1, f1), (xyz2, f2), (xyz3, f3)], "geometry": g}
