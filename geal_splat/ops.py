"""Python side of the geal_splat custom ops: fake (meta) kernels and the documented wrappers.

The CPU kernels are registered in C++ (csrc/*.cpp, one ``TORCH_LIBRARY(geal_splat, m)`` block in
csrc/ops.cpp), and so is autograd (csrc/autograd.cpp, under the Autograd dispatch key: the Python
``register_autograd`` wiring cost a fifth of a small render's forward + backward). This module adds
the fake kernels (``torch.library.register_fake``), so ``torch.compile(fullgraph=True)`` can trace
through the ops and their backward; the intersection's and the hit log's lengths are data
dependent and are dynamic sizes. The tile intersection is integer bookkeeping, not differentiable.

The thin wrappers below (:func:`project`, :func:`intersect_tiles`, :func:`rasterize_to_pixels`) take
flattened shapes: S scenes, C cameras per scene, I = S * C images. Most users want
:func:`geal_splat.rasterization` instead.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor

from . import _C  # noqa: F401  (registers the C++ ops)

_ops = torch.ops.geal_splat


def _tiles(width: int, height: int, tile_size: int) -> Tuple[int, int]:
    return (height + tile_size - 1) // tile_size, (width + tile_size - 1) // tile_size


# ----------------------------------------------------------------------------------------------
# Fake kernels: shapes and dtypes only.


@torch.library.register_fake("geal_splat::projection_ewa")
def _projection_fake(means, quats, scales, covars, viewmats, Ks, width, height, eps2d, near_plane, far_plane):
    S, N = means.shape[0], means.shape[1]
    C = viewmats.shape[1]
    return (
        means.new_empty((S, C, N, 2)),
        means.new_empty((S, C, N, 3)),
        means.new_empty((S, C, N)),
        means.new_empty((S, C, N, 2), dtype=torch.int32),
    )


@torch.library.register_fake("geal_splat::projection_ewa_backward")
def _projection_backward_fake(means, quats, scales, covars, viewmats, Ks, width, height, eps2d, near_plane,
                              far_plane, v_means2d, v_conics, v_depths):
    S, N = means.shape[0], means.shape[1]
    if covars is not None:
        return (means.new_empty((S, N, 3)), means.new_empty((0,)), means.new_empty((0,)), means.new_empty((S, N, 3, 3)))
    return (means.new_empty((S, N, 3)), means.new_empty((S, N, 4)), means.new_empty((S, N, 3)), means.new_empty((0,)))


@torch.library.register_fake("geal_splat::intersect_tiles")
def _intersect_fake(means2d, conics, opacities, depths, radii, width, height, tile_size):
    ty, tx = _tiles(width, height, tile_size)
    n_isect = torch.library.get_ctx().new_dynamic_size()
    return (
        means2d.new_empty((means2d.shape[0], ty, tx), dtype=torch.int64),
        means2d.new_empty((n_isect,), dtype=torch.int32),
    )


def _render_channels(colors: Optional[Tensor], depths: Optional[Tensor]) -> int:
    """Channels of a rasterize_to_pixels render: the colours' D, plus one when depths are given."""
    return (colors.shape[-1] if colors is not None else 0) + (1 if depths is not None else 0)


@torch.library.register_fake("geal_splat::rasterize_to_pixels")
def _rasterize_fake(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids, width, height,
                    tile_size, topk, expected_depth, keep_hits):
    I, D = means2d.shape[0], _render_channels(colors, depths)
    # The hit log's length is data dependent, and so is whether it was kept (M + 1 starts, or 0).
    ctx = torch.library.get_ctx()
    n_starts = ctx.new_dynamic_size() if keep_hits else 0
    n_hits = ctx.new_dynamic_size() if keep_hits else 0
    return (
        means2d.new_empty((I, height, width, D)),
        means2d.new_empty((I, height, width, 1)),
        means2d.new_empty((I, height, width, topk), dtype=torch.int32),
        means2d.new_empty((I, height, width, topk)),
        means2d.new_empty((n_starts,), dtype=torch.int64),
        means2d.new_empty((n_hits,), dtype=torch.int16),
        means2d.new_empty((2, n_hits)),
    )


