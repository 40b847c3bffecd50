"""``rasterization``: the gsplat-compatible entry point of geal_splat.

Pipeline: EWA projection (C++ op, differentiable) -> tile intersection (C++ op, integer
bookkeeping) -> front-to-back compositing of any number of channels (C++ op, differentiable).
Depth modes composite the camera-space depth tz as one more channel inside the kernel (expected
depth divided there too), so the depth's gradient reaches the means through the projection.

The gsplat features that are not hot are torch ops around the C++ ops, so autograd differentiates
them exactly:

- ``viewmats`` with ``requires_grad``: the Gaussians are moved to camera space here (t = R·μ + tvec,
  Σc = R·Σ·Rᵀ) and projected by the C++ op with identity cameras and the given covariances; the
  chain rule from the op's means/covariance gradients then reaches R and tvec.
- ``sh_degree``: SH colours towards each camera centre (:func:`geal_splat._torch_impl.sh_colors`).
- ``rasterize_mode="antialiased"``: opacities times sqrt(det(Σ2D − eps2d·I) / det(Σ2D)), written from
  the conic Q = Σ2D⁻¹ as sqrt(1 − eps2d·(a + c) + eps2d²·det Q), differentiable through the conics.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor

from . import _C, _torch_impl, ops
from ._validation import check_bool, check_int, validate_rasterization_inputs

# gsplat keywords this CPU rasterizer does not implement, with the one value it accepts (gsplat's default).
_UNSUPPORTED = {
    "sparse_grad": (False, "sparse gradients (COO layout)"),
    "distributed": (False, "multi-GPU distributed rendering"),
    "camera_model": ("pinhole", "camera models other than 'pinhole'"),
}
# Keywords of later gsplat releases (3DGUT, distortion, rolling shutter): accepted only as None/False.
_NEWER_GSPLAT = ("with_ut", "with_eval3d", "radial_coeffs", "tangential_coeffs", "thin_prism_coeffs", "ftheta_coeffs",
                 "rolling_shutter", "viewmats_rs")


def _reject_unsupported(given: dict, extra: dict) -> None:
    for name, (default, what) in _UNSUPPORTED.items():
        value = given[name]
        if not (value == default and type(value) is type(default)):
            raise TypeError(f"{name}={value!r} is an unsupported gsplat feature in geal_splat ({what}); "
                            f"only {name}={default!r} is accepted")
    for name, value in extra.items():
        if name not in _NEWER_GSPLAT:
            raise TypeError(f"rasterization() got an unexpected keyword argument {name!r}")
        if value is not None and value is not False:
            raise TypeError(f"{name} is an unsupported gsplat feature in geal_splat (pinhole cameras without "
                            f"distortion, rolling shutter or unscented transform only)")


def _project_camera_space(means, quats, scales, covars, viewmats, Ks, width, height, eps2d, near_plane, far_plane):
    """ops.project with gradients to viewmats: camera-space centres and covariances by torch ops, then
    the C++ projection with identity cameras (the same math as ops.project, so the same values up to
    float rounding). Shapes as ops.project: [S, N, ...] and [S, C, ...]."""
    S, N, C = means.shape[0], means.shape[1], viewmats.shape[1]
    if covars is None:
        covars = _torch_impl.quat_scale_to_covariance(quats, scales)
    rot, tvec = viewmats[..., :3, :3], viewmats[..., :3, 3]
    means_c = torch.einsum("scij,snj->scni", rot, means) + tvec[:, :, None, :]
    cov_c = rot[:, :, None] @ covars[:, None] @ rot[:, :, None].transpose(-1, -2)
    cov_c = 0.5 * (cov_c + cov_c.transpose(-1, -2))  # symmetric to the last bit
    eye = torch.eye(4, dtype=means.dtype).expand(S * C, 1, 4, 4)
    m2d, con, dep, rad = ops.project(means_c.reshape(S * C, N, 3), None, None, cov_c.reshape(S * C, N, 3, 3), eye,
                                     Ks.reshape(S * C, 1, 3, 3), width, height, eps2d, near_plane, far_plane)
    return m2d.reshape(S, C, N, 2), con.reshape(S, C, N, 3), dep.reshape(S, C, N), rad.reshape(S, C, N, 2)


def _shaped(x: Tensor, shape: tuple) -> Tensor:
    """x.reshape(shape), or x itself when it has that shape already."""
    return x if x.shape == shape else x.reshape(shape)


def antialias_compensation(conics: Tensor, eps2d: float) -> Tensor:
    """sqrt(max(0, det(Σ2D − eps2d·I) / det(Σ2D))) from the conics (a, b, c) of Σ2D⁻¹, differentiably.

    With Q = Σ2D⁻¹: det(Σ2D − εI) / det(Σ2D) = det(I − εQ) = (1 − εa)(1 − εc) − (εb)². In this
    factored form nothing overflows (εQ ≤ I) and small footprints (Σ2D ≈ εI, ratio ≪ 1) keep their
    digits, where the expanded 1 − ε(a + c) + ε²(ac − b²) cancels terms of size 1 down to the ratio.
    A ratio ≤ 0 (a point Gaussian) gives 0 and a zero gradient, not sqrt's infinite slope at 0.

    Args:
        conics: Tensor  # [..., 3]

    Returns:
        Tensor  # [...]
    """
    a, b, c = (eps2d * x for x in conics.unbind(-1))
    ratio = (1.0 - a) * (1.0 - c) - b * b
    positive = ratio > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, ratio, torch.ones_like(ratio))),
                       torch.zeros_like(ratio))


class _Meta(dict):
    """The meta dict. Groups of entries that most renders never read are computed on first access
    (any of a group's keys computes the whole group): gsplat's intersection keys (isect_ids,
    flatten_ids, tiles_per_gauss, isect_offsets) and, when packed, the per-pair rows (batch_ids,
    camera_ids, gaussian_ids, radii, depths, conics, opacities). On 20,000 Gaussians those cost
    about 1 ms per render (int64 divisions, gathers) against 10 ms for the whole fwd+bwd.

    A group is computed with the autograd mode of the render (conics read later under no_grad still
    carry their gradient), and the dict behaves as if every entry were present: ``in``, iteration,
    ``keys``, ``items``, ``values``, ``len``, ``get`` and ``dict(meta)`` see the lazy keys too.
    """

    def __init__(self, lazy_groups, **entries):
        super().__init__(**entries)
        self._grad_enabled = torch.is_grad_enabled()
        self._lazy = {}  # key -> the group's thunk, until computed
        for keys, thunk in lazy_groups:
            for key in keys:
                self._lazy[key] = thunk

    def _compute(self, key):
        thunk = self._lazy[key]
        with torch.set_grad_enabled(self._grad_enabled):
            values = thunk()
        for name in [k for k, t in self._lazy.items() if t is thunk]:
            del self._lazy[name]
        for name, value in values.items():
            if not dict.__contains__(self, name):
                dict.__setitem__(self, name, value)

    def __missing__(self, key):
        if key in self._lazy:
            self._compute(key)
            return dict.__getitem__(self, key)
        raise KeyError(key)

    def __setitem__(self, key, value):
        self._lazy.pop(key, None)  # an assignment replaces a lazy entry
        dict.__setitem__(self, key, value)

    def __delitem__(self, key):
        if key in self._lazy:
            self._compute(key)
        dict.__delitem__(self, key)

    def get(self, key, default=None):
        try:
            return self[key]
        except KeyError:
            return default

    def __contains__(self, key):
        return dict.__contains__(self, key) or key in self._lazy

    def _materialize(self):
        while self._lazy:
            self._compute(next(iter(self._lazy)))

    def __iter__(self):
        return iter(list(dict.keys(self)) + [k for k in self._lazy if not dict.__contains__(self, k)])

    def __len__(self):
        return dict.__len__(self) + sum(1 for k in self._lazy if not dict.__contains__(self, k))

    def keys(self):
        self._materialize()
        return dict.keys(self)

    def items(self):
        self._materialize()
        return dict.items(self)

    def values(self):
        self._materialize()
        return dict.values(self)

    def copy(self):
        self._materialize()
        return dict(dict.items(self))

    def __eq__(self, other):
        self._materialize()
        return dict.__eq__(self, other)

    __hash__ = None

    def __repr__(self):
        self._materialize()
        return dict.__repr__(self)

    def __reduce__(self):  # pickles / deep-copies as a plain dict of every entry
        self._materialize()
        return (dict, (dict(dict.items(self)),))


def _gsplat_intersections(tile_offsets, flat_ids, depths_i, N, tiles_x, tiles_y, batch, C, packed_lut):
    """gsplat's isect_ids, flatten_ids and tiles_per_gauss from geal_splat's tile_offsets / flat_ids."""
    I = tile_offsets.shape[0]
    T = tiles_x * tiles_y
    M = flat_ids.numel()
    entry = torch.arange(M, dtype=torch.int64)
    starts = tile_offsets.reshape(-1)
    tile_global = torch.searchsorted(starts, entry, right=True) - 1  # entries sorted by (image, tile)
    image, tile = tile_global // T, tile_global % T
    dense = image * N + flat_ids.to(torch.int64)
    depth_bits = depths_i.detach().reshape(-1).float()[dense].view(torch.int32).to(torch.int64) & 0xFFFFFFFF
    tile_bits = max(int(T).bit_length(), 1)
    isect_ids = (image << (32 + tile_bits)) | (tile << 32) | depth_bits
    counts = torch.bincount(dense, minlength=I * N).to(torch.int32)
    # gsplat's offsets are int32; int64 only where the intersection count needs it.
    isect_offsets = tile_offsets.to(torch.int64 if M >= 2 ** 31 else torch.int32).reshape(batch + (C, tiles_y, tiles_x))
    if packed_lut is None:
        flatten_ids = dense.to(torch.int32)
        tiles_per_gauss = counts.reshape(batch + (C, N))
    else:
        flatten_ids = packed_lut[dense].to(torch.int32)
        tiles_per_gauss = counts[packed_lut >= 0]
    return {"isect_ids": isect_ids, "flatten_ids": flatten_ids, "tiles_per_gauss": tiles_per_gauss,
            "isect_offsets": isect_offsets}


def rasterization(
    means: Tensor,  # [..., N, 3]
    quats: Optional[Tensor],  # [..., N, 4] (w, x, y, z)
    scales: Optional[Tensor],  # [..., N, 3]
    opacities: Tensor,  # [..., N]
    colors: Optional[Tensor],  # [..., (C,) N, D], SH [..., (C,) N, K, 3], or None in "D" / "ED"
    viewmats: Tensor,  # [..., C, 4, 4]
    Ks: Tensor,  # [..., C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    eps2d: float = 0.3,
    sh_degree: Optional[int] = None,
    packed: bool = True,
    tile_size: int = 16,
    backgrounds: Optional[Tensor] = None,  # [..., C, D]
    render_mode: str = "RGB",
    sparse_grad: bool = False,
    absgrad: bool = False,
    rasterize_mode: str = "classic",
    channel_chunk: int = 32,
    distributed: bool = False,
    camera_model: str = "pinhole",
    segmented: bool = False,
    covars: Optional[Tensor] = None,  # [..., N, 3, 3]
    *,
    topk: int = 0,
    **gsplat_kwargs,
) -> Tuple[Tensor, Tensor, dict]:
    """Renders 3D Gaussians into C cameras per scene (CPU, differentiable), gsplat 1.x's signature.

    Leading dims ``...`` batch independent scenes: B objects, each seen by its own C cameras.
    Pixel (row i, column j) has its centre at (j + 0.5, i + 0.5); compositing follows SPEC §2
    (α = min(0.99, o·exp(−σ)), skip α < 1/255, stop before T·(1−α) < 1e-4). The positional order is
    gsplat's, up to ``covars``; ``topk`` is geal_splat's own and keyword-only.

    Args:
        means: world-space centres.
        quats: rotations (w, x, y, z), normalised inside. Ignored (may be None) when covars is given.
        scales: per-axis standard deviations. Ignored (may be None) when covars is given.
        opacities: in [0, 1]; Gaussians with opacity < 1/255 are culled.
        colors: any D >= 1 channels (colours or features), shared by the C cameras or per camera;
            with ``sh_degree`` SH coefficients [..., (C,) N, K, 3]; None in the modes "D" and "ED".
        viewmats: world-to-camera matrices, OpenCV axes (x right, y down, z forward). Differentiable.
        Ks: pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no gradient, as gsplat).
        width, height: image size in pixels.
        near_plane, far_plane: Gaussians with camera depth outside [near, far] are culled.
        radius_clip: Gaussians whose two screen radii are both <= radius_clip pixels are culled.
        eps2d: added to the diagonal of the 2D covariance.
        sh_degree: when set, colours are max(SH(μ − camera centre) + 0.5, 0) over bands 0..sh_degree
            (at most 3), per camera, differentiable in the coefficients, means and viewmats.
        packed: gsplat's layout of meta: True gives [nnz, ...] tensors over the visible
            (camera, Gaussian) pairs with batch_ids / camera_ids / gaussian_ids; False gives
            [..., C, N, ...]. The render is the same either way.
        tile_size: 8, 16 or 32 pixels per tile side (speed only; the result is the same).
        backgrounds: colour behind the Gaussians, one per camera. The depth channel's background is
            0; not used in the depth-only modes "D" and "ED".
        render_mode: "RGB" (the D channels), "D" (Σ tzᵢαᵢTᵢ), "ED" (expected depth, divided by
            max(alpha, 1e-10)), "RGB+D", "RGB+ED" (the D channels, then depth).
        absgrad: gsplat's AbsGS gradients: after a backward through the render,
            ``meta["means2d"].absgrad`` holds, per Gaussian and camera, the sum over the pixels it
            touches of the absolute value of each pixel's term of dL/dmeans2d, per component (x, y);
            the same layout as meta["means2d"] ([..., C, N, 2], or [nnz, 2] when packed). Computed by
            the backward kernel only when asked (no ``.absgrad`` attribute otherwise).
        sparse_grad, distributed, camera_model: gsplat features not supported here; any value but
            gsplat's default raises TypeError.
        rasterize_mode: "classic", or "antialiased" (opacities times the compensation
            sqrt(det(Σ2D − eps2d·I) / det(Σ2D)) of Mip-Splatting, as gsplat).
        channel_chunk, segmented: accepted for compatibility; no effect (all channels are
            composited in one pass).
        covars: world covariances used instead of quats and scales.
        topk: per-pixel number of largest contributors αᵢTᵢ to report in meta (0: none).

    Returns:
        render_colors: Tensor  # [..., C, H, W, D'] with D' = D, 1 or D + 1 by render_mode
        render_alphas: Tensor  # [..., C, H, W, 1]
        meta: dict under gsplat's names: radii [..., C, N, 2] int32 (per axis ceil(3.33σ); 0 when
            culled, off screen or within radius_clip), means2d [..., C, N, 2] (on the autograd path:
            ``meta["means2d"].retain_grad()`` gives the gradient gsplat's densification reads),
            depths [..., C, N], conics [..., C, N, 3] (a, b, c of Σ2D⁻¹), opacities [..., C, N]
            (times the compensation when antialiased); with packed=True these are [nnz, ...] and
            batch_ids, camera_ids, gaussian_ids [nnz] int64 say which pair each row is (else None).
            Also tile_width, tile_height, isect_offsets int32 [..., C, tile_height, tile_width],
            isect_ids int64 [M] (image << (32 + tile bits) | tile << 32 | float32 depth bits),
            flatten_ids int32 [M] (into [I·N], or into nnz when packed), tiles_per_gauss int32,
            width, height, tile_size, n_batches, n_cameras; geal_splat's own: valid [..., C, N] bool,
            tile_offsets int64 [I, tiles_y, tiles_x] and flat_ids int32 [M] (Gaussian index within its
            image), and when topk > 0 topk_ids [..., C, H, W, K] int32 (Gaussian index, −1 where
            empty) and topk_weights [..., C, H, W, K] (decreasing; ties keep the front-most; not
            differentiable).

    Raises:
        TypeError naming an unsupported gsplat feature; TypeError / ValueError naming the argument for
        wrong types, shapes, dtypes, devices, NaN/Inf.
    """
    _reject_unsupported(dict(sparse_grad=sparse_grad, distributed=distributed, camera_model=camera_model),
                        gsplat_kwargs)
    packed = check_bool(packed, "packed")
    absgrad = check_bool(absgrad, "absgrad")
    check_bool(segmented, "segmented")
    check_int(channel_chunk, "channel_chunk", 1)
    v = validate_rasterization_inputs(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
                                      near_plane, far_plane, eps2d, backgrounds, render_mode, tile_size, topk,
                                      covars, radius_clip, sh_degree, rasterize_mode)
    batch, N, C, D = v["batch"], v["N"], v["C"], v["D"]
    width, height, tile_size, topk = v["width"], v["height"], v["tile_size"], v["topk"]
    S = math.prod(batch)
    I = S * C

    # Reshapes only where the shape changes: each one is a view in the forward and a ViewBackward
    # node in the backward (five of them on the leaves of a single-scene render).
    flat = lambda x, tail: None if x is None else _shaped(x, (S,) + tail)  # noqa: E731
    if covars is not None:
        quats = scales = None
    project = ops.project
    if torch.is_grad_enabled() and viewmats.requires_grad:
        project = _project_camera_space
    means2d, conics, depths, radii = project(
        flat(means, (N, 3)), flat(quats, (N, 4)), flat(scales, (N, 3)), flat(covars, (N, 3, 3)),
        flat(viewmats, (C, 4, 4)), flat(Ks, (C, 3, 3)), width, height, v["eps2d"], v["near_plane"], v["far_plane"])
    if torch.compiler.is_compiling():
        visible = (radii > 0).all(-1)  # [S, C, N]
        if v["radius_clip"] > 0:
            visible &= (radii > v["radius_clip"]).any(-1)
        radii = radii * visible[..., None]  # int32: both radii 0 where not visible
        radii_max, all_visible = radii.amax(-1), None
    else:
        # The same rule in one pass (csrc/visibility.h), with the larger radius intersect_tiles takes
        # and whether every pair is visible: eight small ops were a fifth of a render's fixed cost.
        visible, radii, radii_max, all_visible = _C.visible_radii(radii, v["radius_clip"])

    # Opacities shared by the C cameras ([S, N]) unless antialiased (per camera, [I, N]).
    opa = _shaped(opacities, (S, N))
    if rasterize_mode == "antialiased":
        opa = (opa[:, None, :] * antialias_compensation(conics, v["eps2d"])).reshape(I, N)

    # Colours stay shared by the C cameras of a scene ([S, N, D]) unless given per camera or from SH;
    # the depth channel is composited by the kernel itself (no per-camera copy, no ED pass).
    depth_only = render_mode in ("D", "ED")
    if depth_only:
        col = bg = None
    else:
        if v["sh_degree"] is not None:
            col = _torch_impl.sh_colors(v["sh_degree"], means, colors, viewmats).reshape(I, N, 3)
        else:
            col = _shaped(colors, (I if v["per_camera_colors"] else S, N, D))
        bg = None if backgrounds is None else backgrounds.reshape(I, D)
    dep_i = depths.reshape(I, N)
    depth_channel = dep_i if render_mode != "RGB" else None

    # meta["means2d"] is the tensor the compositing reads (a view of it, or scattered back from the
    # packed rows), so its .grad after backward is the gradient densification strategies use.
    # Gathers and scatters by index_select / index_copy, not advanced indexing: ATen's index and
    # index_put kernels open a parallel region from 3000 elements on, and with another process on
    # the second core each region waits for it (issue 9: 80 ms instead of 3 for scene (b)).
    vis_flat = visible.reshape(I * N)
    lazy_means2d = False
    pair_cell = []  # the visible (image, Gaussian) pairs in image-major order, found on first use

    def visible_pairs():
        if not pair_cell:
            pair_cell.append(vis_flat.nonzero()[:, 0])
        return pair_cell[0]

    if packed:
        needs_rows = (torch.is_grad_enabled() and means2d.requires_grad) or absgrad
        if needs_rows and all_visible:
            # Every pair visible: the packed rows are the [I·N] rows in order, so meta["means2d"] is a
            # view of the projection's output and the compositing reads it directly. The gather and the
            # scatter back (and their two backward nodes) were ~5% of scene (b)'s fwd+bwd (issue 9).
            # Not under torch.compile (all_visible is None there): a branch on the data would break its graph.
            meta_means2d = means2d.reshape(I * N, 2)
            m2d_i = meta_means2d.view(I, N, 2)
        elif needs_rows:
            pair = visible_pairs()
            meta_means2d = means2d.reshape(I * N, 2).index_select(0, pair)
            m2d_i = torch.zeros((I * N, 2), dtype=means2d.dtype).index_copy(0, pair, meta_means2d).reshape(I, N, 2)
        else:
            # No graph to hang a .grad on: the compositing reads the projection's means2d (culled pairs
            # never enter a tile), and meta["means2d"] is gathered only when read.
            m2d_i, lazy_means2d = means2d.reshape(I, N, 2), True
    else:
        meta_means2d = means2d.reshape(batch + (C, N, 2))
        m2d_i = meta_means2d.reshape(I, N, 2)
    con_i = conics.reshape(I, N, 3)

    radii_i = radii_max.reshape(I, N)
    tile_offsets, flat_ids = ops.intersect_tiles(m2d_i, con_i, opa, dep_i, radii_i, width, height, tile_size)

    def on_absgrad(v_abs):  # [I, N, 2] from the backward kernel -> meta["means2d"]'s layout, as gsplat
        meta_means2d.absgrad = (v_abs.reshape(I * N, 2)[visible_pairs()] if packed
                                else v_abs.reshape(meta_means2d.shape))

    render, alphas, topk_ids, topk_weights = ops.rasterize_to_pixels(
        m2d_i, con_i, col, opa, bg, tile_offsets, flat_ids, width, height, tile_size, topk,
        depths=depth_channel, expected_depth=render_mode in ("ED", "RGB+ED"), absgrad=absgrad,
        on_absgrad=on_absgrad)

    img = batch + (C, height, width)
    render = render.reshape(img + (render.shape[-1],))
    alphas = alphas.reshape(img + (1,))
    tiles_y, tiles_x = tile_offsets.shape[1], tile_offsets.shape[2]
    opa_cam = lambda: opa.reshape(S, opa.shape[0] // S, N).expand(S, C, N).reshape(I, N)  # noqa: E731
    lazy_groups = []
    if packed:
        lut_cell = []  # the packed row of each (image, Gaussian), built once for both lazy groups

        def packed_lut():
            if not lut_cell:
                pair = visible_pairs()
                lut_cell.append(torch.full((I * N,), -1, dtype=torch.int64).index_copy_(
                    0, pair, torch.arange(pair.numel())))
            return lut_cell[0]

        def per_pair():
            pair = visible_pairs()
            image_ids, gaussian_ids = torch.floor_divide(pair, N), torch.remainder(pair, N)
            return dict(batch_ids=torch.floor_divide(image_ids, C), camera_ids=torch.remainder(image_ids, C),
                        gaussian_ids=gaussian_ids, radii=radii.reshape(I * N, 2).index_select(0, pair),
                        depths=dep_i.reshape(-1).index_select(0, pair),
                        conics=con_i.reshape(I * N, 3).index_select(0, pair),
                        opacities=opa_cam().reshape(-1).index_select(0, pair))

        lazy_groups.append((("batch_ids", "camera_ids", "gaussian_ids", "radii", "depths", "conics", "opacities"),
                            per_pair))
        if lazy_means2d:
            lazy_groups.append((("means2d",), lambda: {"means2d": m2d_i.reshape(I * N, 2).index_select(0, visible_pairs())}))
        per_pair_now = {}
    else:
        packed_lut = lambda: None  # noqa: E731
        cn = batch + (C, N)
        per_pair_now = dict(batch_ids=None, camera_ids=None, gaussian_ids=None, radii=radii.reshape(cn + (2,)),
                            depths=depths.reshape(cn), conics=conics.reshape(cn + (3,)),
                            opacities=opa_cam().reshape(cn))
    lazy_groups.append((("isect_ids", "flatten_ids", "tiles_per_gauss", "isect_offsets"),
                        lambda: _gsplat_intersections(tile_offsets, flat_ids, dep_i, N, tiles_x, tiles_y, batch, C,
                                                      packed_lut())))
    if not lazy_means2d:
        per_pair_now["means2d"] = meta_means2d
    meta = _Meta(
        lazy_groups,
        **per_pair_now,
        valid=visible.reshape(batch + (C, N)),
        tile_width=tiles_x,
        tile_height=tiles_y,
        tile_offsets=tile_offsets,
        flat_ids=flat_ids,
        width=width,
        height=height,
        tile_size=tile_size,
        n_batches=S,
        n_cameras=C,
    )
    if topk > 0:
        meta["topk_ids"] = topk_ids.reshape(img + (topk,))
        meta["topk_weights"] = topk_weights.reshape(img + (topk,))
    return render, alphas, meta
