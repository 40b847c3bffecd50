"""The scalar C++ baseline rasterizer (scalar_rasterizer.cpp) through ctypes.

The library is compiled on first use with ``g++ -O3 -march=native`` (one thread, no explicit SIMD)
into a cache folder keyed by the source's hash, so a benchmark always runs the source in the tree.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.join(HERE, "scalar_rasterizer.cpp")
FLAGS = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC"]

_lib = None


def library() -> ctypes.CDLL:
    """Compile (once per source version) and load the baseline library."""
    global _lib
    if _lib is not None:
        return _lib
    with open(SOURCE, "rb") as f:
        key = hashlib.sha1(f.read() + " ".join(FLAGS).encode()).hexdigest()[:12]
    cache = os.path.join(tempfile.gettempdir(), "geal_splat_scalar_baseline")
    os.makedirs(cache, exist_ok=True)
    path = os.path.join(cache, f"scalar_rasterizer_{key}.so")
    if not os.path.exists(path):
        tmp = path + f".{os.getpid()}.tmp"
        subprocess.run(["g++", *FLAGS, SOURCE, "-o", tmp], check=True)
        os.replace(tmp, path)
    lib = ctypes.CDLL(path)
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    lib.scalar_forward.restype = p
    lib.scalar_forward.argtypes = [i64] * 7 + [ctypes.c_int] + [p] * 7
    lib.scalar_backward.restype = None
    lib.scalar_backward.argtypes = [p] * 8
    lib.scalar_free.restype = None
    lib.scalar_free.argtypes = [p]
    _lib = lib
    return lib


def _ptr(a: np.ndarray):
    assert a.dtype == np.float32 and a.flags.c_contiguous
    return a.ctypes.data_as(ctypes.c_void_p)


class ScalarRasterizer:
    """One scene's inputs (float32 numpy arrays), rendered and differentiated by the baseline.

    Args:
        means2d: [I, N, 2] projected centres.
        conics: [I, N, 3] inverse 2D covariances (a, b, c).
        opacities: [Jo, N] (I % Jo == 0; 0 for Gaussians culled in that image).
        colors: [Jc, N, D] or None (I % Jc == 0).
        depths: [I, N] camera depths (the blend order, and the depth channel).
        width, height: image size.
        depth_mode: 0 no depth channel, 1 weighted depth sum, 2 expected depth.
    """

    def __init__(self, means2d, conics, opacities, colors, depths, width: int, height: int, depth_mode: int):
        self.I, self.N = means2d.shape[:2]
        self.means2d, self.conics = np.ascontiguousarray(means2d), np.ascontiguousarray(conics)
        self.opacities, self.depths = np.ascontiguousarray(opacities), np.ascontiguousarray(depths)
        self.D = 0 if colors is None else colors.shape[-1]
        self.colors = np.zeros((1, self.N, 0), np.float32) if colors is None else np.ascontiguousarray(colors)
        self.W, self.H, self.depth_mode = width, height, depth_mode
        self.C = self.D + (1 if depth_mode else 0)
        self._ctx = None

    def forward(self):
        """Returns render [I, H, W, C] and alpha [I, H, W]; keeps the per-pixel lists for backward()."""
        lib = library()
        self.free()
        out = np.empty((self.I, self.H, self.W, self.C), np.float32)
        alpha = np.empty((self.I, self.H, self.W), np.float32)
        self._ctx = lib.scalar_forward(self.I, self.N, self.D, self.colors.shape[0], self.opacities.shape[0], self.H,
                                       self.W, self.depth_mode, _ptr(self.means2d), _ptr(self.conics),
                                       _ptr(self.opacities), _ptr(self.colors), _ptr(self.depths), _ptr(out),
                                       _ptr(alpha))
        return out, alpha

    def backward(self, v_out: np.ndarray, v_alpha: np.ndarray) -> dict:
        """Gradients of the last forward() for cotangents v_out [I, H, W, C] and v_alpha [I, H, W]."""
        g = {"means2d": np.empty_like(self.means2d), "conics": np.empty_like(self.conics),
             "opacities": np.empty_like(self.opacities), "colors": np.empty_like(self.colors),
             "depths": np.empty_like(self.depths)}
        library().scalar_backward(self._ctx, _ptr(np.ascontiguousarray(v_out, np.float32)),
                                  _ptr(np.ascontiguousarray(v_alpha, np.float32)), _ptr(g["means2d"]),
                                  _ptr(g["conics"]), _ptr(g["opacities"]), _ptr(g["colors"]), _ptr(g["depths"]))
        return g

    def free(self):
        if self._ctx is not None:
            library().scalar_free(self._ctx)
            self._ctx = None

    def __del__(self):
        try:
            self.free()
        except Exception:  # interpreter shutdown
            pass
