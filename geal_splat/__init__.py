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
    """Return how the C++ extension was built and runs.

    Returns:
        A dict with the compiler, the compile flags, OpenMP, ``isa`` (the kernel path in use:
        ``"baseline"``, ``"avx2"`` or ``"avx512"``), ``isa_available`` (the paths this CPU runs),
        ``isa_compiled`` (the paths in this build), ``simd`` (the vector unit of the path in use)
        and the thread count.
    """
    return dict(_C.build_info())


def set_isa(name: str) -> None:
    """Use the compositing kernels of one ISA path from now on (as ``GEAL_SPLAT_ISA=name`` at import).

    Args:
        name: ``"baseline"`` (SSE2 on x86-64; the build target elsewhere), ``"avx2"`` (AVX2 + FMA)
            or ``"avx512"`` (AVX-512 F/DQ/VL/BW).

    Raises:
        ValueError: ``name`` is not a path of this build.
        RuntimeError: this CPU cannot run that path.
    """
    _C.set_isa(name)


def current_isa() -> str:
    """Return the ISA path in use (see :func:`set_isa`)."""
    return _C.current_isa()


# The path is chosen now, so that a bad GEAL_SPLAT_ISA fails the import with its reason instead of
# the first render.
current_isa()

__all__ = ["build_info", "current_isa", "rasterization", "set_isa"]
