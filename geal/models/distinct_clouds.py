"""The distinct point clouds of a batch, so that question-free work runs once per cloud.

A batch grouped by object (geal.config.StageConfig.group_by_object) asks several questions about
each cloud. Everything that does not read the question (PointNet++, the per-point projection, the
3-NN neighbours, CAM's splatting and its 2D targets) then runs on the distinct clouds only and is
gathered back per sample where a per-sample tensor is needed.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class DistinctClouds:
    """Attributes:
        points: Tensor  # [U, N, 3] the distinct clouds, in order of first appearance in the batch
        inverse: LongTensor  # [B] which distinct cloud each sample holds
        first: LongTensor  # [U] the first sample holding each distinct cloud
    """

    points: Tensor
    inverse: Tensor
    first: Tensor

    @property
    def all_distinct(self) -> bool:
        return self.points.shape[0] == self.inverse.shape[0]

    def per_sample(self, values: Tensor) -> Tensor:
        """values [U, ...] -> [B, ...] (the tensor itself when every cloud is distinct).

        index_select, not ``values[self.inverse]``: the backward of advanced indexing is an
        accumulating index_put, which ATen runs on CPU (float32, 32768+ elements, 2+ threads) with
        atomic adds from every thread; where one cloud's gradients come from samples on both threads
        their order follows the scheduler, and one training run no longer repeats another (stage 2
        drifted in the last bits at random steps when a core was busy). index_select's backward,
        index_add, sums each cloud's samples in batch order on any number of threads.
        """
        return values if self.all_distinct else values.index_select(0, self.inverse)

    @classmethod
    def of(cls, points: Tensor) -> "DistinctClouds":
        """The distinct clouds of points [B, N, 3] (compared bit for bit)."""
        B = points.shape[0]
        arange = torch.arange(B, device=points.device)
        _, inverse = torch.unique(points.flatten(1), dim=0, return_inverse=True)
        U = int(inverse.max()) + 1 if B else 0
        if U == B:  # the common ungrouped case: keep the batch as it is, no copy, no reordering
            return cls(points, arange, arange)
        first = torch.full((U,), B, dtype=torch.long, device=points.device)
        first.scatter_reduce_(0, inverse, arange, reduce="amin")
        order = first.argsort()  # number the clouds by first appearance
        rank = torch.empty_like(order)
        rank[order] = torch.arange(U, device=points.device)
        first = first[order]
        return cls(points[first], rank[inverse], first)
