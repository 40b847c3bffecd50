"""Adaptive density control for 3D Gaussian Splatting fits, in the style of gsplat's DefaultStrategy.

After every backward, :meth:`DensifyStrategy.step_post_backward` accumulates the screen-space gradient
norm of each visible Gaussian from ``meta["means2d"].grad`` (as gsplat's strategies read it), or with
``absgrad=True`` from ``meta["means2d"].absgrad`` (AbsGS, gsplat's ``DefaultStrategy(absgrad=True)``;
render with ``rasterization(..., absgrad=True)`` and raise ``grow_grad2d``, typically to 0.0008). Every
``refine_every`` steps inside [refine_start, refine_stop) Gaussians whose mean gradient exceeds
``grow_grad2d`` are grown: small ones are cloned, large ones split in two (samples from the Gaussian,
scales / 1.6); Gaussians with opacity below ``prune_opa`` or scale above ``prune_scale3d`` × scene
scale are pruned. The Adam moments of the parameters are edited in step (zero for new rows), so the
optimiser keeps running on the new set.

Parameters are a dict name -> leaf tensor [N, ...] with at least "means" [N, 3], "quats" [N, 4],
"scales" [N, 3] (log) and "opacities" [N] (logit); every other entry (colours, SH) is copied along.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict

import torch
from torch import Tensor

from ._torch_impl import quat_scale_to_covariance


@dataclass
class DensifyStrategy:
    """gsplat-style clone / split / prune driven by accumulated means2d gradient norms.

    Attributes:
        scene_scale: the scene's extent; the 3D scale thresholds are relative to it.
        grow_grad2d: mean per-view gradient norm (in gsplat's normalised units) above which a
            Gaussian is grown.
        grow_scale3d: Gaussians with largest scale <= grow_scale3d·scene_scale are cloned, larger
            ones split.
        prune_opa: Gaussians with opacity below this are pruned.
        prune_scale3d: Gaussians with largest scale above prune_scale3d·scene_scale are pruned.
        refine_start, refine_stop, refine_every: refinement schedule in steps.
        max_gaussians: growth stops at this count.
        absgrad: accumulate the norms of ``meta["means2d"].absgrad`` (the per-pixel absolute
            gradient sums of ``rasterization(..., absgrad=True)``) instead of ``.grad``, as gsplat's
            DefaultStrategy(absgrad=True) does. They are larger than the plain gradients (no
            cancellation between pixels), so grow_grad2d is typically 0.0008 instead of 0.0002.
    """

    scene_scale: float = 1.0
    grow_grad2d: float = 2e-4
    grow_scale3d: float = 0.01
    prune_opa: float = 0.005
    prune_scale3d: float = 0.1
    refine_start: int = 50
    refine_stop: int = 1000
    refine_every: int = 50
    max_gaussians: int = 1_000_000
    absgrad: bool = False

    def __post_init__(self):
        self.grad2d = None
        self.count = None

    def step_post_backward(self, params: Dict[str, Tensor], optimizers: Dict[str, torch.optim.Optimizer],
                           meta: dict, step: int, generator: torch.Generator = None) -> dict:
        """Accumulates the means2d gradient norms of this step, then refines on schedule.

        Args:
            params: the Gaussians' parameters (leaves), edited in place of the dict.
            optimizers: one Adam per parameter name (its single param group holds params[name]).
            meta: the meta of the render whose backward just ran, from ``rasterization(...,
                packed=False)`` or packed=True, with ``meta["means2d"].retain_grad()`` called (with
                ``absgrad``: rendered with ``absgrad=True``; retain_grad is then not needed).
            step: the step just taken.
            generator: random numbers for the split samples.

        Returns:
            dict with the numbers of Gaussians cloned, split and pruned this step (0 when it did not
            refine).
        """
        self._accumulate(meta, params["means"].shape[0])
        out = dict(cloned=0, split=0, pruned=0)
        if self.refine_start <= step < self.refine_stop and step % self.refine_every == 0 and step > 0:
            out = self._refine(params, optimizers, generator)
        return out

    # ------------------------------------------------------------------------------------------

    @torch.no_grad()
    def _accumulate(self, meta: dict, n: int) -> None:
        if self.absgrad:
            grad = getattr(meta["means2d"], "absgrad", None)
            if grad is None:
                raise ValueError("meta['means2d'] has no absgrad: render with rasterization(..., absgrad=True) and "
                                 "run backward first")
        else:
            grad = meta["means2d"].grad
            if grad is None:
                raise ValueError("meta['means2d'] has no gradient: call meta['means2d'].retain_grad() before "
                                 "backward")
        if self.grad2d is None or self.grad2d.shape[0] != n:
            self.grad2d = torch.zeros(n, dtype=grad.dtype)
            self.count = torch.zeros(n, dtype=grad.dtype)
        grad = grad.clone()
        # gsplat's normalisation: pixels -> half-image units, times the number of cameras.
        grad[..., 0] *= 0.5 * meta["width"] * meta["n_cameras"]
        grad[..., 1] *= 0.5 * meta["height"] * meta["n_cameras"]
        norms = grad.norm(dim=-1)
        if meta.get("gaussian_ids") is not None:  # packed: one row per visible (camera, Gaussian)
            ids = meta["gaussian_ids"]
        else:
            visible = (meta["radii"] > 0).all(-1).reshape(-1, n)
            ids = visible.nonzero()[:, 1]
            norms = norms.reshape(-1, n)[visible]
        self.grad2d.index_add_(0, ids, norms)
        self.count.index_add_(0, ids, torch.ones_like(norms))

    @torch.no_grad()
    def _refine(self, params, optimizers, generator) -> dict:
        n = params["means"].shape[0]
        avg = self.grad2d / self.count.clamp(min=1)
        max_scale = params["scales"].exp().amax(-1)
        high = avg > self.grow_grad2d
        small = max_scale <= self.grow_scale3d * self.scene_scale
        room = max(self.max_gaussians - n, 0)
        clone = high & small
        split = high & ~small
        if int(clone.sum() + split.sum()) > room:  # keep the largest gradients
            order = torch.argsort(avg * high, descending=True)
            allowed = torch.zeros_like(high)
            allowed[order[:room]] = True
            clone &= allowed
            split &= allowed
        n_clone, n_split = int(clone.sum()), int(split.sum())

        # New rows: clones are copies; each split Gaussian becomes two samples from itself with
        # scales / 1.6 (the original row is replaced by the first sample, the second is appended).
        new_rows = {k: v.detach()[clone] for k, v in params.items()}
        if n_split:
            idx = split.nonzero()[:, 0]
            cov_factor = quat_scale_to_covariance(params["quats"][idx], params["scales"][idx].exp())
            chol = torch.linalg.cholesky(cov_factor + 1e-12 * torch.eye(3, dtype=cov_factor.dtype))
            samples = [(chol @ torch.randn(len(idx), 3, 1, generator=generator, dtype=cov_factor.dtype))[..., 0]
                       for _ in range(2)]
            base = params["means"].detach()[idx]
            shrink = torch.log(torch.tensor(1.6, dtype=cov_factor.dtype))
            replaced = {k: v.detach().clone() for k, v in params.items()}
            replaced["means"][idx] = base + samples[0]
            replaced["scales"][idx] = replaced["scales"][idx] - shrink
            second = {k: v[idx].clone() for k, v in replaced.items()}
            second["means"] = base + samples[1]
            for k in params:
                new_rows[k] = torch.cat([new_rows[k], second[k]])
        else:
            replaced = {k: v.detach() for k, v in params.items()}
        keep_old = torch.ones(n, dtype=torch.bool)
        for k in params:
            self._replace(params, optimizers, k, torch.cat([replaced[k], new_rows[k]]), keep_old, new_rows[k].shape[0],
                          reset_rows=split)

        # Prune.
        opa = torch.sigmoid(params["opacities"].detach())
        big = params["scales"].detach().exp().amax(-1) > self.prune_scale3d * self.scene_scale
        prune = (opa < self.prune_opa) | big
        n_prune = int(prune.sum())
        if n_prune:
            keep = ~prune
            for k in params:
                self._replace(params, optimizers, k, params[k].detach()[keep], keep, 0)
        m = params["means"].shape[0]
        self.grad2d = torch.zeros(m, dtype=self.grad2d.dtype)
        self.count = torch.zeros(m, dtype=self.count.dtype)
        return dict(cloned=n_clone, split=n_split, pruned=n_prune)

    @staticmethod
    def _replace(params, optimizers, name, value, keep, n_new, reset_rows=None):
        """params[name] <- value (rows = old rows where keep, then n_new new ones), Adam state in step."""
        old = params[name]
        new = value.clone().requires_grad_(True)
        opt = optimizers[name]
        state = opt.state.pop(old, None)
        if state is not None:
            for key in ("exp_avg", "exp_avg_sq"):
                s = state[key][keep]
                if reset_rows is not None:
                    s = s.clone()
                    s[reset_rows[keep]] = 0
                state[key] = torch.cat([s, s.new_zeros((n_new,) + s.shape[1:])])
            opt.state[new] = state
        opt.param_groups[0]["params"] = [new]
        params[name] = new
