"""Argument checks for :func:`geal_splat.rasterization`: clear errors that name the argument.

Shape, dtype and device problems raise TypeError/ValueError before any kernel runs. NaN/Inf values
are checked in eager mode here (ValueError); under ``torch.compile`` the data-dependent check is left
to the C++ drivers, which raise RuntimeError for the same inputs.
"""
from __future__ import annotations

import math
import numbers
from typing import Optional, Sequence

import torch
from torch import Tensor

from . import _C

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
TILE_SIZES = (8, 16, 32)
_FLOAT_DTYPES = (torch.float32, torch.float64)


def _shape(t: Tensor) -> str:
    return str(tuple(t.shape))


def check_tensor(x, name: str, dtype: Optional[torch.dtype]) -> Tensor:
    """Type, device and dtype of one tensor argument; returns it."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.device.type != "cpu":
        raise ValueError(f"{name} is on {x.device}; geal_splat is CPU only, move it with .cpu()")
    if x.dtype not in _FLOAT_DTYPES:
        raise TypeError(f"{name} must be float32 or float64, got {x.dtype}")
    if dtype is not None and x.dtype != dtype:
        raise TypeError(f"{name} has dtype {x.dtype} but means has {dtype}; all inputs must share one dtype")
    return x


def check_shape(x: Tensor, name: str, expected: Sequence[int], meaning: str) -> None:
    if tuple(x.shape) != tuple(expected):
        raise ValueError(f"{name} must have shape {meaning} = {tuple(expected)}, got {_shape(x)}")


def check_finite(x: Tensor, name: str) -> None:
    """NaN/Inf check (eager only: under torch.compile the C++ driver repeats it at run time)."""
    if torch.compiler.is_compiling():
        return
    # One raw pass in C++ (torch.isfinite(x).all() is three ops and a sync, most of a small render's
    # validation time).
    if x.numel() > 0 and not _C.all_finite(x):  # reads the data only: no detach needed
        raise ValueError(f"{name} contains NaN or Inf")


def check_int(x, name: str, minimum: int) -> int:
    # type() first: the ABC isinstance checks cost a microsecond each, a dozen per small render.
    if type(x) is int:
        if x < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {x}")
        return x
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(x).__name__}")
    if int(x) < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {x}")
    return int(x)


def check_float(x, name: str) -> float:
    if type(x) is float or type(x) is int:  # the common case, without the ABC checks
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {x}")
        return float(x)
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(x).__name__}")
    if not math.isfinite(float(x)):
        raise ValueError(f"{name} must be finite, got {x}")
    return float(x)


# Largest render (render + alphas + top-K ids and weights, all images): 2^31 elements, as the C++ drivers.
MAX_OUTPUT_ELEMENTS = _C.MAX_OUTPUT_ELEMENTS
COVARIANCE_TOLERANCE = _C.COVARIANCE_TOLERANCE


def render_channels(render_mode: str, D: int) -> int:
    """Channels of a render: D, 1 (depth modes) or D + 1 (colours and depth)."""
    return {"RGB": D, "D": 1, "ED": 1}.get(render_mode, D + 1)


def check_output_size(images: int, width: int, height: int, channels: int, topk: int) -> None:
    """Refuses, before anything is allocated, a render whose outputs would exceed MAX_OUTPUT_ELEMENTS."""
    per_pixel = channels + 1 + 2 * topk
    n = images * height * width * per_pixel
    if n > MAX_OUTPUT_ELEMENTS:
        raise ValueError(f"output too large: {images} images x {height} x {width} pixels x {per_pixel} values "
                         f"(render channels {channels} + alpha 1 + 2 x topk {topk}) = {n:,} elements "
                         f"({n * 4 / 2**30:.1f} GiB as float32), more than the limit of 2^31 = "
                         f"{MAX_OUTPUT_ELEMENTS:,}; lower width, height, topk, the channels or the batch")


def check_covariances(x: Tensor, name: str) -> None:
    """Symmetric positive semi-definite within COVARIANCE_TOLERANCE (eager only, like check_finite)."""
    if torch.compiler.is_compiling() or x.numel() == 0:
        return
    bad = _C.first_bad_covariance(x.detach())
    if bad >= 0:
        m = x.detach().reshape(-1, 3, 3)[bad].tolist()
        raise ValueError(f"{name} must hold symmetric positive semi-definite 3x3 matrices (relative tolerance "
                         f"{COVARIANCE_TOLERANCE:g}); matrix {bad} (flat index over the leading dims) is {m}")


RASTERIZE_MODES = ("classic", "antialiased")
MAX_SH_DEGREE = 3


def check_bool(x, name: str) -> bool:
    if not isinstance(x, bool):
        raise TypeError(f"{name} must be a bool, got {type(x).__name__}")
    return x


def validate_rasterization_inputs(means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane,
                                  far_plane, eps2d, backgrounds, render_mode, tile_size, topk, covars,
                                  radius_clip=0.0, sh_degree=None, rasterize_mode="classic") -> dict:
    """Checks every argument of :func:`geal_splat.rasterization`.

    Returns:
        dict with batch (tuple), N, C, D (channels rendered: 3 with sh_degree, 0 when colors is None),
        per_camera_colors (bool) and the parsed scalars.
    """
    means = check_tensor(means, "means", None)
    dtype = means.dtype
    if means.dim() < 2 or means.shape[-1] != 3:
        raise ValueError(f"means must have shape [..., N, 3], got {_shape(means)}")
    batch = tuple(means.shape[:-2])
    N = means.shape[-2]
    if any(b == 0 for b in batch):
        raise ValueError(f"means has an empty batch dimension: {_shape(means)}")

    if not isinstance(render_mode, str) or render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    if isinstance(tile_size, bool) or not isinstance(tile_size, numbers.Integral) or int(tile_size) not in TILE_SIZES:
        raise ValueError(f"tile_size must be one of {TILE_SIZES}, got {tile_size!r}")
    width = check_int(width, "width", 1)
    height = check_int(height, "height", 1)
    topk = check_int(topk, "topk", 0)
    near_plane = check_float(near_plane, "near_plane")
    far_plane = check_float(far_plane, "far_plane")
    eps2d = check_float(eps2d, "eps2d")
    if not near_plane < far_plane:
        raise ValueError(f"near_plane must be < far_plane, got {near_plane} and {far_plane}")
    if eps2d < 0:
        raise ValueError(f"eps2d must be >= 0, got {eps2d}")
    radius_clip = check_float(radius_clip, "radius_clip")
    if not isinstance(rasterize_mode, str) or rasterize_mode not in RASTERIZE_MODES:
        raise ValueError(f"rasterize_mode must be one of {RASTERIZE_MODES}, got {rasterize_mode!r}")
    if sh_degree is not None:
        sh_degree = check_int(sh_degree, "sh_degree", 0)
        if sh_degree > MAX_SH_DEGREE:
            raise ValueError(f"sh_degree must be in 0..{MAX_SH_DEGREE}, got {sh_degree}")

    viewmats = check_tensor(viewmats, "viewmats", dtype)
    if viewmats.dim() != len(batch) + 3 or tuple(viewmats.shape[:-3]) != batch or viewmats.shape[-2:] != (4, 4):
        raise ValueError(f"viewmats must have shape [..., C, 4, 4] with batch dims {batch}, got {_shape(viewmats)}")
    C = viewmats.shape[-3]
    if C == 0:
        raise ValueError("viewmats holds no camera (C = 0)")
    Ks = check_tensor(Ks, "Ks", dtype)
    check_shape(Ks, "Ks", batch + (C, 3, 3), "[..., C, 3, 3]")

    if covars is not None:
        covars = check_tensor(covars, "covars", dtype)
        check_shape(covars, "covars", batch + (N, 3, 3), "[..., N, 3, 3]")
    else:
        if quats is None or scales is None:
            raise ValueError("give quats and scales, or covars")
        quats = check_tensor(quats, "quats", dtype)
        scales = check_tensor(scales, "scales", dtype)
        check_shape(quats, "quats", batch + (N, 4), "[..., N, 4]")
        check_shape(scales, "scales", batch + (N, 3), "[..., N, 3]")

    opacities = check_tensor(opacities, "opacities", dtype)
    check_shape(opacities, "opacities", batch + (N,), "[..., N]")

    per_camera = False
    if colors is None:
        if render_mode not in ("D", "ED"):
            raise ValueError(f"colors may be None only in the depth-only render modes 'D' and 'ED', not {render_mode!r}")
        D = 0
    elif sh_degree is not None:
        colors = check_tensor(colors, "colors", dtype)
        if colors.dim() == len(batch) + 3 and tuple(colors.shape[:-2]) == batch + (N,) and colors.shape[-1] == 3:
            per_camera = False
        elif colors.dim() == len(batch) + 4 and tuple(colors.shape[:-2]) == batch + (C, N) and colors.shape[-1] == 3:
            per_camera = True
        else:
            raise ValueError(f"with sh_degree, colors must have shape [..., N, K, 3] = {batch + (N,)} + (K, 3) or "
                             f"[..., C, N, K, 3] = {batch + (C, N)} + (K, 3), got {_shape(colors)}")
        if colors.shape[-2] < (sh_degree + 1) ** 2:
            raise ValueError(f"sh_degree {sh_degree} needs K >= {(sh_degree + 1) ** 2} SH coefficients in colors, "
                             f"got K = {colors.shape[-2]}")
        D = 3
    else:
        colors = check_tensor(colors, "colors", dtype)
        if colors.dim() == len(batch) + 2 and tuple(colors.shape[:-1]) == batch + (N,):
            per_camera = False
        elif colors.dim() == len(batch) + 3 and tuple(colors.shape[:-1]) == batch + (C, N):
            per_camera = True
        else:
            raise ValueError(f"colors must have shape [..., N, D] = {batch + (N,)} + (D,) or [..., C, N, D] = "
                             f"{batch + (C, N)} + (D,), got {_shape(colors)}")
        D = colors.shape[-1]
        if D == 0:
            raise ValueError("colors must have at least one channel (D >= 1), got D = 0")

    if backgrounds is not None and render_mode in ("D", "ED"):
        backgrounds = None  # not used by the depth-only modes (gsplat ignores them too)
    if backgrounds is not None:
        backgrounds = check_tensor(backgrounds, "backgrounds", dtype)
        check_shape(backgrounds, "backgrounds", batch + (C, D), "[..., C, D]")

    check_output_size(math.prod(batch) * C, width, height, render_channels(render_mode, D), topk)

    # check_finite's test, inlined: one is_compiling() for all of them (this runs on every render).
    if not torch.compiler.is_compiling():
        for name, x in (("means", means), ("quats", quats), ("scales", scales), ("covars", covars),
                        ("opacities", opacities), ("colors", colors), ("viewmats", viewmats), ("Ks", Ks),
                        ("backgrounds", backgrounds)):
            # No .detach(): all_finite only reads the data, and a detach per input is a microsecond each.
            if x is not None and x.numel() > 0 and not _C.all_finite(x):
                raise ValueError(f"{name} contains NaN or Inf")
    if covars is not None:
        check_covariances(covars, "covars")

    return dict(batch=batch, N=N, C=C, D=D, per_camera_colors=per_camera, width=width, height=height,
                near_plane=near_plane, far_plane=far_plane, eps2d=eps2d, tile_size=int(tile_size), topk=topk,
                radius_clip=radius_clip, sh_degree=sh_degree)
