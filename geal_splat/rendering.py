"""``rasterization``: the gsplat-compatible entry point of geal_splat.

Pipeline: EWA projection (C++ op, differentiable) -> tile intersection (C++ op, integer
bookkeeping) -> front-to-back compositing of any number of channels (C++ op, differentiable).
Depth modes composite the camera-space depth tz as one more channel inside the kernel (expected
depth divided there too), so the depth's gradient reaches the means through the projection.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

from torch import Tensor

from . import ops
from ._validation import validate_rasterization_inputs

def rasterization(
    means: Tensor,  # [..., N, 3]
    quats: Optional[Tensor],  # [..., N, 4] (w, x, y, z)
    scales: Optional[Tensor],  # [..., N, 3]
    opacities: Tensor,  # [..., N]
    colors: Tensor,  # [..., N, D] or [..., C, N, D]
    viewmats: Tensor,  # [..., C, 4, 4]
    Ks: Tensor,  # [..., C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
    backgrounds: Optional[Tensor] = None,  # [..., C, D]
    render_mode: str = "RGB",
    tile_size: int = 16,
    topk: int = 0,
    covars: Optional[Tensor] = None,  # [..., N, 3, 3]
) -> Tuple[Tensor, Tensor, dict]:
    """Renders 3D Gaussians into C cameras per scene (CPU, differentiable).

    Leading dims ``...`` batch independent scenes: B objects, each seen by its own C cameras.
    Pixel (row i, column j) has its centre at (j + 0.5, i + 0.5); compositing follows SPEC §2
    (α = min(0.99, o·exp(−σ)), skip α < 1/255, stop before T·(1−α) < 1e-4).

    Args:
        means: world-space centres.
        quats: rotations (w, x, y, z), normalised inside. Ignored (may be None) when covars is given.
        scales: per-axis standard deviations. Ignored (may be None) when covars is given.
        opacities: in [0, 1]; Gaussians with opacity < 1/255 are culled.
        colors: any D >= 1 channels (colours or features), shared by the C cameras or per camera.
        viewmats: world-to-camera matrices, OpenCV axes (x right, y down, z forward).
        Ks: pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
        width, height: image size in pixels.
        near_plane, far_plane: Gaussians with camera depth outside [near, far] are culled.
        eps2d: added to the diagonal of the 2D covariance.
        backgrounds: colour behind the Gaussians, one per camera. The depth channel's background is
            0; not used in the depth-only modes "D" and "ED".
        render_mode: "RGB" (the D channels), "D" (Σ tzᵢαᵢTᵢ), "ED" (expected depth, divided by
            max(alpha, 1e-10)), "RGB+D", "RGB+ED" (the D channels, then depth).
        tile_size: 8, 16 or 32 pixels per tile side (speed only; the result is the same).
        topk: per-pixel number of largest contributors αᵢTᵢ to report in meta (0: none).
        covars: world covariances used instead of quats and scales.

    Returns:
        render_colors: Tensor  # [..., C, H, W, D'] with D' = D, 1 or D + 1 by render_mode
        render_alphas: Tensor  # [..., C, H, W, 1]
        meta: dict with means2d [..., C, N, 2], depths [..., C, N], conics [..., C, N, 3]
            (a, b, c of Σ2D⁻¹), radii [..., C, N] int32 (0 where culled), valid [..., C, N] bool, tile_offsets, flat_ids,
            width, height, tile_size, n_cameras, and when topk > 0 topk_ids [..., C, H, W, K] int32
            (Gaussian index, −1 where empty) and topk_weights [..., C, H, W, K] (decreasing; ties
            keep the front-most; not differentiable).

    Raises:
        TypeError / ValueError naming the argument for wrong types, shapes, dtypes, devices, NaN/Inf.
    """
    v = validate_rasterization_inputs(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
                                      near_plane, far_plane, eps2d, backgrounds, render_mode, tile_size, topk,
                                      covars)
    batch, N, C, D = v["batch"], v["N"], v["C"], v["D"]
    width, height, tile_size, topk = v["width"], v["height"], v["tile_size"], v["topk"]
    S = math.prod(batch)
    I = S * C

    flat = lambda x, tail: None if x is None else x.reshape((S,) + tail)  # noqa: E731
    if covars is not None:
        quats = scales = None
    means2d, conics, depths, radii = ops.project(
        flat(means, (N, 3)), flat(quats, (N, 4)), flat(scales, (N, 3)), flat(covars, (N, 3, 3)),
        flat(viewmats, (C, 4, 4)), flat(Ks, (C, 3, 3)), width, height, v["eps2d"], v["near_plane"], v["far_plane"])
    m2d_i = means2d.reshape(I, N, 2)
    con_i = conics.reshape(I, N, 3)
    dep_i = depths.reshape(I, N)
    opa_s = opacities.reshape(S, N)

    # Colours stay shared by the C cameras of a scene ([S, N, D]) unless given per camera; the depth
    # channel is composited by the kernel itself (no per-camera copy of the colours, no ED pass).
    col = colors.reshape(I if v["per_camera_colors"] else S, N, D)
    bg = None if backgrounds is None else backgrounds.reshape(I, D)
    if render_mode in ("D", "ED"):
        col, bg = None, None
    depth_channel = dep_i if render_mode != "RGB" else None

    tile_offsets, flat_ids = ops.intersect_tiles(m2d_i, con_i, opa_s, dep_i, radii.reshape(I, N), width, height,
                                                 tile_size)
    render, alphas, topk_ids, topk_weights = ops.rasterize_to_pixels(
        m2d_i, con_i, col, opa_s, bg, tile_offsets, flat_ids, width, height, tile_size, topk,
        depths=depth_channel, expected_depth=render_mode in ("ED", "RGB+ED"))

    img = batch + (C, height, width)
    render = render.reshape(img + (render.shape[-1],))
    alphas = alphas.reshape(img + (1,))
    meta = {
        "means2d": means2d.reshape(batch + (C, N, 2)),
        "depths": depths.reshape(batch + (C, N)),
        "conics": conics.reshape(batch + (C, N, 3)),
        "radii": radii.reshape(batch + (C, N)),
        "valid": radii.reshape(batch + (C, N)) > 0,
        "tile_offsets": tile_offsets,
        "flat_ids": flat_ids,
        "width": width,
        "height": height,
        "tile_size": tile_size,
        "n_cameras": C,
    }
    if topk > 0:
        meta["topk_ids"] = topk_ids.reshape(img + (topk,))
        meta["topk_weights"] = topk_weights.reshape(img + (topk,))
    return render, alphas, meta
