"""A per-cloud memo of PointNet++'s CloudGeometry (sampling, grouping and 3-NN indices).

The geometry is a function of a cloud's coordinates alone, and training shows every cloud once per
epoch with the same coordinates (geal's datasets do not augment), so recomputing it every step is
work done twice: farthest-point sampling, ball queries and four 3-NN searches took 62 ms of CPU per
batch of three clouds, 12% of the quickstart's one-thread stage-2 step (2026-12-24, AMD EPYC Zen 5).

Clouds are keyed by the sha256 of their coordinates' bytes (and shape, dtype), so a hit is the same
cloud bit for bit. A missing cloud is computed alone, never together with the other clouds of its
batch, so its geometry does not depend on which batch first met it (a resumed run, with an empty
cache, repeats an uninterrupted one). Index tensors are stored as int32, the oldest clouds are
dropped beyond ``max_clouds``.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Callable

import torch
from torch import Tensor

from geal.models.pointnet2 import CloudGeometry


def _stored(t: Tensor) -> Tensor:
    return t.to(torch.int32) if t.dtype == torch.int64 else t.clone()


def _restored(t: Tensor) -> Tensor:
    return t.long() if t.dtype == torch.int32 else t


class GeometryCache:
    """LRU memo of ``compute(points)`` per cloud.

    Args:
        max_clouds: clouds kept (about 230 KB each at 2048 points with the quickstart's sampling).
    """

    def __init__(self, max_clouds: int = 2048):
        if max_clouds < 1:
            raise ValueError(f"max_clouds must be >= 1, got {max_clouds}")
        self.max_clouds = max_clouds
        self._store: "OrderedDict[bytes, CloudGeometry]" = OrderedDict()
        self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._store)

    @staticmethod
    def _key(cloud: Tensor) -> bytes:
        data = cloud.detach().contiguous()
        header = f"{tuple(data.shape)}{data.dtype}".encode()
        return hashlib.sha256(header + data.numpy().tobytes()).digest()

    def get(self, points: Tensor, compute: Callable[[Tensor], CloudGeometry]) -> CloudGeometry:
        """The geometry of clouds points [U, N, 3], from the memo where it holds them.

        Args:
            points: Tensor  # [U, N, 3]; clouds on another device than the CPU are not memoised.
            compute: the geometry of a batch of clouds (PointNet2MSG.geometry).

        Returns:
            CloudGeometry of the U clouds, in order.
        """
        if points.device.type != "cpu" or points.dim() != 3:
            return compute(points)
        parts = []
        for cloud in points:
            key = self._key(cloud)
            stored = self._store.get(key)
            if stored is None:
                self.misses += 1
                stored = compute(cloud[None]).map(_stored)
                self._store[key] = stored
                while len(self._store) > self.max_clouds:
                    self._store.popitem(last=False)
            else:
                self.hits += 1
                self._store.move_to_end(key)
            parts.append(stored)
        return CloudGeometry.cat(parts).map(_restored)
