"""geal_splat: a CPU tile-based Gaussian-splatting rasterizer for PyTorch.

``rasterization`` renders colours, depth and any number of feature channels, forward and backward,
with gsplat's argument names and order. The C++ ops live under ``torch.ops.geal_splat``; their
Python side (fake kernels, autograd) is in :mod:`geal_splat.ops`.
"""
import torch  # noqa: F401  (loads libc10 and libtorch before the extension)

from . import _C  # noqa: F401  (loads the compiled extension and registers the ops)
from . import ops  # noqa: F401  (fake kernels and autograd for the ops)
from .rendering import rasterization


def build_info() -> dict:
    """Return how the C++ extension was built: compiler, flags, OpenMP, SIMD level, threads."""
    return dict(_C.build_info())


__all__ = ["build_info", "rasterization"]
