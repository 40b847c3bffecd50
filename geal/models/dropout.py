"""Dropout with masks drawn from random integers rather than ``torch.bernoulli_``.

On the CPU, ``F.dropout``'s ``bernoulli_`` took 3.1-3.5 ms for 8 x 128 x 512 floats on one thread of
the AMD EPYC of 2026-12-24, 6-9 ns per element, and the width-512 quickstart step draws 30 masks (5% of
the step). ``torch.Tensor.random_`` on int32 draws the same count in 1.16 ms; an element is kept when
its draw, uniform on [0, 2^31), is below round((1 - p) 2^31), so it is kept with probability 1 - p up
to 2^-32. Kept elements are scaled by 1 / (1 - p), as ``F.dropout`` does, so the expectation is the
input's. The masks differ from F.dropout's for the same seed (another stream of draws), and they are
as reproducible: the draws come from torch's generator, serially, whatever the thread count.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

_LEVELS = 2 ** 31  # int32 random_() draws uniformly from [0, 2^31)


def dropout(x: Tensor, p: float, training: bool = True) -> Tensor:
    """``F.dropout(x, p, training)`` with integer-drawn masks (module docstring).

    Args:
        x: Tensor  # any shape, floating point
        p: probability of zeroing an element, in [0, 1].
        training: apply dropout (False returns x itself).

    Returns:
        Tensor  # x's shape: x * mask / (1 - p), mask 1 with probability 1 - p and 0 otherwise.
    """
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"dropout probability p must be in [0, 1], got {p}")
    if not training or p == 0.0:
        return x
    if p == 1.0:
        return x * 0.0
    threshold = round((1.0 - p) * _LEVELS)
    keep = torch.empty(x.shape, dtype=torch.int32, device=x.device).random_() < threshold
    return x * keep.to(x.dtype).mul_(1.0 / (1.0 - p))


class Dropout(nn.Dropout):
    """nn.Dropout computed by `dropout` (``inplace`` is not supported)."""

    def __init__(self, p: float = 0.5):
        super().__init__(p)

    def forward(self, x: Tensor) -> Tensor:
        return dropout(x, self.p, self.training)
