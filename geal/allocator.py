"""Keep freed memory in the process: the training step's large activations reuse their pages.

PyTorch's CPU allocator hands every tensor to ``malloc``. glibc serves a request above its mmap
threshold (at most 32 MiB) with a fresh ``mmap`` and returns it with ``munmap`` when the tensor is
freed, so the next step's tensor of that size faults in and zeroes every page again. GEAL's
activations of [8, 2048, 512] float32 are exactly 32 MiB: on the 2-core Xeon of 2026-12-18 one
element-wise ``add`` of two of them took 81 ms in a stage-2 step, mostly page faults, where the
arithmetic needs a few. PyTorch's CPU tuning guide recommends a caching allocator (jemalloc,
tcmalloc) for the same reason; this module gets the same effect from glibc itself, with no
library to install, by two ``mallopt`` settings:

- ``M_MMAP_MAX = 0``: large blocks come from the heap, not from one ``mmap`` each;
- ``M_TRIM_THRESHOLD = 2 GiB``: freed heap memory stays with the process instead of going back to
  the OS at every ``free``.

The heap first grows by a few blocks (posix_memalign's padding keeps a freed block from fitting
the next request of its size until neighbours merge), then stops faulting; the process keeps its
peak footprint. Measured on six stage-2 steps of the width-512 quickstart model (the step of
benchmarks/bench_train_step.py, 1 thread): peak RSS 1.49 GB against 1.54 GB with glibc's defaults,
and 5-8% less time per step. Only the trainer calls this; importing geal changes nothing.
``GEAL_KEEP_FREED_MEMORY=0`` turns it off.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform

# glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_TRIM_THRESHOLD_BYTES = 2 ** 31 - 1  # mallopt takes an int

_applied = None


def keep_freed_memory() -> bool:
    """Ask glibc to serve large blocks from the heap and to keep freed memory (once per process).

    Returns:
        True when the settings are in force: glibc on Linux and ``GEAL_KEEP_FREED_MEMORY`` not
        ``0``. False elsewhere (macOS, musl, Windows keep their own allocator's behaviour).
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get("GEAL_KEEP_FREED_MEMORY", "1").strip() == "0":
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    # mallopt returns 1 on success
    _applied = bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES))
    return _applied
