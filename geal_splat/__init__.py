"""geal_splat: a CPU tile-based Gaussian-splatting rasterizer for PyTorch."""
import torch  # noqa: F401  (loads libc10 and libtorch before the extension)

from . import _C  # noqa: F401  (loads the compiled extension and registers the ops)


def build_info() -> dict:
    """Return how the C++ extension was built: compiler, flags, OpenMP, SIMD level, threads."""
    return dict(_C.build_info())


__all__ = ["build_info"]
