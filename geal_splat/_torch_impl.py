"""The dense pure-PyTorch oracle of geal_splat's rasterizer (slow on purpose; for tests and baselines).

This module evaluates SPEC §2's rules literally: every pixel against every Gaussian, no tiles, no
bounding boxes, no hand-written backward. Gradients come from plain autograd. It depends on torch only
and shares no code with the C++ kernels, so that agreement between the two is evidence that both are
right rather than that both share a bug.

The pieces are callable on their own so tests can compare op by op:

- :func:`quat_scale_to_covariance`: unit quaternion (w, x, y, z) and scales -> Σ3D = R S Sᵀ Rᵀ.
- :func:`project_gaussians`: EWA projection -> means2d, depths, conics, radii, validity.
- :func:`composite_dense`: front-to-back alpha compositing of arbitrary channels (+ top-K).
- :func:`rasterization`: the gsplat-compatible entry point, same signature and outputs as
  ``geal_splat.rasterization``.

Memory stays bounded: compositing runs over chunks of pixels, and when gradients are needed each
chunk is wrapped in ``torch.utils.checkpoint`` so that autograd keeps only the chunk's inputs and
recomputes the [pixels, Gaussians] intermediates during backward.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

# SPEC §2 constants.
ALPHA_MAX = 0.99  # α = min(0.99, o·exp(−σ))
ALPHA_MIN = 1.0 / 255.0  # a Gaussian with α < 1/255 at a pixel is skipped there
T_MIN = 1e-4  # the pixel stops before a Gaussian when T·(1−α) < 1e-4
FOV_CLAMP = 1.3  # tx/tz, ty/tz are clamped to ±1.3·tan(half fov) when building J
ED_MIN_ALPHA = 1e-10  # expected depth divides by max(alpha, 1e-10)

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")

# covars are accepted when symmetric positive semi-definite within this relative tolerance.
COVARIANCE_TOLERANCE = 1e-5

# Upper bound on elements of one [pixels, Gaussians] intermediate; the chunk size follows from it.
_CHUNK_ELEMENTS = 1 << 21


def quat_scale_to_covariance(quats: Tensor, scales: Tensor) -> Tensor:
    """Σ3D = R S Sᵀ Rᵀ from quaternions (w, x, y, z; normalised here) and per-axis scales.

    Args:
        quats: Tensor  # [..., N, 4] (w, x, y, z), any norm (zero: the identity rotation)
        scales: Tensor  # [..., N, 3]

    Returns:
        Tensor  # [..., N, 3, 3] symmetric covariance
    """
    # A zero quaternion stays zero (as gsplat's normalise leaves it), which makes R the identity.
    norm = quats.norm(dim=-1, keepdim=True)
    q = torch.where(norm > 0, quats / torch.where(norm > 0, norm, torch.ones_like(norm)), torch.zeros_like(quats))
    w, x, y, z = q.unbind(-1)
    rot = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))
    m = rot * scales[..., None, :]  # R S: column k of R scaled by s_k
    return m @ m.transpose(-1, -2)


def bad_covariances(covars: Tensor, tol: float = None) -> Tensor:
    """Which [..., 3, 3] matrices are not symmetric positive semi-definite within a relative tolerance.

    SPEC-style rule shared with the kernel (implemented separately there): with s the largest
    |diagonal| of a matrix, the off-diagonal pairs differ by at most tol·s, and the symmetrised
    matrix has every principal minor of order k (diagonal, 2x2 minors, determinant) >= −tol·s^k.

    Returns:
        Tensor  # [...] bool, True where the matrix is rejected
    """
    tol = COVARIANCE_TOLERANCE if tol is None else tol
    m = covars.detach().double()
    s = m.diagonal(dim1=-2, dim2=-1).abs().amax(-1)
    ts = tol * s
    asym = (m - m.transpose(-1, -2)).abs().amax((-1, -2))
    sym = 0.5 * (m + m.transpose(-1, -2))
    diag = sym.diagonal(dim1=-2, dim2=-1)
    minors2 = torch.stack([sym[..., 0, 0] * sym[..., 1, 1] - sym[..., 0, 1] ** 2,
                           sym[..., 0, 0] * sym[..., 2, 2] - sym[..., 0, 2] ** 2,
                           sym[..., 1, 1] * sym[..., 2, 2] - sym[..., 1, 2] ** 2], dim=-1)
    ok = (asym <= ts) & (diag >= -ts[..., None]).all(-1) & (minors2 >= -(ts * s)[..., None]).all(-1)
    ok &= torch.linalg.det(sym) >= -ts * s * s
    return ~ok


def project_gaussians(
    means: Tensor,  # [..., N, 3]
    covars: Tensor,  # [..., N, 3, 3]
    viewmats: Tensor,  # [..., C, 4, 4]
    Ks: Tensor,  # [..., C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
) -> dict:
    """EWA projection of 3D Gaussians into every camera (SPEC §2), densely and differentiably.

    Culled Gaussians (tz outside [near, far], det(Σ2D) ≤ 0, or det, conic or 2D mean overflowing
    the dtype) get ``valid`` False, radius 0 and
    zero means2d / conics; their computations use safe placeholder values so no NaN reaches autograd.

    Args:
        means: world-space centres.
        covars: world-space covariances (see :func:`quat_scale_to_covariance`).
        viewmats: world-to-camera matrices, OpenCV axes (x right, y down, z forward).
        Ks: pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
        width, height: image size in pixels (sets the field of view used by J's clamp).
        near_plane, far_plane: depth culling planes.
        eps2d: added to the diagonal of Σ2D.

    Returns:
        dict with
        ``means2d`` [..., C, N, 2], ``depths`` [..., C, N] (camera tz, also for culled ones),
        ``conics`` [..., C, N, 3] (upper triangle a, b, c of Σ2D⁻¹ = [[a, b], [b, c]]),
        ``covars2d`` [..., C, N, 3] (Σ2D's a, b, c), ``radii`` [..., C, N] int32
        (ceil of 3·sqrt(largest eigenvalue of Σ2D), 0 when culled), ``valid`` [..., C, N] bool.
    """
    rot_w = viewmats[..., :3, :3]  # [..., C, 3, 3]
    tvec = viewmats[..., :3, 3]  # [..., C, 3]
    # t = W μ + tvec for every (camera, Gaussian).
    t = torch.einsum("...cij,...nj->...cni", rot_w, means) + tvec[..., :, None, :]  # [..., C, N, 3]
    tx, ty, tz = t.unbind(-1)
    depth_ok = (tz >= near_plane) & (tz <= far_plane)
    tz_safe = torch.where(depth_ok, tz, torch.ones_like(tz))

    fx = Ks[..., 0, 0][..., None]  # [..., C, 1]
    fy = Ks[..., 1, 1][..., None]
    cx = Ks[..., 0, 2][..., None]
    cy = Ks[..., 1, 2][..., None]

    # Clamp the direction used by J to 1.3 x the half-fov tangent (far off-screen Gaussians
    # otherwise get absurd footprints); mean2d uses the unclamped direction.
    lim_x = FOV_CLAMP * (0.5 * width) / fx
    lim_y = FOV_CLAMP * (0.5 * height) / fy
    ux = torch.minimum(torch.maximum(tx / tz_safe, -lim_x), lim_x)
    uy = torch.minimum(torch.maximum(ty / tz_safe, -lim_y), lim_y)
    zero = torch.zeros_like(tz_safe)
    jac = torch.stack(
        [fx / tz_safe, zero, -fx * ux / tz_safe, zero, fy / tz_safe, -fy * uy / tz_safe], dim=-1
    ).reshape(t.shape[:-1] + (2, 3))  # [..., C, N, 2, 3]

    cov_cam = rot_w[..., :, None, :, :] @ covars[..., None, :, :, :] @ rot_w[..., :, None, :, :].transpose(-1, -2)
    cov2d = jac @ cov_cam @ jac.transpose(-1, -2)  # [..., C, N, 2, 2]
    a = cov2d[..., 0, 0] + eps2d
    b = 0.5 * (cov2d[..., 0, 1] + cov2d[..., 1, 0])
    c = cov2d[..., 1, 1] + eps2d
    det = a * c - b * b
    means2d = torch.stack([fx * tx / tz_safe + cx, fy * ty / tz_safe + cy], dim=-1)
    # SPEC §2 culls det <= 0; a footprint that overflows the dtype (det, conic or 2D mean not finite,
    # e.g. eps2d = 1e30 or a focal length of 1e13 in float32) is culled too, as the kernel does.
    with torch.no_grad():
        finite = torch.isfinite(det) & torch.isfinite(means2d).all(-1)
        finite &= torch.isfinite(torch.stack([c / det, -b / det, a / det], dim=-1)).all(-1)
    valid = depth_ok & (det > 0) & finite
    # The conic through a matrix inverse: its backward, -Q G Q, stays finite where the conic is,
    # while differentiating c / det goes through 1 / det^2 (Inf in float32 for tiny footprints).
    eye = torch.eye(2, dtype=a.dtype).expand(a.shape + (2, 2))
    cov_safe = torch.where(valid[..., None, None], torch.stack([a, b, b, c], dim=-1).reshape(a.shape + (2, 2)), eye)
    inv = torch.linalg.inv(cov_safe)
    conics = torch.stack([inv[..., 0, 0], inv[..., 0, 1], inv[..., 1, 1]], dim=-1)
    conics = torch.where(valid[..., None], conics, torch.zeros_like(conics))
    means2d = torch.where(valid[..., None], means2d, torch.zeros_like(means2d))

    with torch.no_grad():
        half_trace = 0.5 * (a + c)
        lam_max = half_trace + torch.sqrt(torch.clamp(half_trace * half_trace - det, min=0.0))
        radii = torch.ceil(3.0 * torch.sqrt(torch.clamp(lam_max, min=0.0)))
        radii = torch.where(valid, radii, torch.zeros_like(radii)).to(torch.int32)

    return {
        "means2d": means2d,
        "depths": tz,
        "conics": conics,
        "covars2d": torch.stack([a, b, c], dim=-1),
        "radii": radii,
        "valid": valid,
    }


def _composite_chunk(pix, means2d, conics, opac, feats, topk):
    """Composite one chunk of pixels against every (sorted, valid) Gaussian of one camera.

    Args:
        pix: Tensor  # [P, 2] pixel centres (x, y)
        means2d: Tensor  # [n, 2] in front-to-back order
        conics: Tensor  # [n, 3]
        opac: Tensor  # [n]
        feats: Tensor  # [n, D]
        topk: int

    Returns:
        (out [P, D] without background, T_final [P], topk_weights [P, K], topk_pos [P, K] int64
        positions into the sorted list, -1 where empty)
    """
    d = means2d[None, :, :] - pix[:, None, :]  # [P, n, 2], d = mean2d − pixel centre
    dx, dy = d[..., 0], d[..., 1]
    sigma = 0.5 * (conics[:, 0] * dx * dx + conics[:, 2] * dy * dy) + conics[:, 1] * dx * dy
    alpha = torch.clamp(opac * torch.exp(-sigma), max=ALPHA_MAX)
    alpha = torch.where(alpha < ALPHA_MIN, torch.zeros_like(alpha), alpha)  # skipped: no effect on T
    t_incl = torch.cumprod(1.0 - alpha, dim=-1)  # T after each Gaussian (skipped ones keep T)
    # Gaussian i is blended iff T_incl_i ≥ 1e-4; T_incl is non-increasing, so this is exactly
    # "stop before the first Gaussian with T·(1−α) < 1e-4".
    kept = t_incl >= T_MIN
    t_excl = torch.cat([torch.ones_like(t_incl[:, :1]), t_incl[:, :-1]], dim=-1)
    weights = torch.where(kept, alpha * t_excl, torch.zeros_like(alpha))  # αᵢ Tᵢ
    t_final = torch.prod(torch.where(kept, 1.0 - alpha, torch.ones_like(alpha)), dim=-1)
    out = weights @ feats
    if topk > 0:
        k = min(topk, weights.shape[1])
        # Stable descending sort: equal weights keep front-to-back order (the front-most first).
        w_sorted, pos = torch.sort(weights, dim=-1, descending=True, stable=True)
        w_top, pos_top = w_sorted[:, :k], pos[:, :k]
        empty = w_top <= 0
        w_top = torch.where(empty, torch.zeros_like(w_top), w_top)
        pos_top = torch.where(empty, torch.full_like(pos_top, -1), pos_top)
        if k < topk:
            w_top = torch.cat([w_top, w_top.new_zeros(w_top.shape[0], topk - k)], dim=-1)
            pos_top = torch.cat([pos_top, pos_top.new_full((pos_top.shape[0], topk - k), -1)], dim=-1)
    else:
        w_top = out.new_zeros(out.shape[0], 0)
        pos_top = torch.zeros(out.shape[0], 0, dtype=torch.long)
    return out, t_final, w_top, pos_top


def composite_dense(
    means2d: Tensor,  # [..., C, N, 2]
    conics: Tensor,  # [..., C, N, 3]
    depths: Tensor,  # [..., C, N]
    valid: Tensor,  # [..., C, N] bool
    opacities: Tensor,  # [..., N] or [..., C, N]
    features: Tensor,  # [..., C, N, D]
    width: int,
    height: int,
    backgrounds: Optional[Tensor] = None,  # [..., C, D]
    topk: int = 0,
    checkpoint_chunks: bool = True,
) -> dict:
    """Front-to-back alpha compositing of D channels at every pixel against every valid Gaussian.

    Order is increasing depth, ties by Gaussian index (a stable sort). Pixel (row i, column j) has
    its centre at (j + 0.5, i + 0.5).

    Args:
        means2d, conics, depths, valid: outputs of :func:`project_gaussians`.
        opacities: per Gaussian (shared by cameras) or per camera.
        features: the channels to blend (colours, features, and depth when a depth mode asks).
        width, height: image size.
        backgrounds: added as T_final · background; None means zero.
        topk: number of top contributors per pixel to return (0: none).
        checkpoint_chunks: when the image needs several chunks, recompute each in backward instead
            of storing its [pixels, Gaussians] intermediates.

    Returns:
        dict with ``colors`` [..., C, H, W, D], ``alphas`` [..., C, H, W, 1] (= 1 − T_final),
        ``topk_ids`` [..., C, H, W, K] int32 (Gaussian index, −1 where empty) and
        ``topk_weights`` [..., C, H, W, K] (αᵢTᵢ in decreasing order, 0 where empty).
    """
    lead = means2d.shape[:-2]  # (..., C)
    n_gauss = means2d.shape[-2]
    n_chan = features.shape[-1]
    dtype = means2d.dtype
    if opacities.dim() == means2d.dim() - 2:  # shared by cameras: [..., N] -> [..., C, N]
        opacities = opacities.unsqueeze(-2).expand(lead + (n_gauss,))
    n_img = math.prod(lead)
    flat = lambda x, tail: x.reshape((n_img,) + tail)  # noqa: E731  (not -1: ambiguous when N = 0)
    m2d, con, dep, val = flat(means2d, (n_gauss, 2)), flat(conics, (n_gauss, 3)), flat(depths, (n_gauss,)), flat(valid, (n_gauss,))
    opa, feat = flat(opacities, (n_gauss,)), flat(features, (n_gauss, n_chan))
    bg = None if backgrounds is None else flat(backgrounds, (n_chan,))

    rows = torch.arange(height, dtype=dtype) + 0.5
    cols = torch.arange(width, dtype=dtype) + 0.5
    pix_all = torch.stack(torch.meshgrid(cols, rows, indexing="xy"), dim=-1).reshape(-1, 2)  # [(i, j)] -> (x, y)
    n_pix = pix_all.shape[0]
    need_grad = torch.is_grad_enabled() and any(
        x.requires_grad for x in (m2d, con, opa, feat) + (() if bg is None else (bg,))
    )

    colors_out, alphas_out, ids_out, wts_out = [], [], [], []
    for cam in range(m2d.shape[0]):
        key = torch.where(val[cam], dep[cam].detach(), torch.full_like(dep[cam].detach(), math.inf))
        order = torch.sort(key, stable=True).indices[: int(val[cam].sum())]
        g_m2d, g_con, g_opa, g_feat = m2d[cam][order], con[cam][order], opa[cam][order], feat[cam][order]
        n = order.numel()
        chunk = max(1, _CHUNK_ELEMENTS // max(n, n_chan, 1))
        # One chunk is already within the memory bound: checkpointing it would only cost time.
        recompute = need_grad and checkpoint_chunks and n_pix > chunk
        pieces = []
        for start in range(0, n_pix, chunk):
            pix = pix_all[start : start + chunk]
            if n == 0:
                p = pix.shape[0]
                pieces.append((feat.new_zeros(p, n_chan), feat.new_ones(p), feat.new_zeros(p, topk),
                               torch.full((p, topk), -1, dtype=torch.long)))
            elif recompute:
                pieces.append(checkpoint(_composite_chunk, pix, g_m2d, g_con, g_opa, g_feat, topk, use_reentrant=False))
            else:
                pieces.append(_composite_chunk(pix, g_m2d, g_con, g_opa, g_feat, topk))
        out = torch.cat([p[0] for p in pieces])
        t_final = torch.cat([p[1] for p in pieces])
        if bg is not None:
            out = out + t_final[:, None] * bg[cam]
        colors_out.append(out.reshape(height, width, n_chan))
        alphas_out.append((1.0 - t_final).reshape(height, width, 1))
        pos = torch.cat([p[3] for p in pieces])
        ids = torch.where(pos >= 0, order[pos.clamp(min=0)] if n > 0 else pos, torch.full_like(pos, -1))
        ids_out.append(ids.to(torch.int32).reshape(height, width, topk))
        wts_out.append(torch.cat([p[2] for p in pieces]).reshape(height, width, topk))

    shape = lambda xs, tail: torch.stack(xs).reshape(lead + tail)  # noqa: E731
    return {
        "colors": shape(colors_out, (height, width, n_chan)),
        "alphas": shape(alphas_out, (height, width, 1)),
        "topk_ids": shape(ids_out, (height, width, topk)),
        "topk_weights": shape(wts_out, (height, width, topk)),
    }


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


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
    covars: Optional[Tensor] = None,  # [..., N, 3, 3], replaces quats and scales
    checkpoint_chunks: bool = True,
):
    """Dense reference of ``geal_splat.rasterization`` (same signature, same outputs; slow).

    Args:
        means, quats, scales, opacities: the Gaussians; quats are normalised here.
        colors: per-Gaussian channels (any D ≥ 1), shared by cameras or per camera.
        viewmats, Ks: cameras (world-to-camera, OpenCV axes; pinhole intrinsics).
        width, height: image size in pixels.
        near_plane, far_plane, eps2d: projection settings (SPEC §2).
        backgrounds: colour behind the Gaussians, one per camera; the depth channel's background
            is 0. Not used in the depth-only modes "D" and "ED".
        render_mode: "RGB" (the D channels), "D" (accumulated depth Σ tzᵢαᵢTᵢ), "ED" (expected
            depth, divided by max(alpha, 1e-10)), "RGB+D", "RGB+ED" (channels, then depth).
        tile_size: ignored (the oracle is dense); accepted for signature compatibility.
        topk: per-pixel number of top contributors to report in meta.
        covars: optional world-space covariances used instead of quats and scales.
        checkpoint_chunks: see :func:`composite_dense`.

    Returns:
        (render_colors [..., C, H, W, D'] with D' = D, 1 or D + 1 by mode,
         render_alphas [..., C, H, W, 1],
         meta dict: means2d, depths, conics, radii, valid, and topk_ids / topk_weights when topk > 0)
    """
    _check(render_mode in RENDER_MODES, f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    _check(means.dim() >= 2 and means.shape[-1] == 3, f"means must be [..., N, 3], got {tuple(means.shape)}")
    batch = means.shape[:-2]
    n_gauss = means.shape[-2]
    _check(viewmats.shape[:-3] == batch and viewmats.shape[-2:] == (4, 4),
           f"viewmats must be [..., C, 4, 4] with batch {tuple(batch)}, got {tuple(viewmats.shape)}")
    n_cam = viewmats.shape[-3]
    _check(Ks.shape == batch + (n_cam, 3, 3), f"Ks must be {tuple(batch + (n_cam, 3, 3))}, got {tuple(Ks.shape)}")
    _check(opacities.shape == batch + (n_gauss,), f"opacities must be {tuple(batch + (n_gauss,))}, got {tuple(opacities.shape)}")
    _check(int(width) > 0 and int(height) > 0, f"width and height must be positive, got {width}x{height}")
    _check(int(topk) >= 0, f"topk must be >= 0, got {topk}")
    if covars is None:
        _check(quats is not None and scales is not None, "give quats and scales, or covars")
        _check(quats.shape == batch + (n_gauss, 4), f"quats must be {tuple(batch + (n_gauss, 4))}, got {tuple(quats.shape)}")
        _check(scales.shape == batch + (n_gauss, 3), f"scales must be {tuple(batch + (n_gauss, 3))}, got {tuple(scales.shape)}")
        covars = quat_scale_to_covariance(quats, scales)
    else:
        _check(covars.shape == batch + (n_gauss, 3, 3), f"covars must be {tuple(batch + (n_gauss, 3, 3))}, got {tuple(covars.shape)}")
        bad = bad_covariances(covars).reshape(-1)
        if bad.any():
            raise ValueError(f"covars must hold symmetric positive semi-definite 3x3 matrices (relative tolerance "
                             f"{COVARIANCE_TOLERANCE:g}); matrix {int(bad.nonzero()[0, 0])} (flat index over the "
                             f"leading dims) is not")
    if colors.dim() == means.dim():
        _check(colors.shape[:-1] == batch + (n_gauss,), f"colors must be [..., N, D] or [..., C, N, D], got {tuple(colors.shape)}")
        colors = colors.unsqueeze(-3).expand(batch + (n_cam,) + colors.shape[-2:])
    else:
        _check(colors.dim() == means.dim() + 1 and colors.shape[:-1] == batch + (n_cam, n_gauss),
               f"colors must be [..., N, D] or [..., C, N, D], got {tuple(colors.shape)}")
    n_chan = colors.shape[-1]
    _check(n_chan >= 1, "colors must have at least one channel")

    proj = project_gaussians(means, covars, viewmats, Ks, int(width), int(height), near_plane, far_plane, eps2d)
    depth = proj["depths"][..., None]  # [..., C, N, 1]
    if render_mode in ("D", "ED"):
        feats, bg = depth, None
    elif render_mode == "RGB":
        feats, bg = colors, backgrounds
    else:
        feats = torch.cat([colors, depth.to(colors.dtype)], dim=-1)
        bg = None if backgrounds is None else torch.cat([backgrounds, torch.zeros_like(backgrounds[..., :1])], dim=-1)
    if bg is not None:
        _check(bg.shape == batch + (n_cam, feats.shape[-1]),
               f"backgrounds must be {tuple(batch + (n_cam, n_chan))}, got {tuple(backgrounds.shape)}")

    comp = composite_dense(proj["means2d"], proj["conics"], proj["depths"], proj["valid"], opacities, feats,
                           int(width), int(height), bg, int(topk), checkpoint_chunks)
    render, alphas = comp["colors"], comp["alphas"]
    if render_mode in ("ED", "RGB+ED"):
        expected = render[..., -1:] / torch.clamp(alphas, min=ED_MIN_ALPHA)
        render = torch.cat([render[..., :-1], expected], dim=-1)

    meta = {k: proj[k] for k in ("means2d", "depths", "conics", "radii", "valid")}
    meta.update(width=int(width), height=int(height), n_cameras=n_cam, tile_size=tile_size)
    if topk > 0:
        meta["topk_ids"] = comp["topk_ids"]
        meta["topk_weights"] = comp["topk_weights"]
    return render, alphas, meta
