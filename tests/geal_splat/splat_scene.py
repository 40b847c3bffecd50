"""Small random scenes for the geal_splat kernel tests (shared helper; not a test module)."""
import math

import torch


def look_at(eye, target=(0.0, 0.0, 0.0), dtype=torch.float64):
    """World-to-camera matrix (OpenCV axes: x right, y down, z forward) from eye towards target."""
    eye = torch.tensor(eye, dtype=torch.float64)
    z = torch.tensor(target, dtype=torch.float64) - eye
    z = z / z.norm()
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    x = torch.linalg.cross(z, up)
    if x.norm() < 1e-8:
        x = torch.linalg.cross(z, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    rot = torch.stack([x, y, z])
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = rot
    view[:3, 3] = -rot @ eye
    return view.to(dtype)


def make_scene(batch=(), n=12, n_cams=2, d=3, width=16, height=12, dtype=torch.float64, seed=0, spread=0.5,
               scale=(0.04, 0.15), fov_deg=50.0):
    """Random Gaussians in a ball seen from distance ~2 by n_cams cameras, every scene its own.

    Returns:
        dict with means [*batch, n, 3], quats [*batch, n, 4], scales [*batch, n, 3],
        opacities [*batch, n], colors [*batch, n, d], viewmats [*batch, C, 4, 4], Ks [*batch, C, 3, 3],
        backgrounds [*batch, C, d], width, height.
    """
    g = torch.Generator().manual_seed(seed)
    shape = tuple(batch)
    means = (torch.rand(shape + (n, 3), generator=g, dtype=torch.float64) - 0.5) * spread
    quats = torch.randn(shape + (n, 4), generator=g, dtype=torch.float64)
    lo, hi = scale
    scales = lo + (hi - lo) * torch.rand(shape + (n, 3), generator=g, dtype=torch.float64)
    opacities = 0.3 + 0.7 * torch.rand(shape + (n,), generator=g, dtype=torch.float64)
    colors = torch.rand(shape + (n, d), generator=g, dtype=torch.float64)
    eyes = [(0.3 * math.sin(1.3 * c), 0.2 * math.cos(0.7 * c), -2.0) for c in range(n_cams)]
    viewmats = torch.stack([look_at(e) for e in eyes]).expand(shape + (n_cams, 4, 4)).clone()
    fy = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    K = torch.tensor([[fy * 1.05, 0, width / 2 + 0.25], [0, fy, height / 2 - 0.1], [0, 0, 1.0]], dtype=torch.float64)
    Ks = K.expand(shape + (n_cams, 3, 3)).clone()
    backgrounds = torch.rand(shape + (n_cams, d), generator=g, dtype=torch.float64)
    out = dict(means=means, quats=quats, scales=scales, opacities=opacities, colors=colors, viewmats=viewmats,
               Ks=Ks, backgrounds=backgrounds)
    out = {k: v.to(dtype) for k, v in out.items()}
    out.update(width=width, height=height)
    return out


def call(fn, s, **kw):
    """Calls a rasterization-like fn with the scene's arguments (keywords override)."""
    args = dict(s)
    args.update(kw)
    return fn(args.pop("means"), args.pop("quats"), args.pop("scales"), args.pop("opacities"), args.pop("colors"),
              args.pop("viewmats"), args.pop("Ks"), args.pop("width"), args.pop("height"), **args)
