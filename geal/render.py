"""Point clouds to 2D with Gaussian splatting: GEAL's rendering configuration (SPEC §3).

This is the one room of ``geal`` that calls the rasterizer (``geal_splat.rasterization``). Every
function takes a batch of clouds ``points [B, N, 3]`` in any scale and normalises it internally
(centroid subtracted, divided by the largest norm, times 0.5), and renders all B objects × 12
views in ONE rasterizer call (leading batch dimension).

Conventions (decided here, checked by tests/geal/test_render.py):

- World axes: y is up (PIAD and LASO clouds are y-up) and **+z is the front**: the "front" camera
  (azimuth 0, elevation 0) sits on +z looking towards −z. Camera centres follow the usual spherical
  rule (PyTorch3D's ``look_at_view_transform``): C = r·(cos e · sin a, sin e, cos e · cos a), so
  azimuth 90° is on +x ("right side" — the viewer's right when facing the front), −90° on −x
  ("left side"), ±180° on −z ("rear"), elevation +89° is above the object ("top", it sees +y) and
  −89° below ("bottom"). In every view image up is world up (as far as the view allows) and image
  right is the viewer's right, i.e. no mirroring.
- Cameras: world-to-camera ``viewmats`` in OpenCV axes (x right, y down, z forward), radius 1.6,
  vertical field of view 49.1°, 112 × 112 pixels, fx = fy = 56 / tan(24.55°) ≈ 122.6, principal
  point at the image centre (56, 56).
- Background: renders are composited over black (0). In ``render_depth_images`` the viridis colour
  of each pixel is multiplied by its coverage alpha (i.e. composited over black, anti-aliased
  edges), so after ImageNet normalisation the background is (0 − mean) / std =
  (−2.118, −2.036, −1.804) per channel — the normalised value of a black pixel.
- ``map_to_points``: points that no pixel's top-K list contains get 0 (and total weight 0, which
  ``return_weights=True`` reports so callers can tell unseen points apart).
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
from typing import List

import torch
from torch import Tensor

import geal_splat

NUM_VIEWS = 12
IMAGE_SIZE = 112
CAMERA_RADIUS = 1.6
FOV_Y_DEGREES = 49.1
OPACITY = 0.8
SIGMA_NEIGHBOURS = 3
SIGMA_EXPONENT = 0.55
MIN_SIGMA = 1e-6  # duplicated points have zero neighbour distance; keep their scales positive
NORMALIZED_RADIUS = 0.5
COVERAGE_THRESHOLD = 0.5  # alpha from which a pixel's depth counts towards the per-object min/max
DEFAULT_TOPK = 8  # contributors per pixel that map_to_points scatters back to
# Views in prompt order: (name, azimuth, elevation) in degrees (SPEC §3).
VIEWS = (
    ("rear", -180.0, 0.0),
    ("left rear", -135.0, 0.0),
    ("left side", -90.0, 0.0),
    ("left front", -45.0, 0.0),
    ("front", 0.0, 0.0),
    ("right front", 45.0, 0.0),
    ("right side", 90.0, 0.0),
    ("right rear", 135.0, 0.0),
    ("bottom", 0.0, -89.0),
    ("lower diagonal", 0.0, -45.0),
    ("upper diagonal", 0.0, 45.0),
    ("top", 0.0, 89.0),
)
VIEW_NAMES = tuple(name for name, _, _ in VIEWS)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_KNN_CHUNK_ELEMENTS = 1 << 24  # distance-matrix entries per chunk (64 MB in float32)


@dataclasses.dataclass
class CameraRig:
    """The 12 cameras GEAL renders every object from.

    Attributes:
        viewmats: Tensor [12, 4, 4], world-to-camera, OpenCV axes.
        Ks: Tensor [12, 3, 3], pinhole intrinsics.
        width: image width in pixels (112).
        height: image height in pixels (112).
        view_names: the 12 view names in order (for the 2D prompts).
        centers: Tensor [12, 3], camera centres in world coordinates.
    """

    viewmats: Tensor
    Ks: Tensor
    width: int
    height: int
    view_names: List[str]
    centers: Tensor


def camera_rig(dtype: torch.dtype = torch.float32, device=None, image_size: int = IMAGE_SIZE) -> CameraRig:
    """The 12-view rig of SPEC §3 (radius 1.6, looking at the origin, fovy 49.1°, 112 × 112).

    Args:
        dtype: floating dtype of the matrices.
        device: device of the matrices.
        image_size: image width = height in pixels; GEAL uses 112 (larger sizes are for pictures:
            the field of view stays 49.1°, the focal length scales with the size).

    Returns:
        CameraRig.
    """
    viewmats, centers = [], []
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    for _, azimuth, elevation in VIEWS:
        a, e = math.radians(azimuth), math.radians(elevation)
        center = CAMERA_RADIUS * torch.tensor(
            [math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)], dtype=torch.float64
        )
        forward = -center / center.norm()  # camera +z: towards the origin
        right = torch.linalg.cross(forward, up)  # camera +x
        right = right / right.norm()
        down = torch.linalg.cross(forward, right)  # camera +y (OpenCV: y down)
        rotation = torch.stack([right, down, forward])  # rows: camera axes in world coordinates
        viewmat = torch.eye(4, dtype=torch.float64)
        viewmat[:3, :3] = rotation
        viewmat[:3, 3] = -rotation @ center
        viewmats.append(viewmat)
        centers.append(center)
    if int(image_size) < 1:
        raise ValueError(f"image_size must be a positive number of pixels, got {image_size}")
    size = int(image_size)
    focal = (size / 2) / math.tan(math.radians(FOV_Y_DEGREES) / 2)
    K = torch.tensor([[focal, 0.0, size / 2], [0.0, focal, size / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return CameraRig(
        viewmats=torch.stack(viewmats).to(dtype=dtype, device=device),
        Ks=K.expand(NUM_VIEWS, 3, 3).clone().to(dtype=dtype, device=device),
        width=size,
        height=size,
        view_names=list(VIEW_NAMES),
        centers=torch.stack(centers).to(dtype=dtype, device=device),
    )


def normalize_points(points: Tensor) -> Tensor:
    """Centre each cloud, divide by its largest norm, multiply by 0.5 (SPEC §3).

    Args:
        points: Tensor [B, N, 3].

    Returns:
        Tensor [B, N, 3] (float32 unless a float64 input), every cloud inside the ball of radius 0.5.
    """
    points = _check_points(points)
    centred = points - points.mean(dim=1, keepdim=True)
    radius = centred.norm(dim=2).amax(dim=1).clamp_min(1e-12)
    return centred / radius[:, None, None] * NORMALIZED_RADIUS


class _SigmaCache:
    """σ of the clouds seen lately, by the bytes of the normalised cloud.

    Training renders the same clouds every epoch (CAM splats each batch); their σ needs a k-NN over
    all point pairs, the largest question-free cost of CAM after the rasterizer. A cloud is keyed by
    a hash of its exact bytes, so a hit returns exactly what the computation would.
    """

    def __init__(self, max_clouds: int = 4096):
        self.max_clouds = max_clouds
        self.entries: "collections.OrderedDict[bytes, Tensor]" = collections.OrderedDict()

    @staticmethod
    def key(cloud: Tensor) -> bytes:
        digest = hashlib.blake2b(f"{cloud.dtype} {tuple(cloud.shape)}".encode(), digest_size=16)
        digest.update(cloud.detach().contiguous().numpy().tobytes())
        return digest.digest()

    def get(self, points: Tensor, compute) -> Tensor:
        """σ [B, N] of points [B, N, 3], computing (with ``compute``) only the clouds not cached."""
        if points.requires_grad or points.device.type != "cpu" or self.max_clouds <= 0:
            return compute(points)
        keys = [self.key(cloud) for cloud in points]
        missing: dict = {}  # key -> first sample holding it: each missing cloud computed once
        for i, k in enumerate(keys):
            if k not in self.entries:
                missing.setdefault(k, i)
        if missing:
            fresh = compute(points[list(missing.values())])
            for k, sigma in zip(missing, fresh):
                self.entries[k] = sigma.clone()
        out = torch.stack([self.entries[k] for k in keys])
        for k in keys:
            self.entries.move_to_end(k)
        while len(self.entries) > self.max_clouds:
            self.entries.popitem(last=False)
        return out


_SIGMAS = _SigmaCache()


def neighbour_sigma(points: Tensor) -> Tensor:
    """Per-point σ = (mean squared distance to the 3 nearest neighbours) ^ 0.55, batched, chunked;
    cached per cloud (``_SigmaCache``).

    Args:
        points: Tensor [B, N, 3] (already normalised; N >= 2 — with N <= 3 all other points are used).

    Returns:
        Tensor [B, N], at least ``MIN_SIGMA``.
    """
    return _SIGMAS.get(points, _neighbour_sigma)


def _neighbour_sigma(points: Tensor) -> Tensor:
    b, n, _ = points.shape
    k = min(SIGMA_NEIGHBOURS, n - 1)
    chunk = max(1, _KNN_CHUNK_ELEMENTS // max(1, b * n))
    sigmas = []
    with torch.no_grad():
        for start in range(0, n, chunk):
            query = points[:, start : start + chunk]
            dist2 = torch.cdist(query, points).square()  # [B, chunk, N]
            # Exclude the point itself: it is at distance 0 (duplicates still count as neighbours).
            own = torch.arange(start, start + query.shape[1], device=points.device)
            dist2[:, torch.arange(query.shape[1], device=points.device), own] = float("inf")
            nearest = dist2.topk(k, dim=2, largest=False).values  # [B, chunk, k]
            sigmas.append(nearest.mean(dim=2).pow(SIGMA_EXPONENT))
    return torch.cat(sigmas, dim=1).clamp_min(MIN_SIGMA)


def points_to_gaussians(points: Tensor, normalize: bool = True, max_sigma: float = None) -> dict:
    """One isotropic Gaussian per point (SPEC §3): μ = normalised point, σ from 3 neighbours,
    identity rotation, opacity 0.8. The Gaussians carry no gradient (they are fixed in training).

    Args:
        points: Tensor [B, N, 3] in any scale.
        normalize: apply ``normalize_points`` first (GEAL always does; pictures that must keep a
            corrupted cloud's own frame pass False with points already inside radius ~0.5).
        max_sigma: optional upper bound on σ (pictures: keeps isolated outliers from becoming blobs).

    Returns:
        dict with "means" [B, N, 3], "quats" [B, N, 4] (w, x, y, z), "scales" [B, N, 3],
        "opacities" [B, N] (float32).
    """
    means = (normalize_points(points) if normalize else _check_points(points)).detach().float()
    b, n, _ = means.shape
    sigma = neighbour_sigma(means)
    if max_sigma is not None:
        sigma = sigma.clamp_max(float(max_sigma))
    quats = torch.zeros(b, n, 4, dtype=means.dtype, device=means.device)
    quats[..., 0] = 1.0
    return {
        "means": means,
        "quats": quats,
        "scales": sigma[..., None].expand(b, n, 3).contiguous(),
        "opacities": torch.full((b, n), OPACITY, dtype=means.dtype, device=means.device),
    }


def _rasterize(gaussians: dict, colors: Tensor, render_mode: str = "RGB", topk: int = 0,
               image_size: int = IMAGE_SIZE, views=None):
    """All B objects × the views (default all 12) in one rasterizer call. colors [B, N, D]."""
    b = gaussians["means"].shape[0]
    rig = camera_rig(dtype=gaussians["means"].dtype, device=gaussians["means"].device, image_size=image_size)
    viewmats, Ks = rig.viewmats, rig.Ks
    if views is not None:
        viewmats, Ks = viewmats[list(views)], Ks[list(views)]
    c = viewmats.shape[0]
    return geal_splat.rasterization(
        gaussians["means"],
        gaussians["quats"],
        gaussians["scales"],
        gaussians["opacities"],
        colors,
        viewmats.expand(b, c, 4, 4),
        Ks.expand(b, c, 3, 3),
        rig.width,
        rig.height,
        render_mode=render_mode,
        topk=topk,
    )


_VIRIDIS = None


def viridis_table() -> Tensor:
    """matplotlib's viridis colour map as a lookup table, Tensor [256, 3] in [0, 1]."""
    global _VIRIDIS
    if _VIRIDIS is None:
        import matplotlib

        table = matplotlib.colormaps["viridis"].colors  # 256 RGB rows
        _VIRIDIS = torch.tensor(table, dtype=torch.float32)[:, :3]
    return _VIRIDIS


def apply_colormap(values: Tensor, table: Tensor) -> Tensor:
    """Map values in [0, 1] through a colour table with linear interpolation between its rows.

    Args:
        values: Tensor [...] in [0, 1] (clamped).
        table: Tensor [L, 3].

    Returns:
        Tensor [..., 3].
    """
    table = table.to(device=values.device, dtype=torch.float32)
    position = values.float().clamp(0, 1) * (table.shape[0] - 1)
    low = position.floor().long().clamp(max=table.shape[0] - 2)
    frac = (position - low)[..., None]
    return table[low] * (1 - frac) + table[low + 1] * frac


def render_depth(points: Tensor, gaussians: dict = None) -> tuple:
    """Expected depth and coverage of the 12 views.

    Args:
        points: Tensor [B, N, 3].
        gaussians: ``points_to_gaussians(points)`` when the caller already has it (saves the
            neighbour search; the same holds for the functions below).

    Returns:
        (depth [B, 12, H, W] camera-space expected depth, alpha [B, 12, H, W] coverage in [0, 1]).
    """
    gaussians = _gaussians_for(points, gaussians)
    b, n, _ = gaussians["means"].shape
    dummy = gaussians["means"].new_zeros(b, n, 1)
    colors, alphas, _ = _rasterize(gaussians, dummy, render_mode="ED")
    return colors[..., 0], alphas[..., 0]


def render_depth_images(points: Tensor, coverage_threshold: float = COVERAGE_THRESHOLD,
                        gaussians: dict = None) -> Tensor:
    """The 2D backbone's input: expected depth, normalised per object, viridis, ImageNet mean/std.

    Depth is normalised with the min and max over the covered pixels (alpha >= coverage_threshold,
    0.5 by default: the faint fringe of the splats, whose expected depth is that of the silhouette,
    would otherwise set the far end) of all 12 views of the object, so near is dark purple and far is
    yellow; the colour is composited over a black background (multiplied by alpha; pixels below the
    threshold keep their dimmed colour, clamped to the range), then normalised with ImageNet's mean
    and std.

    Args:
        points: Tensor [B, N, 3] in any scale.
        coverage_threshold: alpha from which a pixel counts as covered by the object.
        gaussians: optional precomputed ``points_to_gaussians(points)``.

    Returns:
        Tensor [B, 12, 3, 112, 112] float32. Background pixels hold (0 − mean) / std.
    """
    with torch.no_grad():
        depth, alpha = render_depth(points, gaussians)
        covered = alpha >= coverage_threshold  # [B, 12, H, W]
        inf = torch.tensor(float("inf"), device=depth.device)
        low = torch.where(covered, depth, inf).flatten(1).amin(dim=1)
        high = torch.where(covered, depth, -inf).flatten(1).amax(dim=1)
        empty = ~covered.flatten(1).any(dim=1)  # no pixel covered at all: keep it finite
        low = torch.where(empty, torch.zeros_like(low), low)
        high = torch.where(empty, torch.ones_like(high), high)
        scale = (high - low).clamp_min(1e-8)
        normalised = ((depth - low[:, None, None, None]) / scale[:, None, None, None]).clamp(0, 1)
        rgb = apply_colormap(normalised, viridis_table()) * alpha[..., None]  # over black, [B, 12, H, W, 3]
        mean = torch.tensor(IMAGENET_MEAN, device=rgb.device)
        std = torch.tensor(IMAGENET_STD, device=rgb.device)
        return ((rgb - mean) / std).permute(0, 1, 4, 2, 3).contiguous()


def render_point_values(points: Tensor, values: Tensor, gaussians: dict = None) -> Tensor:
    """Splat per-point values (masks with D = 1, features with D = 64) into the 12 views.

    Each pixel holds Σ αᵢ Tᵢ vᵢ over black: values in [0, 1] give images in [0, 1].
    Differentiable in ``values`` (the Gaussians themselves are fixed).

    Args:
        points: Tensor [B, N, 3] in any scale.
        values: Tensor [B, N, D].
        gaussians: optional precomputed ``points_to_gaussians(points)``.

    Returns:
        Tensor [B, 12, D, 112, 112].
    """
    gaussians = _gaussians_for(points, gaussians)
    b, n, _ = gaussians["means"].shape
    if not isinstance(values, Tensor) or values.ndim != 3 or values.shape[:2] != (b, n):
        shape = tuple(values.shape) if isinstance(values, Tensor) else type(values).__name__
        raise ValueError(f"values must be a Tensor [B, N, D] = [{b}, {n}, D] matching points, got {shape}")
    if values.shape[2] < 1:
        raise ValueError("values must have at least one channel (D >= 1)")
    colors, _, _ = _rasterize(gaussians, values.to(gaussians["means"].dtype), render_mode="RGB")
    return colors.permute(0, 1, 4, 2, 3)


def map_to_points(points: Tensor, images: Tensor, topk: int = DEFAULT_TOPK, return_weights: bool = False,
                  gaussians: dict = None):
    """Take per-view images back to the points: each pixel's top-K contributors receive its value.

    Point j gets Σ_pixels w_jp · image_p / Σ_pixels w_jp, where w_jp = αT of point j at pixel p if j
    is among the pixel's K strongest contributors (from ``rasterization(..., topk=K)``). Points in
    no pixel's top-K list get 0. Differentiable in ``images``.

    Args:
        points: Tensor [B, N, 3] in any scale (the same cloud the images were rendered from).
        images: Tensor [B, 12, D, H, W] with H = W = 112.
        topk: contributors per pixel.
        return_weights: also return the total weight per point.
        gaussians: optional precomputed ``points_to_gaussians(points)``.

    Returns:
        Tensor [B, N, D] (and, with return_weights, Tensor [B, N] of total weights; 0 = unseen).
    """
    gaussians = _gaussians_for(points, gaussians)
    b, n, _ = gaussians["means"].shape
    expected = (b, NUM_VIEWS, IMAGE_SIZE, IMAGE_SIZE)
    if not isinstance(images, Tensor) or images.ndim != 5 or (images.shape[0], images.shape[1], *images.shape[3:]) != expected:
        shape = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
        raise ValueError(f"images must be a Tensor [B, 12, D, 112, 112] with B = {b}, got {shape}")
    if int(topk) < 1:
        raise ValueError(f"topk must be >= 1, got {topk}")
    d = images.shape[2]
    with torch.no_grad():
        dummy = gaussians["means"].new_zeros(b, n, 1)
        _, _, meta = _rasterize(gaussians, dummy, render_mode="RGB", topk=int(topk))
        ids = meta["topk_ids"].long()  # [B, 12, H, W, K]
        weights = meta["topk_weights"].float()
        pixels_per_object = NUM_VIEWS * IMAGE_SIZE * IMAGE_SIZE
        pixel = torch.arange(b * pixels_per_object, device=ids.device).view(b, NUM_VIEWS, IMAGE_SIZE, IMAGE_SIZE, 1)
        row = ids + (torch.arange(b, device=ids.device) * n).view(b, 1, 1, 1, 1)  # global point index
        valid = (ids >= 0) & (weights > 0)
        row, col, w = row[valid], pixel.expand_as(ids)[valid], weights[valid]
        total = torch.zeros(b * n, device=ids.device).index_add_(0, row, w)
        # Normalise each point's weights to sum to 1, then one sparse product does the weighted sums.
        w = w / total[row]
        # The indices are in range by construction: skip the invariant checks.
        scatter = torch.sparse_coo_tensor(torch.stack([row, col]), w, (b * n, b * pixels_per_object),
                                          check_invariants=False)
    flat = images.permute(0, 1, 3, 4, 2).reshape(b * pixels_per_object, d)
    mapped = torch.sparse.mm(scatter.to(flat.dtype), flat).view(b, n, d)
    if return_weights:
        return mapped, total.view(b, n)
    return mapped


def render_views(points: Tensor, colors: Tensor, normalize: bool = True, max_sigma: float = None,
                 image_size: int = IMAGE_SIZE, views=None) -> tuple:
    """Colour, expected depth and coverage of chosen views in one call (for pictures).

    Args:
        points: Tensor [B, N, 3].
        colors: Tensor [B, N, D] per-point colours or values.
        normalize, max_sigma: see ``points_to_gaussians``.
        image_size: pixels per side.
        views: indices into the 12 views (default all).

    Returns:
        (colors [B, V, D, S, S] over black, depth [B, V, S, S] expected depth, alpha [B, V, S, S]).
    """
    gaussians = points_to_gaussians(points, normalize=normalize, max_sigma=max_sigma)
    b, n, _ = gaussians["means"].shape
    if not isinstance(colors, Tensor) or colors.ndim != 3 or colors.shape[:2] != (b, n):
        raise ValueError(f"colors must be a Tensor [B, N, D] = [{b}, {n}, D] matching points")
    with torch.no_grad():
        out, alpha, _ = _rasterize(gaussians, colors.to(gaussians["means"].dtype), render_mode="RGB+ED",
                                   image_size=image_size, views=views)
    return out[..., :-1].permute(0, 1, 4, 2, 3), out[..., -1], alpha[..., 0]


def _gaussians_for(points, gaussians):
    if gaussians is None:
        return points_to_gaussians(points)
    missing = [k for k in ("means", "quats", "scales", "opacities") if k not in gaussians]
    if missing:
        raise ValueError(f"gaussians must be a points_to_gaussians(...) dict; missing {', '.join(missing)}")
    expected = tuple(_check_points(points).shape)
    if tuple(gaussians["means"].shape) != expected:
        raise ValueError(f"gaussians were made for clouds of shape {tuple(gaussians['means'].shape)}, "
                         f"not these points {expected}")
    return gaussians


def _check_points(points) -> Tensor:
    if not isinstance(points, Tensor):
        points = torch.as_tensor(points)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(
            f"points must be a Tensor [B, N, 3] (add a batch dimension with points[None]), got {tuple(points.shape)}"
        )
    if points.shape[0] < 1 or points.shape[1] < 2:
        raise ValueError(f"points needs B >= 1 clouds of N >= 2 points, got shape {tuple(points.shape)}")
    if not points.is_floating_point():
        points = points.float()
    if points.dtype not in (torch.float32, torch.float64):
        points = points.float()
    if not torch.isfinite(points).all():
        raise ValueError("points contains NaN or Inf coordinates")
    return points
