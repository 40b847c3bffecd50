"""A per-cloud memo of PointNet++'s CloudGeometry (sampling, grouping and 3-NN indices).

The geometry is a function of a cloud's coordinates alone, and training shows every cloud once per
epoch with the same coordinates (geal's datasets do not augment), so recomputing it every step is
work done twice: farthest-point sampling, ball queries and four 3-NN searches took 62 ms of CPU per
batch of three clouds, 12% of the quickstart's one-thread stage-2 step (2026-12-24, AMD EPYC Zen 5).

Clouds are keyed by the sha256 of their coordinates' bytes (and shape, dtype), so a hit is the same
cloud bit for bit. The missing clouds of a batch are computed together: every operation of the
geometry works on each cloud on its own, so a cloud's geometry does not depend on the batch that
first met it, and a resumed run, with an empty memo, repeats an uninterrupted one
(tests/geal/test_models_geometry_cache.py checks batched against one-by-one, bit for bit). Index
tensors are stored as int32; the least recently used clouds are dropped beyond ``max_clouds``.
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
        keys = [self._key(cloud) for cloud in points]
        found = {key: self._store[key] for key in keys if key in self._store}
        missing = [i for i, key in enumerate(keys) if key not in found and keys.index(key) == i]
        if missing:
            computed = compute(points[missing])
            for j, i in enumerate(missing):
                found[keys[i]] = computed.map(lambda t, j=j: _stored(t[j:j + 1]))
        self.misses += len(missing)
        self.hits += len(keys) - len(missing)
        for key in keys:  # most recently used last
            self._store[key] = found[key]
            self._store.move_to_end(key)
        while len(self._store) > self.max_clouds:
            self._store.popitem(last=False)
        return CloudGeometry.cat([found[key] for key in keys]).map(_restored)
