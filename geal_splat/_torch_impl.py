"""The dense pure-PyTorch oracle of geal_splat's rasterizer (slow on purpose; for tests and baselines).

This module evaluates SPEC §2's rules literally: every pixel against every Gaussian, no tiles, no
bounding boxes, no hand-written backward. Gradients come from plain autograd. It depends on torch only
and shares no code with the C++ kernels, so that agreement between the two is evidence that both are
right rather than that both share a bug.

The pieces are callable on their own so tests can compare op by op:

- :func:`quat_scale_to_covariance`: unit quaternion (w, x, y, z) and scales -> Σ3D = R S Sᵀ Rᵀ.
- :func:`project_gaussians`: EWA projection -> means2d, depths, conics, radii, validity.
- :func:`composite_dense`: front-to-back alpha compositing of arbitrary channels (+ top-K).
- :func:`spherical_harmonics`, :func:`sh_colors`: gsplat's SH colours (degrees 0..3).
- :func:`rasterization`: the gsplat-compatible entry point, ``geal_splat.rasterization``'s supported
  arguments in gsplat's order (meta always [..., C, N, ...], as with packed=False).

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
# tx/tz is clamped to [−(cx/fx + 0.3·tanx), (W − cx)/fx + 0.3·tanx], tanx = ½W/fx, when building J
# (likewise ty/tz with cy, H, fy): gsplat's rule; ±1.3·tan(half fov) when cx = W/2.
FOV_MARGIN = 0.3
RADIUS_SIGMAS = 3.33  # gsplat's per-axis radius: ceil(3.33·sqrt(Σ2D diagonal))
ED_MIN_ALPHA = 1e-10  # expected depth divides by max(alpha, 1e-10)

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
RASTERIZE_MODES = ("classic", "antialiased")

# Real spherical-harmonics basis constants (degrees 0..3), the convention of 3DGS and gsplat.
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
         1.445305721320277, -0.5900435899266435)
MAX_SH_DEGREE = 3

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
    radius_clip: float = 0.0,
    calc_compensations: bool = False,
) -> dict:
    """EWA projection of 3D Gaussians into every camera (SPEC §2), densely and differentiably.

    Culled Gaussians (tz outside [near, far], det(Σ2D) ≤ 0, or det, conic or 2D mean overflowing
    the dtype; off screen: the box mean2d ± radii misses the image; both radii ≤ radius_clip) get
    ``valid`` False, radii 0 and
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
        ``covars2d`` [..., C, N, 3] (Σ2D's a, b, c), ``radii`` [..., C, N, 2] int32
        (gsplat's per-axis ceil(3.33·sqrt(Σ2D_xx)), ceil(3.33·sqrt(Σ2D_yy)); 0 when culled),
        ``valid`` [..., C, N] bool, and ``compensations`` [..., C, N] (sqrt(det(Σ2D − eps2d·I) /
        det(Σ2D)), clamped at 0; the antialiased mode's opacity factor) when ``calc_compensations``.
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

    # Clamp the direction used by J to the image's tangent range widened by 0.3 x the half-fov
    # tangent on each side, gsplat's rule (far off-screen Gaussians otherwise get absurd
    # footprints); mean2d uses the unclamped direction.
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    ux = torch.minimum(torch.maximum(tx / tz_safe, -(cx / fx + FOV_MARGIN * tan_x)), (width - cx) / fx + FOV_MARGIN * tan_x)
    uy = torch.minimum(torch.maximum(ty / tz_safe, -(cy / fy + FOV_MARGIN * tan_y)), (height - cy) / fy + FOV_MARGIN * tan_y)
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
    with torch.no_grad():
        # gsplat's radii: per axis, from Σ2D's diagonal; 0 off screen (the box misses the image; no
        # pixel centre there gets α ≥ 1/255 when o ≤ 1, as 3.33 > sqrt(2 ln 255)) and when both
        # radii are within radius_clip.
        sd = torch.sqrt(torch.clamp(torch.stack([a, c], dim=-1), min=0.0))
        radii = torch.ceil(RADIUS_SIGMAS * sd)
        radii = torch.where(torch.isfinite(radii), radii, torch.zeros_like(radii))
        m2 = means2d.detach()
        inside = ((m2[..., 0] + radii[..., 0] > 0) & (m2[..., 0] - radii[..., 0] < width)
                  & (m2[..., 1] + radii[..., 1] > 0) & (m2[..., 1] - radii[..., 1] < height))
        big_enough = (radii[..., 0] > radius_clip) | (radii[..., 1] > radius_clip)
        valid = valid & inside & big_enough
        radii = torch.where(valid[..., None], radii, torch.zeros_like(radii)).to(torch.int32)
    # The conic through a matrix inverse: its backward, -Q G Q, stays finite where the conic is,
    # while differentiating c / det goes through 1 / det^2 (Inf in float32 for tiny footprints).
    eye = torch.eye(2, dtype=a.dtype).expand(a.shape + (2, 2))
    cov_safe = torch.where(valid[..., None, None], torch.stack([a, b, b, c], dim=-1).reshape(a.shape + (2, 2)), eye)
    inv = torch.linalg.inv(cov_safe)
    conics = torch.stack([inv[..., 0, 0], inv[..., 0, 1], inv[..., 1, 1]], dim=-1)
    conics = torch.where(valid[..., None], conics, torch.zeros_like(conics))
    means2d = torch.where(valid[..., None], means2d, torch.zeros_like(means2d))

    out = {
        "means2d": means2d,
        "depths": tz,
        "conics": conics,
        "covars2d": torch.stack([a, b, c], dim=-1),
        "radii": radii,
        "valid": valid,
    }
    if calc_compensations:
        # Mip-Splatting's factor for the eps2d dilation: the 2D Gaussian's integral before / after,
        # from Σ2D before the dilation (not a − eps2d: that loses the digits of small footprints).
        det_orig = cov2d[..., 0, 0] * cov2d[..., 1, 1] - b * b
        ratio = det_orig / torch.where(valid, det, torch.ones_like(det))
        ok = valid & (ratio > 0)  # ratio <= 0: 0, with a zero gradient (sqrt's slope at 0 is infinite)
        comp = torch.sqrt(torch.where(ok, ratio, torch.ones_like(ratio)))
        out["compensations"] = torch.where(ok, comp, torch.zeros_like(comp))
    return out


def spherical_harmonics(
    degree: int,
    dirs: Tensor,  # [..., 3], any non-zero length (normalised here)
    coeffs: Tensor,  # [..., K, 3], K >= (degree + 1)^2
) -> Tensor:
    """Colour from real spherical-harmonics coefficients along view directions (3DGS / gsplat basis).

    Bands above ``degree`` are ignored. Differentiable in ``dirs`` and ``coeffs``. The result is the raw
    SH value (gsplat's rasterization then adds 0.5 and clamps at 0).

    Returns:
        Tensor  # [..., 3]
    """
    if not 0 <= degree <= MAX_SH_DEGREE:
        raise ValueError(f"sh_degree must be in 0..{MAX_SH_DEGREE}, got {degree}")
    if coeffs.shape[-2] < (degree + 1) ** 2:
        raise ValueError(f"sh_degree {degree} needs {(degree + 1) ** 2} coefficients, got {coeffs.shape[-2]}")
    out = SH_C0 * coeffs[..., 0, :]
    if degree == 0:
        return out
    norm = dirs.norm(dim=-1, keepdim=True)
    d = dirs / torch.where(norm > 0, norm, torch.ones_like(norm))
    x, y, z = (d[..., i : i + 1] for i in range(3))
    out = out + SH_C1 * (-y * coeffs[..., 1, :] + z * coeffs[..., 2, :] - x * coeffs[..., 3, :])
    if degree == 1:
        return out
    xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
    basis2 = (xy, yz, 2 * zz - xx - yy, xz, xx - yy)
    for k, (cst, b) in enumerate(zip(SH_C2, basis2)):
        out = out + cst * b * coeffs[..., 4 + k, :]
    if degree == 2:
        return out
    basis3 = (y * (3 * xx - yy), xy * z, y * (4 * zz - xx - yy), z * (2 * zz - 3 * xx - 3 * yy), x * (4 * zz - xx - yy),
              z * (xx - yy), x * (xx - 3 * yy))
    for k, (cst, b) in enumerate(zip(SH_C3, basis3)):
        out = out + cst * b * coeffs[..., 9 + k, :]
    return out


def _composite_chunk(pix, means2d, conics, opac, feats, topk):
    """Composite one chunk of pixels against every (sorted, valid) Gaussian of one camera.

    Args:
        pix: Tensor  # [P, 2] pixel centres (x, y)
        means2d: Tensor  # [n, 2] in front-to-back order, or [P, n, 2]: one copy per pixel (whose
            gradient is then each pixel's own term, what absgrad sums)
        conics: Tensor  # [n, 3]
        opac: Tensor  # [n]
        feats: Tensor  # [n, D]
        topk: int

    Returns:
        (out [P, D] without background, T_final [P], topk_weights [P, K], topk_pos [P, K] int64
        positions into the sorted list, -1 where empty)
    """
    d = (means2d if means2d.dim() == 3 else means2d[None, :, :]) - pix[:, None, :]  # [P, n, 2], mean2d − pixel centre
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
    absgrad_hook=None,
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
        absgrad_hook: when given (and means2d requires grad), each chunk composites a per-pixel copy
            of the sorted means and, in backward, calls ``absgrad_hook(image, order, s)`` with
            s [n, 2] = Σ over the chunk's pixels of |that pixel's gradient term| of the means at
            Gaussian indices ``order`` of flattened image ``image`` (plain autograd; no checkpoint).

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
        recompute = need_grad and checkpoint_chunks and n_pix > chunk and absgrad_hook is None
        per_pixel = absgrad_hook is not None and need_grad and g_m2d.requires_grad
        pieces = []
        for start in range(0, n_pix, chunk):
            pix = pix_all[start : start + chunk]
            if n == 0:
                p = pix.shape[0]
                pieces.append((feat.new_zeros(p, n_chan), feat.new_ones(p), feat.new_zeros(p, topk),
                               torch.full((p, topk), -1, dtype=torch.long)))
            elif recompute:
                pieces.append(checkpoint(_composite_chunk, pix, g_m2d, g_con, g_opa, g_feat, topk, use_reentrant=False))
            elif per_pixel:
                m_pp = g_m2d[None].expand(pix.shape[0], n, 2)
                m_pp.register_hook(lambda g, cam=cam, order=order: absgrad_hook(cam, order, g.abs().sum(0)))
                pieces.append(_composite_chunk(pix, m_pp, g_con, g_opa, g_feat, topk))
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


def camera_positions(viewmats: Tensor) -> Tensor:
    """World-space camera centres −Rᵀ·tvec of world-to-camera matrices (differentiable).

    Args:
        viewmats: Tensor  # [..., C, 4, 4]

    Returns:
        Tensor  # [..., C, 3]
    """
    rot = viewmats[..., :3, :3]
    return -(rot.transpose(-1, -2) @ viewmats[..., :3, 3:4])[..., 0]


def sh_colors(sh_degree: int, means: Tensor, colors: Tensor, viewmats: Tensor) -> Tensor:
    """Per-camera colours from SH coefficients, gsplat's rule: max(SH(μ − camera centre) + 0.5, 0).

    Args:
        sh_degree: bands used (0..3).
        means: Tensor  # [..., N, 3]
        colors: Tensor  # [..., N, K, 3] or [..., C, N, K, 3]
        viewmats: Tensor  # [..., C, 4, 4]

    Returns:
        Tensor  # [..., C, N, 3]
    """
    dirs = means[..., None, :, :] - camera_positions(viewmats)[..., :, None, :]  # [..., C, N, 3]
    coeffs = colors if colors.dim() == means.dim() + 2 else colors[..., None, :, :, :]
    sh = spherical_harmonics(sh_degree, dirs, coeffs)
    return torch.clamp_min(sh + 0.5, 0.0).expand(dirs.shape)  # degree 0 does not depend on dirs


def rasterization(
    means: Tensor,  # [..., N, 3]
    quats: Optional[Tensor],  # [..., N, 4] (w, x, y, z)
    scales: Optional[Tensor],  # [..., N, 3]
    opacities: Tensor,  # [..., N]
    colors: Optional[Tensor],  # [..., (C,) N, D] or SH [..., (C,) N, K, 3]; None in "D" / "ED"
    viewmats: Tensor,  # [..., C, 4, 4]
    Ks: Tensor,  # [..., C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    eps2d: float = 0.3,
    sh_degree: Optional[int] = None,
    packed: bool = False,
    tile_size: int = 16,
    backgrounds: Optional[Tensor] = None,  # [..., C, D]
    render_mode: str = "RGB",
    rasterize_mode: str = "classic",
    covars: Optional[Tensor] = None,  # [..., N, 3, 3], replaces quats and scales
    *,
    topk: int = 0,
    checkpoint_chunks: bool = True,
    absgrad: bool = False,
):
    """Dense reference of ``geal_splat.rasterization`` (gsplat's argument order; slow).

    Args:
        means, quats, scales, opacities: the Gaussians; quats are normalised here.
        colors: per-Gaussian channels (any D ≥ 1), shared by cameras or per camera; with
            ``sh_degree`` SH coefficients [..., (C,) N, K, 3]; may be None in "D" and "ED".
        viewmats, Ks: cameras (world-to-camera, OpenCV axes; pinhole intrinsics). Gradients reach
            viewmats by autograd.
        width, height: image size in pixels.
        near_plane, far_plane, eps2d: projection settings (SPEC §2).
        radius_clip: Gaussians whose two radii are both ≤ radius_clip are culled.
        sh_degree: colours from SH bands 0..sh_degree evaluated towards each camera (gsplat:
            max(SH + 0.5, 0)).
        packed: ignored (the oracle's meta is always [..., C, N, ...]).
        tile_size: ignored (the oracle is dense); accepted for signature compatibility.
        backgrounds: colour behind the Gaussians, one per camera; the depth channel's background
            is 0. Not used in the depth-only modes "D" and "ED".
        render_mode: "RGB" (the D channels), "D" (accumulated depth Σ tzᵢαᵢTᵢ), "ED" (expected
            depth, divided by max(alpha, 1e-10)), "RGB+D", "RGB+ED" (channels, then depth).
        rasterize_mode: "classic", or "antialiased" (opacities times the per-camera compensation
            sqrt(det(Σ2D − eps2d·I) / det(Σ2D))).
        covars: optional world-space covariances used instead of quats and scales.
        topk: per-pixel number of top contributors to report in meta.
        checkpoint_chunks: see :func:`composite_dense`.
        absgrad: gsplat's absgrad by plain autograd: after backward, ``meta["means2d"].absgrad``
            [..., C, N, 2] holds per Gaussian and camera Σ over pixels of |each pixel's term of
            dL/dmeans2d| (per-pixel copies of the means; checkpointing is then off).

    Returns:
        (render_colors [..., C, H, W, D'] with D' = D, 1 or D + 1 by mode,
         render_alphas [..., C, H, W, 1],
         meta dict: means2d, depths, conics, radii [..., C, N, 2], valid, opacities (per camera),
         and topk_ids / topk_weights when topk > 0)
    """
    _check(render_mode in RENDER_MODES, f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    _check(rasterize_mode in RASTERIZE_MODES, f"rasterize_mode must be one of {RASTERIZE_MODES}, got {rasterize_mode!r}")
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
    depth_only = render_mode in ("D", "ED")
    if colors is None:
        _check(depth_only, f"colors may be None only in the depth-only modes 'D' and 'ED', not {render_mode!r}")
        colors = means.new_zeros(batch + (n_gauss, 1))
    elif sh_degree is not None:
        _check(colors.dim() in (means.dim() + 1, means.dim() + 2) and colors.shape[-1] == 3
               and colors.shape[:-2] in (batch + (n_gauss,), batch + (n_cam, n_gauss)),
               f"with sh_degree, colors must be [..., N, K, 3] or [..., C, N, K, 3], got {tuple(colors.shape)}")
        colors = sh_colors(int(sh_degree), means, colors, viewmats)
    if colors.dim() == means.dim():
        _check(colors.shape[:-1] == batch + (n_gauss,), f"colors must be [..., N, D] or [..., C, N, D], got {tuple(colors.shape)}")
        colors = colors.unsqueeze(-3).expand(batch + (n_cam,) + colors.shape[-2:])
    else:
        _check(colors.dim() == means.dim() + 1 and colors.shape[:-1] == batch + (n_cam, n_gauss),
               f"colors must be [..., N, D] or [..., C, N, D], got {tuple(colors.shape)}")
    n_chan = colors.shape[-1]
    _check(n_chan >= 1, "colors must have at least one channel")

    proj = project_gaussians(means, covars, viewmats, Ks, int(width), int(height), near_plane, far_plane, eps2d,
                             radius_clip=radius_clip, calc_compensations=rasterize_mode == "antialiased")
    opac_cam = opacities.unsqueeze(-2).expand(batch + (n_cam, n_gauss))
    if rasterize_mode == "antialiased":
        opac_cam = opac_cam * proj["compensations"]
    depth = proj["depths"][..., None]  # [..., C, N, 1]
    if depth_only:
        feats, bg = depth, None
    elif render_mode == "RGB":
        feats, bg = colors, backgrounds
    else:
        feats = torch.cat([colors, depth.to(colors.dtype)], dim=-1)
        bg = None if backgrounds is None else torch.cat([backgrounds, torch.zeros_like(backgrounds[..., :1])], dim=-1)
    if bg is not None:
        _check(bg.shape == batch + (n_cam, feats.shape[-1]),
               f"backgrounds must be {tuple(batch + (n_cam, n_chan))}, got {tuple(backgrounds.shape)}")

    hook = None
    if absgrad:
        target = proj["means2d"]
        acc = torch.zeros(target.shape, dtype=target.dtype).reshape(-1, n_gauss, 2)

        def hook(image, order, s):  # accumulates chunk by chunk; the attribute is the running sum
            acc[image].index_add_(0, order, s)
            target.absgrad = acc.reshape(target.shape)

    comp = composite_dense(proj["means2d"], proj["conics"], proj["depths"], proj["valid"], opac_cam, feats,
                           int(width), int(height), bg, int(topk), checkpoint_chunks, absgrad_hook=hook)
    render, alphas = comp["colors"], comp["alphas"]
    if render_mode in ("ED", "RGB+ED"):
        expected = render[..., -1:] / torch.clamp(alphas, min=ED_MIN_ALPHA)
        render = torch.cat([render[..., :-1], expected], dim=-1)

    meta = {k: proj[k] for k in ("means2d", "depths", "conics", "radii", "valid")}
    meta.update(opacities=opac_cam, width=int(width), height=int(height), n_cameras=n_cam, tile_size=tile_size)
    if topk > 0:
        meta["topk_ids"] = comp["topk_ids"]
        meta["topk_weights"] = comp["topk_weights"]
    return render, alphas, meta
