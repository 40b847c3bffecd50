"""A small, complete 3D Gaussian Splatting fit on CPU with geal_splat as the gsplat rasterizer.

Used by tests/geal_splat/test_fit_3dgs.py and benchmarks/fit_3dgs.py. The target images are renders
of a procedural textured object (a bumpy sphere with a checker texture, many small opaque Gaussians)
from a ring of cameras; the fit starts from a sparse noisy point sample (an SfM stand-in), optimises
means, quaternions, log-scales, logit-opacities and SH colours (degree 1) with Adam, grows and prunes
with :class:`geal_splat.strategy.DensifyStrategy` from ``meta["means2d"].grad`` (or ``.absgrad``), and refines the
training cameras' poses (all but the first, which fixes the gauge) from a perturbed start through
the gradient to ``viewmats``. A camera that is never trained on measures held-out PSNR.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Dict, List, Sequence

import torch
from torch import Tensor

from .rendering import rasterization
from .strategy import DensifyStrategy

SH_C0 = 0.28209479177387814  # colour = SH_C0 * sh0 + 0.5 at degree 0


def look_at(eye: Sequence[float], target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> Tensor:
    """World-to-camera matrix [4, 4] (OpenCV axes: x right, y down, z forward) from eye towards target."""
    eye_t = torch.tensor(eye, dtype=torch.float64)
    z = torch.tensor(target, dtype=torch.float64) - eye_t
    z = z / z.norm()
    x = torch.linalg.cross(z, torch.tensor(up, dtype=torch.float64))
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = torch.stack([x, y, z])
    view[:3, 3] = -view[:3, :3] @ eye_t
    return view


def orbit_cameras(azimuths_deg: Sequence[float], elevations_deg: Sequence[float], radius: float, width: int,
                  height: int, fov_deg: float = 50.0):
    """Cameras on a sphere of ``radius`` looking at the origin (z up).

    Returns:
        viewmats: Tensor  # [C, 4, 4] float32
        Ks: Tensor  # [C, 3, 3] float32
    """
    views = []
    for az, el in zip(azimuths_deg, elevations_deg):
        a, e = math.radians(az), math.radians(el)
        views.append(look_at((radius * math.cos(e) * math.cos(a), radius * math.cos(e) * math.sin(a),
                              radius * math.sin(e))))
    f = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    K = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], dtype=torch.float64)
    return torch.stack(views).float(), K.expand(len(views), 3, 3).float().clone()


def textured_object(n: int = 12000, seed: int = 0) -> Dict[str, Tensor]:
    """Ground-truth Gaussians: a bumpy sphere r = 0.8 (1 + 0.1 sin 5φ sin 3θ) with a 8 × 6 checker of
    four colours times a smooth shading, covered by n small, nearly opaque isotropic Gaussians.

    Returns:
        dict with means [n, 3], quats [n, 4], scales [n, 3], opacities [n], colors [n, 3] (float32).
    """
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = torch.remainder(math.pi * (3 - math.sqrt(5)) * i, 2 * math.pi)
    theta = torch.acos(z)
    r = 0.8 * (1 + 0.1 * torch.sin(5 * phi) * torch.sin(3 * theta))
    means = torch.stack([r * torch.sin(theta) * torch.cos(phi), r * torch.sin(theta) * torch.sin(phi),
                         r * torch.cos(theta)], dim=-1)
    palette = torch.tensor([[0.9, 0.2, 0.15], [0.15, 0.6, 0.9], [0.95, 0.85, 0.2], [0.2, 0.75, 0.3]],
                           dtype=torch.float64)
    cell = (torch.floor(phi / (2 * math.pi) * 8) + torch.floor(theta / math.pi * 6)).long() % 4
    shade = 0.65 + 0.35 * torch.cos(theta - 0.6)
    colors = palette[cell] * shade[:, None]
    spacing = math.sqrt(4 * math.pi * 0.8 ** 2 / n)
    g = torch.Generator().manual_seed(seed)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    return dict(means=means.float(), quats=quats.float(), scales=torch.full((n, 3), 0.7 * spacing).float(),
                opacities=torch.full((n,), 0.95).float(), colors=colors.float())


def se3_exp(xi: Tensor) -> Tensor:
    """Rigid transforms [C, 4, 4] from twists xi [C, 6] = (rotation ω, translation v), differentiably."""
    C = xi.shape[0]
    w, v = xi[:, :3], xi[:, 3:]
    zero = torch.zeros_like(w[:, 0])
    twist = torch.stack([
        torch.stack([zero, -w[:, 2], w[:, 1], v[:, 0]], -1),
        torch.stack([w[:, 2], zero, -w[:, 0], v[:, 1]], -1),
        torch.stack([-w[:, 1], w[:, 0], zero, v[:, 2]], -1),
        torch.stack([zero, zero, zero, zero], -1),
    ], dim=1)
    return torch.linalg.matrix_exp(twist.reshape(C, 4, 4))


def pose_error(viewmats: Tensor, reference: Tensor):
    """Per camera: rotation angle in degrees between the two and distance between camera centres.

    Args:
        viewmats, reference: Tensor  # [C, 4, 4] world-to-camera

    Returns:
        (rotation_deg [C], centre_distance [C])
    """
    ra, rb = viewmats[:, :3, :3].double(), reference[:, :3, :3].double()
    cos = ((ra @ rb.transpose(-1, -2)).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    rot = torch.rad2deg(torch.acos(cos.clamp(-1, 1)))
    centre = lambda m: -(m[:, :3, :3].double().transpose(-1, -2) @ m[:, :3, 3:].double())[..., 0]  # noqa: E731
    return rot, (centre(viewmats) - centre(reference)).norm(dim=-1)


def reprojection_error(viewmats: Tensor, reference: Tensor, Ks: Tensor, points: Tensor) -> Tensor:
    """Per camera: mean distance in pixels between the projections of ``points`` through the two poses.

    The pose error the images see: a sideways shift of a camera and a small turn of it move the
    picture almost alike (they differ only by the object's parallax), so the camera centre alone is
    weakly determined by a few small views, while this error is what the render depends on.

    Args:
        viewmats, reference: Tensor  # [C, 4, 4] world-to-camera
        Ks: Tensor  # [C, 3, 3]
        points: Tensor  # [P, 3] world points in front of every camera

    Returns:
        Tensor  # [C]
    """
    def project(vm):
        cam = torch.einsum("cij,pj->cpi", vm[:, :3, :3].double(), points.double()) + vm[:, None, :3, 3].double()
        uv = torch.einsum("cij,cpj->cpi", Ks.double(), cam)
        return uv[..., :2] / uv[..., 2:]
    return (project(viewmats) - project(reference)).norm(dim=-1).mean(-1)


def psnr(a: Tensor, b: Tensor) -> float:
    """Peak signal-to-noise ratio (dB) of images in [0, 1]."""
    mse = torch.mean((a.clamp(0, 1) - b.clamp(0, 1)) ** 2).item()
    return 10 * math.log10(1.0 / max(mse, 1e-12))


@dataclass
class FitConfig:
    """Settings of :func:`fit_3dgs` (defaults: the test's fast fit)."""

    width: int = 64
    height: int = 64
    train_azimuths: Sequence[float] = (0, 60, 120, 180, 240, 300)
    train_elevations: Sequence[float] = (15, -20, 25, -10, 20, -25)
    anchors: Sequence[int] = (0, 3)  # cameras whose poses are known (not perturbed, not refined)
    test_azimuths: Sequence[float] = (30,)
    test_elevations: Sequence[float] = (0,)
    camera_radius: float = 3.0
    n_truth: int = 12000
    n_init: int = 400
    steps: int = 250
    sh_degree: int = 1
    pose_rot_deg: float = 2.0  # perturbation of the refined cameras' poses
    pose_trans: float = 0.05
    pose_start: int = 80  # pose refinement starts once the Gaussians roughly explain the images
    lrs: Dict[str, float] = field(default_factory=lambda: dict(
        means=2e-3, quats=5e-3, scales=1e-2, opacities=5e-2, sh0=1e-2, shN=1e-3, pose=4e-3))
    strategy: DensifyStrategy = field(default_factory=lambda: DensifyStrategy(
        scene_scale=1.0, grow_grad2d=2e-4, grow_scale3d=0.01, prune_opa=0.02, prune_scale3d=0.3, refine_start=40,
        refine_stop=200, refine_every=30, max_gaussians=4000))
    # The default (gsplat-style) schedule is tuned for this fit's 250 steps of 6 views at 64 x 64.
    seed: int = 0


def fit_3dgs(cfg: FitConfig = FitConfig(), log_every: int = 0) -> dict:
    """Runs the fit; returns targets, renders, parameters, timings and the PSNR / pose-error history.

    Returns:
        dict with psnr_test_init / psnr_test, psnr_train, rot_err_init / rot_err (degrees, mean over the
        refined cameras), trans_err_init / trans_err (camera centres), reproj_err_init / reproj_err
        (pixels, :func:`reprojection_error`), n_gaussians, cloned / split / pruned (totals),
        time_per_step_s, history (list of dicts), test_target / test_render [H, W, 3],
        viewmats_true / viewmats_fit.
    """
    g = torch.Generator().manual_seed(cfg.seed)
    W, H = cfg.width, cfg.height
    vm_train, K_train = orbit_cameras(cfg.train_azimuths, cfg.train_elevations, cfg.camera_radius, W, H)
    vm_test, K_test = orbit_cameras(cfg.test_azimuths, cfg.test_elevations, cfg.camera_radius, W, H)
    truth = textured_object(cfg.n_truth, cfg.seed)
    with torch.no_grad():
        def render_truth(vm, K):
            img, _, _ = rasterization(truth["means"], truth["quats"], truth["scales"], truth["opacities"],
                                      truth["colors"], vm, K, W, H, packed=False)
            return img
        targets, test_targets = render_truth(vm_train, K_train), render_truth(vm_test, K_test)

    # Start: a sparse noisy sample of the surface, grey, semi-transparent, isotropic.
    pick = torch.randperm(cfg.n_truth, generator=g)[: cfg.n_init]
    means0 = truth["means"][pick] + 0.03 * torch.randn(cfg.n_init, 3, generator=g)
    spacing = math.sqrt(4 * math.pi * 0.8 ** 2 / cfg.n_init)
    K_sh = (cfg.sh_degree + 1) ** 2
    params = dict(
        means=means0,
        quats=torch.randn(cfg.n_init, 4, generator=g),
        scales=torch.full((cfg.n_init, 3), math.log(0.5 * spacing)),
        opacities=torch.full((cfg.n_init,), math.log(0.3 / 0.7)),
        sh0=torch.zeros(cfg.n_init, 1, 3),
        shN=torch.zeros(cfg.n_init, K_sh - 1, 3),
    )
    params = {k: v.clone().requires_grad_(True) for k, v in params.items()}
    optimizers = {k: torch.optim.Adam([v], lr=cfg.lrs[k], eps=1e-15) for k, v in params.items()}

    # Perturbed poses for the cameras that are not anchors (the anchors fix the gauge: position,
    # orientation and scale of the reconstruction), refined by a twist each.
    C = vm_train.shape[0]
    refined = torch.tensor([c for c in range(C) if c not in cfg.anchors])
    R = len(refined)
    noise = torch.cat([torch.randn(R, 3, generator=g) * math.radians(cfg.pose_rot_deg) / math.sqrt(3),
                       torch.randn(R, 3, generator=g) * cfg.pose_trans / math.sqrt(3)], dim=-1)
    vm_start = vm_train.clone()
    vm_start[refined] = se3_exp(noise) @ vm_train[refined]
    pose_delta = torch.zeros(R, 6, requires_grad=True)
    pose_opt = torch.optim.Adam([pose_delta], lr=cfg.lrs["pose"])

    def current_viewmats():
        return vm_start.index_put((refined,), se3_exp(pose_delta) @ vm_start[refined])

    def render(vm, K):
        colors = torch.cat([params["sh0"], params["shN"]], dim=1)
        return rasterization(params["means"], params["quats"], params["scales"].exp(),
                             torch.sigmoid(params["opacities"]), colors, vm, K, W, H, sh_degree=cfg.sh_degree,
                             packed=False, absgrad=cfg.strategy.absgrad)

    surface = truth["means"][:: max(1, cfg.n_truth // 2000)]

    def evaluate():
        with torch.no_grad():
            test_img, _, _ = render(vm_test, K_test)
            vm = current_viewmats()[refined]
            rot, trans = pose_error(vm, vm_train[refined])
            reproj = reprojection_error(vm, vm_train[refined], K_train[refined], surface)
        return test_img, psnr(test_img, test_targets), rot.mean().item(), trans.mean().item(), reproj.mean().item()

    _, psnr0, rot0, trans0, reproj0 = evaluate()
    history = [dict(step=0, psnr_test=psnr0, rot_err=rot0, trans_err=trans0, reproj_err=reproj0, n=cfg.n_init)]
    strategy = cfg.strategy
    strategy.grad2d = strategy.count = None
    refined_counts = dict(cloned=0, split=0, pruned=0)
    t0 = time.perf_counter()
    for step in range(1, cfg.steps + 1):
        img, _, meta = render(current_viewmats(), K_train)
        meta["means2d"].retain_grad()
        loss = (img - targets).abs().mean()
        loss.backward()
        for opt in optimizers.values():
            opt.step()
        if step >= cfg.pose_start:
            pose_opt.step()
        for k, v in strategy.step_post_backward(params, optimizers, meta, step, generator=g).items():
            refined_counts[k] += v
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        pose_opt.zero_grad(set_to_none=True)
        if log_every and step % log_every == 0:
            _, p, r, t, rp = evaluate()
            history.append(dict(step=step, loss=loss.item(), psnr_test=p, rot_err=r, trans_err=t, reproj_err=rp,
                                n=params["means"].shape[0]))
    elapsed = time.perf_counter() - t0
    test_img, psnr_test, rot, trans, reproj = evaluate()
    with torch.no_grad():
        train_img, _, _ = render(current_viewmats(), K_train)
    return dict(psnr_test_init=psnr0, psnr_test=psnr_test, psnr_train=psnr(train_img, targets), rot_err_init=rot0,
                rot_err=rot, trans_err_init=trans0, trans_err=trans, reproj_err_init=reproj0, reproj_err=reproj,
                n_gaussians=params["means"].shape[0],
                time_per_step_s=elapsed / cfg.steps, history=history, **refined_counts, test_target=test_targets[0],
                test_render=test_img[0], viewmats_true=vm_train, viewmats_fit=current_viewmats().detach())