@torch.library.register_fake("geal_splat::rasterize_to_pixels_backward")
def _rasterize_backward_fake(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids, width,
                             height, tile_size, expected_depth, v_render_colors, v_render_alphas, hit_starts,
                             hit_pixels, hit_values, absgrad=False):
    def like(x):  # the kernel returns a fresh [0] tensor for each absent input
        return torch.empty_like(x) if x is not None else means2d.new_empty((0,))

    return (like(means2d), like(conics), like(colors), like(opacities), like(depths), like(backgrounds),
            like(means2d) if absgrad else means2d.new_empty((0,)))


class _RasterizeAbsgrad(torch.autograd.Function):
    """rasterize_to_pixels whose backward also asks the kernel for the absolute means2d gradient
    (gsplat's ``absgrad``) and hands it, [I, N, 2], to ``on_absgrad`` (by default: sets
    ``means2d.absgrad``, as gsplat's rasterize_to_pixels does). Only ``absgrad=True`` takes this
    path; the ordinary one stays the op's C++ autograd."""

    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids, width, height,
                tile_size, topk, expected_depth, on_absgrad):
        out = _ops.rasterize_to_pixels(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids,
                                       width, height, tile_size, topk, expected_depth, True)
        ctx.save_for_backward(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids)
        ctx.log = out[4:]
        ctx.args = (width, height, tile_size, expected_depth)
        ctx.on_absgrad = on_absgrad
        ctx.mark_non_differentiable(out[2], out[3])
        return out[0], out[1], out[2], out[3]

    @staticmethod
    def backward(ctx, v_render, v_alphas, _ids, _weights):
        means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids = ctx.saved_tensors
        width, height, tile_size, expected_depth = ctx.args
        I = means2d.shape[0]
        if v_render is None:
            v_render = means2d.new_zeros((I, height, width, _render_channels(colors, depths)))
        if v_alphas is None:
            v_alphas = means2d.new_zeros((I, height, width, 1))
        v_m2d, v_con, v_col, v_opa, v_dep, v_bg, v_abs = _ops.rasterize_to_pixels_backward(
            means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids, width, height, tile_size,
            expected_depth, v_render.contiguous(), v_alphas.contiguous(), *ctx.log, True)
        ctx.on_absgrad(v_abs)
        return (v_m2d, v_con, v_col if colors is not None else None, v_opa, v_dep if depths is not None else None,
                v_bg if backgrounds is not None else None) + (None,) * 8


# ----------------------------------------------------------------------------------------------
# Wrappers with documented shapes.


def project(
    means: Tensor,  # [S, N, 3]
    quats: Optional[Tensor],  # [S, N, 4] (w, x, y, z)
    scales: Optional[Tensor],  # [S, N, 3]
    covars: Optional[Tensor],  # [S, N, 3, 3]
    viewmats: Tensor,  # [S, C, 4, 4]
    Ks: Tensor,  # [S, C, 3, 3]
    width: int,
    height: int,
    eps2d: float = 0.3,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """EWA projection (SPEC §2), differentiable in means, quats, scales / covars.

    Args:
        means: world-space centres.
        quats: rotations (w, x, y, z), normalised inside; None when ``covars`` is given.
        scales: per-axis standard deviations; None when ``covars`` is given.
        covars: world covariances, used instead of quats and scales when not None.
        viewmats: world-to-camera matrices (OpenCV axes).
        Ks: pinhole intrinsics.
        width, height: image size (sets the Jacobian clamp).
        eps2d: added to the 2D covariance's diagonal.
        near_plane, far_plane: Gaussians with tz outside [near, far] are culled.

    Returns:
        means2d [S, C, N, 2], conics [S, C, N, 3] (a, b, c of Σ2D⁻¹ = [[a, b], [b, c]]),
        depths [S, C, N] (camera tz), radii [S, C, N, 2] int32 (gsplat's per-axis ceil(3.33·σ);
        0 where culled or off screen; :func:`intersect_tiles` takes ``radii.amax(-1)``).
    """
    return _ops.projection_ewa(means, quats, scales, covars, viewmats, Ks, int(width), int(height), float(eps2d),
                               float(near_plane), float(far_plane))


def intersect_tiles(
    means2d: Tensor,  # [I, N, 2]
    conics: Tensor,  # [I, N, 3]
    opacities: Tensor,  # [J, N], J divides I
    depths: Tensor,  # [I, N]
    radii: Tensor,  # [I, N] int32
    width: int,
    height: int,
    tile_size: int = 16,
) -> Tuple[Tensor, Tensor]:
    """Bins Gaussians into tiles, sorted by (image, tile, depth, index); not differentiable.

    Args:
        means2d, conics, depths, radii: projection outputs flattened to I images.
        opacities: image i uses row i // (I // J).
        width, height: image size.
        tile_size: 8, 16 or 32 pixels.

    Returns:
        tile_offsets int64 [I, tiles_y, tiles_x] (start of each tile's range in flat_ids) and
        flat_ids int32 [M] (Gaussian index within its image).
    """
    # Inputs that require grad go in as they are: the op has no autograd kernel and returns integer
    # tensors only, so no graph is built (four detaches were ~5% of a small render's Python time).
    return _ops.intersect_tiles(means2d, conics, opacities, depths, radii, int(width), int(height), int(tile_size))


def rasterize_to_pixels(
    means2d: Tensor,  # [I, N, 2]
    conics: Tensor,  # [I, N, 3]
    colors: Optional[Tensor],  # [J, N, D], J divides I
    opacities: Tensor,  # [J', N], J' divides I
    backgrounds: Optional[Tensor],  # [I, D]
    tile_offsets: Tensor,  # [I, tiles_y, tiles_x] int64
    flat_ids: Tensor,  # [M] int32
    width: int,
    height: int,
    tile_size: int = 16,
    topk: int = 0,
    depths: Optional[Tensor] = None,  # [I, N]
    expected_depth: bool = False,
    absgrad: bool = False,
    on_absgrad=None,
) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """Front-to-back compositing of any number of channels (and a depth channel); differentiable
    except the top-K outputs.

    Args:
        means2d, conics: projected Gaussians.
        colors: channels to blend; image i reads row i // (I // J). May be None when depths is given.
        opacities: image i reads row i // (I // J').
        backgrounds: optional colour behind the Gaussians, one per image (colour channels only).
        tile_offsets, flat_ids: from :func:`intersect_tiles` with the same width, height, tile_size.
        width, height: image size.
        tile_size: 8, 16 or 32.
        topk: number of largest contributors αᵢTᵢ to return per pixel.
        depths: per-image camera depths; when given, the render gets one more channel, Σ zᵢαᵢTᵢ
            (background 0), divided by max(alpha, 1e-10) when ``expected_depth``. Differentiable.
        expected_depth: see ``depths``.
        absgrad: gsplat's absgrad: the backward also computes, per Gaussian and image, the sum over
            the pixels it touches of |that pixel's term of the means2d gradient| per component,
            [I, N, 2], and sets it as ``means2d.absgrad`` (or passes it to ``on_absgrad``). No effect
            when no backward runs through ``means2d``.
        on_absgrad: optional callable taking that [I, N, 2] tensor instead of the attribute.

    Returns:
        render_colors [I, H, W, D(+1)], render_alphas [I, H, W, 1], topk_ids int32 [I, H, W, K]
        (-1 where empty) and topk_weights [I, H, W, K] (decreasing; not differentiable).
    """
    # The hit log only pays off when a backward will read it.
    keep_hits = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (means2d, conics, colors, opacities, depths, backgrounds))
    if absgrad and keep_hits and means2d.requires_grad:
        if on_absgrad is None:
            def on_absgrad(v_abs, target=means2d):
                target.absgrad = v_abs
        return _RasterizeAbsgrad.apply(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids,
                                       int(width), int(height), int(tile_size), int(topk), bool(expected_depth),
                                       on_absgrad)
    out = _ops.rasterize_to_pixels(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids,
                                   int(width), int(height), int(tile_size), int(topk), bool(expected_depth), keep_hits)
    return out[:4]
