"""Fuzz harness for ``geal_splat.rasterization``: randomized calls, forward and backward, in child
processes, so that a crash (a signal, an abort) or a hang is caught and reported instead of taking
the harness down.

Each seed makes one case (``make_case``), of one of three kinds:

- ``valid``: a small random scene (batch dims, N = 0 … 24 Gaussians, 1 … 3 cameras, 1 … 6 or 17
  channels, images of 1 … 28 pixels a side, every render mode, tile size, top-K, backgrounds,
  per-camera colours, covariances instead of quats and scales, float32 or float64);
- ``extreme``: a valid scene with one or more extreme settings (tiny, zero or huge scales, eps2d
  from 0 to 1e30, focal lengths x 1e-6 … 1e12, Gaussians at the camera centre or far away,
  opacities 0 or 1, zero quaternions, a pile of Gaussians at one point, thin images, flat or
  point covariances);
- ``invalid``: a valid scene with one corruption (NaN/Inf, wrong shape or dtype, a bad covariance,
  a bad scalar, an output larger than the stated bound, ...), which must raise ValueError/TypeError.

Checks of one case (``run_case``): no crash, no hang (a per-case timeout); an accepted input gives
finite render, alphas and gradients (random cotangents on render and alphas, gradients of every
float input) — a non-finite value without an exception is a failure, and so is an exception other
than ValueError/TypeError; an invalid input is rejected with ValueError/TypeError; the forward is
bit-identical when repeated; and, on accepted inputs, render, alphas, top-K weights and every
gradient agree with the dense oracle ``geal_splat._torch_impl`` run in float64 (scenes are small, so
it is cheap). A float32 case may instead agree with the oracle in float32 (``ok_float32_oracle``:
e.g. both cull a footprint that overflows float32). A case where the kernel differs and the oracle
itself moves by more than the float32 tolerance between float32 and float64 is reported as
``ill_conditioned`` (no precision-independent reference), not as a disagreement; the summary counts
both.

Usage::

    python tests/fuzz/fuzz_rasterizer.py --cases 1200            # seeds 0 … 1199
    python tests/fuzz/fuzz_rasterizer.py --seeds 17 42 --verbose  # re-run given seeds
    python tests/fuzz/fuzz_rasterizer.py --worker                 # (internal) the child process

The pytest suite runs a fixed seed list (tests/fuzz/test_fuzz_rasterizer.py).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import select
import subprocess
import sys
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))

# Tolerances against the oracle, by the case's dtype: relative, plus an absolute part scaled by the
# reference's largest magnitude of that output (for gradients at least FLOOR x the largest gradient
# of any input, so that a gradient that is only rounding noise, e.g. of quats for a round Gaussian,
# is not compared digit by digit). The reference is the oracle in float64, also for float32 cases.
TOL = {
    "float64": dict(rtol=1e-8, atol=1e-9, grad_rtol=1e-6, grad_atol=1e-7, floor=1e-8),
    "float32": dict(rtol=1e-4, atol=2e-5, grad_rtol=2e-3, grad_atol=5e-4, floor=1e-4),
}
# Statuses that are not failures. ill_conditioned: the kernel differs from the float64 oracle, but so
# does the oracle in float32 (no precision-independent reference); oracle_nonfinite: the oracle
# overflows where the kernel stays finite. Both are counted and reported.
PASSING = ("ok", "ok_float32_oracle", "rejected", "ill_conditioned", "oracle_nonfinite")
# Seeds that make the worker abort or hang, to test that the harness catches both.
SELFTEST_CRASH, SELFTEST_HANG = -1, -2
MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
GRAD_KEYS = ("means", "quats", "scales", "covars", "opacities", "colors", "backgrounds")


# ----------------------------------------------------------------------------- case generation


def _look_at(eye, target, dtype):
    """splat_scene.look_at, the tests' camera helper (imported lazily: the parent process never loads torch)."""
    helpers = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "geal_splat")
    if helpers not in sys.path:
        sys.path.insert(0, helpers)
    from splat_scene import look_at

    return look_at(eye, target, dtype)


def make_case(seed: int) -> dict:
    """The arguments of one rasterization call and what is expected of it (deterministic in seed)."""
    import torch

    rng = random.Random(seed)
    g = torch.Generator().manual_seed(seed)
    u = rng.random()
    kind = "valid" if u < 0.55 else ("extreme" if u < 0.85 else "invalid")
    dtype = torch.float64 if rng.random() < 0.6 else torch.float32
    batch = rng.choice([(), (), (1,), (2,), (3,), (2, 2)])
    N = rng.choice([0, 1, 2, 3, 5, 8, 12, 17, 24])
    C = rng.choice([1, 1, 2, 3])
    D = rng.choice([1, 2, 3, 3, 4, 5, 6, 17])
    width, height = rng.randint(1, 28), rng.randint(1, 28)
    mode = rng.choice(MODES)
    tile = rng.choice([8, 16, 32])
    topk = rng.choice([0, 0, 1, 3])
    per_camera = rng.random() < 0.2
    use_bg = rng.random() < 0.6
    use_covars = rng.random() < 0.25

    def rand(*shape):
        return torch.rand(batch + shape, generator=g, dtype=torch.float64)

    def randn(*shape):
        return torch.randn(batch + shape, generator=g, dtype=torch.float64)

    spread = rng.uniform(0.2, 1.2)
    means = (rand(N, 3) - 0.5) * spread
    quats = randn(N, 4) * math.exp(rng.uniform(-2, 2))  # unnormalised
    lo = math.exp(rng.uniform(math.log(1e-3), math.log(0.2)))
    scales = lo * torch.exp(rand(N, 3) * rng.uniform(0, 2.5))
    opacities = rand(N) * rng.uniform(0.3, 1.0)
    colors = (randn(C, N, D) if per_camera else randn(N, D)) * rng.uniform(0.2, 2)
    backgrounds = rand(C, D) if use_bg else None
    eyes = []
    for _ in range(C):
        dist = rng.uniform(1.2, 4.0)
        th, ph = rng.uniform(0, 2 * math.pi), rng.uniform(-1.2, 1.2)
        eyes.append((dist * math.cos(ph) * math.sin(th), dist * math.sin(ph), -dist * math.cos(ph) * math.cos(th)))
    view1 = torch.stack([_look_at(e, (rng.uniform(-0.2, 0.2), 0.0, 0.0), torch.float64) for e in eyes])
    viewmats = view1.expand(batch + (C, 4, 4)).clone()
    fov = math.radians(rng.uniform(20, 100))
    f = 0.5 * max(width, height) / math.tan(fov / 2)
    K = torch.tensor([[f * rng.uniform(0.9, 1.1), 0, width / 2 + rng.uniform(-3, 3)],
                      [0, f, height / 2 + rng.uniform(-3, 3)], [0, 0, 1.0]], dtype=torch.float64)
    Ks = K.expand(batch + (C, 3, 3)).clone()
    kw = dict(near_plane=rng.choice([0.01, 0.01, 0.5]), far_plane=rng.choice([1e10, 1e10, 3.0]),
              eps2d=rng.choice([0.3, 0.3, 0.1, 1.0]), render_mode=mode, tile_size=tile, topk=topk)
    notes = []

    if kind == "extreme":
        for _ in range(rng.randint(1, 3)):
            what = rng.choice(["scales", "eps2d", "focal", "means", "opacity", "quats", "pile", "thin", "covars",
                               "many"])
            notes.append(what)
            if what == "scales":
                scales = torch.full_like(scales, rng.choice([0.0, 1e-9, 1e-7, 1e-5, 3.0, 30.0, 1e4]))
                if rng.random() < 0.5:  # mixed: some tiny, some huge
                    scales = scales * torch.exp(randn(N, 3) * 3)
            elif what == "eps2d":
                kw["eps2d"] = rng.choice([0.0, 1e-12, 1e-6, 1e6, 1e20, 1e30])
            elif what == "focal":
                s = rng.choice([1e-6, 1e-3, 1e3, 1e6, 1e12])
                Ks[..., 0, 0] *= s
                Ks[..., 1, 1] *= s
            elif what == "means":
                choice = rng.random()
                if choice < 0.4:  # some at (or next to) a camera centre
                    cam = torch.linalg.inv(viewmats[..., 0, :, :])[..., :3, 3]
                    means = means.clone()
                    means[..., : max(1, N // 2), :] = cam[..., None, :] + 1e-4 * randn(N, 3)[..., : max(1, N // 2), :]
                    kw["near_plane"] = rng.choice([1e-8, 0.01])
                elif choice < 0.7:
                    means = means * rng.choice([1e3, 1e6])
                else:
                    means = means + rng.choice([1e-3, 50.0])  # shifted off-centre / off-screen
            elif what == "opacity":
                opacities = torch.full_like(opacities, rng.choice([0.0, 1.0, 1 / 255, 0.999]))
            elif what == "quats":
                quats = quats.clone()
                quats[..., ::2, :] = 0.0  # zero quaternions (normalised to zero: a point)
            elif what == "pile":  # many Gaussians at one point: the 0.99 clamp and the 1e-4 stop
                means = torch.zeros_like(means) + 1e-3 * randn(N, 3)
                opacities = torch.full_like(opacities, rng.choice([0.9, 0.99, 1.0]))
            elif what == "thin":
                width, height = rng.choice([(1, rng.randint(1, 200)), (rng.randint(1, 200), 1), (1, 1)])
                f = 0.5 * max(width, height) / math.tan(fov / 2)
                Ks[..., 0, 0], Ks[..., 1, 1] = f, f
                Ks[..., 0, 2], Ks[..., 1, 2] = width / 2, height / 2
            elif what == "covars":
                use_covars = True
            elif what == "many":  # more Gaussians, one camera: still cheap for the oracle
                N = rng.choice([60, 150])
                means = (torch.rand(batch + (N, 3), generator=g, dtype=torch.float64) - 0.5) * spread
                quats = torch.randn(batch + (N, 4), generator=g, dtype=torch.float64)
                scales = torch.full(batch + (N, 3), 0.05, dtype=torch.float64)
                opacities = torch.full(batch + (N,), 0.9, dtype=torch.float64)
                colors = torch.randn(batch + ((C, N, D) if per_camera else (N, D)), generator=g, dtype=torch.float64)

    covars = None
    if use_covars:
        from geal_splat._torch_impl import quat_scale_to_covariance

        sc = scales.clone()
        if kind == "extreme" and rng.random() < 0.5:
            sc[..., ::3, 2] = 0.0  # flat Gaussians: positive semi-definite, accepted
        covars = quat_scale_to_covariance(quats, sc)
        covars = 0.5 * (covars + covars.transpose(-1, -2))
        quats_arg, scales_arg = (None, None) if rng.random() < 0.5 else (quats, scales)
    else:
        quats_arg, scales_arg = quats, scales

    args = dict(means=means, quats=quats_arg, scales=scales_arg, opacities=opacities, colors=colors,
                viewmats=viewmats, Ks=Ks, width=width, height=height, backgrounds=backgrounds, covars=covars, **kw)
    args = {k: (v.to(dtype) if isinstance(v, torch.Tensor) else v) for k, v in args.items()}
    # covars built in float64 and rounded to float32 are still symmetric (both halves round alike).
    if rng.random() < 0.25:  # strided inputs: stride-0 expanded cameras, transposed-back copies
        notes.append("strided")
        if batch:
            args["Ks"] = args["Ks"][(0,) * len(batch)].expand(args["Ks"].shape)
            args["viewmats"] = args["viewmats"][(0,) * len(batch)].expand(args["viewmats"].shape)
        for k in ("means", "colors", "opacities"):
            x = args[k]
            if x.dim() >= 2:
                args[k] = x.transpose(-1, -2).contiguous().transpose(-1, -2)
    # Gradients wanted for every float input, or (one case in five) for a random subset.
    grad_subset = None
    if rng.random() < 0.2:
        grad_subset = [k for k in GRAD_KEYS if rng.random() < 0.4]

    expect_error = False
    if kind == "invalid":
        expect_error = True
        tensors = [k for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "backgrounds",
                               "covars") if isinstance(args[k], torch.Tensor) and args[k].numel() > 0]
        what = rng.choice(["nan", "shape", "dtype", "covars", "scalar", "size", "none", "mixed"])
        notes.append(what)
        if what == "nan" and tensors:
            k = rng.choice(tensors)
            x = args[k].contiguous().clone()  # (strided inputs: a flat view needs a dense copy)
            x.view(-1)[rng.randrange(x.numel())] = rng.choice([math.nan, math.inf, -math.inf])
            args[k] = x
            notes.append(k)
        elif what == "shape":
            k = rng.choice(["means", "opacities", "colors", "viewmats", "Ks"] + (["backgrounds"] if use_bg else []))
            x = args[k]

            def grow(t, dim):  # one more entry along dim (a slab of zeros: also when the dim is 0)
                shape = list(t.shape)
                shape[dim] = 1
                return torch.cat([t, t.new_zeros(shape)], dim=dim)

            if k == "colors":  # one Gaussian too many (D and a leading camera dim are free)
                args[k] = grow(x, -2)
            else:
                args[k] = grow(x, -1) if rng.random() < 0.5 else x.unsqueeze(0)
            notes.append(k)
        elif what == "dtype":
            k = rng.choice(["means", "opacities", "colors", "Ks"])
            args[k] = args[k].to(rng.choice([torch.float16, torch.int32, torch.bfloat16]))
            notes.append(k)
        elif what == "mixed":
            k = rng.choice(["opacities", "colors", "viewmats"])
            args[k] = args[k].to(torch.float32 if dtype == torch.float64 else torch.float64)
            notes.append(k)
        elif what == "covars":
            if N == 0:  # one Gaussian, to have a matrix to corrupt
                args["means"] = torch.zeros(batch + (1, 3), dtype=dtype)
                args["opacities"] = torch.full(batch + (1,), 0.5, dtype=dtype)
                args["colors"] = torch.ones(batch + ((C, 1, D) if per_camera else (1, D)), dtype=dtype)
                args["quats"] = torch.ones(batch + (1, 4), dtype=dtype)
                args["scales"] = torch.full(batch + (1, 3), 0.1, dtype=dtype)
                cov = torch.eye(3, dtype=torch.float64).expand(batch + (1, 3, 3)).clone() * 0.01
            else:
                from geal_splat._torch_impl import quat_scale_to_covariance

                cov = quat_scale_to_covariance(quats, scales).clone()
            flat = cov.reshape(-1, 3, 3)
            i = rng.randrange(flat.shape[0])
            bad = rng.choice(["asym", "neg", "indef"])
            notes.append(bad)
            s = flat[i].diagonal().abs().max().item() + 1e-3
            if bad == "asym":
                flat[i, 0, 2] += 0.3 * s
            elif bad == "neg":
                flat[i] = -flat[i] - 0.1 * s * torch.eye(3, dtype=flat.dtype)
            else:
                flat[i, 0, 1] = flat[i, 1, 0] = 3 * s
            args["covars"] = flat.reshape(cov.shape).to(dtype)
        elif what == "scalar":
            k, v = rng.choice([("width", 0), ("height", -3), ("width", 2.5), ("tile_size", 12), ("topk", -1),
                               ("eps2d", -0.1), ("eps2d", math.nan), ("near_plane", math.inf),
                               ("render_mode", "RGBD"), ("far_plane", 0.001)])
            args[k] = v
            if k == "far_plane":
                args["near_plane"] = 0.01
            notes.append(f"{k}={v}")
        elif what == "size":
            args["width"], args["height"] = rng.choice([(1, 2**31), (2**16, 2**16), (2**20, 2**20), (2**15, 2**16 + 1)])
            notes.append(f"{args['width']}x{args['height']}")
        elif what == "none":
            args["covars"] = None
            args[rng.choice(["quats", "scales"])] = None
    # gsplat features (issue 12), from a stream of their own so that the cases above stay as they were:
    # a gradient to viewmats (pose optimisation), antialiasing, radius_clip, the packed layout.
    extra = random.Random(seed + 7_919_000)
    view_grad = extra.random() < 0.3
    if extra.random() < 0.2:
        args["rasterize_mode"] = "antialiased"
        notes.append("antialiased")
    if extra.random() < 0.15:
        args["radius_clip"] = extra.choice([0.5, 2.0, 4.0])
        notes.append(f"radius_clip={args['radius_clip']}")
    if extra.random() < 0.5:
        args["packed"] = extra.random() < 0.5
    if view_grad:
        notes.append("viewmats_grad")
    return dict(seed=seed, kind=kind, dtype=str(dtype).replace("torch.", ""), notes=notes, args=args,
                expect_error=expect_error, grad_subset=grad_subset, view_grad=view_grad)


# ------------------------------------------------------------------------------ running a case


def _max_abs(t):
    return t.detach().abs().max().item() if t.numel() else 0.0


def _close(a, b, rtol, atol_rel, what, problems, scale=None):
    """Records a disagreement of a (kernel) with b (reference) beyond rtol and atol_rel x scale
    (scale: max|b| unless given)."""
    if a.shape != b.shape:
        problems.append(f"{what}: shape {tuple(a.shape)} vs oracle {tuple(b.shape)}")
        return
    if a.numel() == 0:
        return
    a, b = a.detach().double(), b.detach().double()
    atol = atol_rel * max(_max_abs(b) if scale is None else scale, 1e-30)
    err = (a - b).abs()
    bound = atol + rtol * b.abs()
    if not bool((err <= bound).all()):
        k = int((err - bound).argmax())
        problems.append(f"{what}: max excess at flat index {k}: kernel {a.reshape(-1)[k].item():.9g} vs oracle "
                        f"{b.reshape(-1)[k].item():.9g} (|diff| {err.reshape(-1)[k].item():.3g}, bound "
                        f"{bound.reshape(-1)[k].item():.3g})")


def _compare(got, ref, tol, topk, grads_on):
    """Problems of got = (render, alphas, meta, grads) against the reference ref (same layout)."""
    problems = []
    _close(got[0], ref[0], tol["rtol"], tol["atol"], "render", problems)
    _close(got[1], ref[1], tol["rtol"], tol["atol"], "alphas", problems)
    if topk > 0:
        _close(got[2]["topk_weights"], ref[2]["topk_weights"], tol["rtol"], tol["atol"], "topk_weights", problems)
    top = max([_max_abs(ref[3][k]) for k in grads_on] + [0.0])
    for k in grads_on:
        scale = max(_max_abs(ref[3][k]), tol["floor"] * top)
        _close(got[3][k], ref[3][k], tol["grad_rtol"], tol["grad_atol"], f"grad {k}", problems, scale=scale)
    return problems


def _forward_backward(fn, case_args, grads_on, cot_seed, **extra):
    import torch

    args = {k: (v.detach().clone().requires_grad_(k in grads_on) if isinstance(v, torch.Tensor) else v)
            for k, v in case_args.items()}
    a = dict(args)
    render, alphas, meta = fn(a.pop("means"), a.pop("quats"), a.pop("scales"), a.pop("opacities"), a.pop("colors"),
                              a.pop("viewmats"), a.pop("Ks"), a.pop("width"), a.pop("height"), **a, **extra)
    g = torch.Generator().manual_seed(cot_seed)
    loss = (render * torch.randn(render.shape, generator=g, dtype=torch.float64).to(render.dtype)).sum()
    loss = loss + (alphas * torch.randn(alphas.shape, generator=g, dtype=torch.float64).to(alphas.dtype)).sum()
    if loss.requires_grad:
        loss.backward()
    grads = {}
    for k in grads_on:
        x = args[k]
        grads[k] = x.grad if x.grad is not None else torch.zeros_like(x)
    return render, alphas, meta, grads


def run_case(seed: int, threads: int | None = None) -> dict:
    """Runs one case in this process; returns its result (status ok / rejected / fail_*)."""
    import torch

    import geal_splat
    from geal_splat import _torch_impl as oracle

    case = make_case(seed)
    if threads is None:
        threads = 1 + (seed % 4 == 3)  # mostly 1 thread; every fourth case 2
    torch.set_num_threads(threads)
    out = dict(seed=seed, kind=case["kind"], dtype=case["dtype"], notes=case["notes"], threads=threads)
    args = case["args"]
    grads_on = [k for k in GRAD_KEYS
                if isinstance(args.get(k), torch.Tensor) and args[k].is_floating_point()
                and args[k].dtype in (torch.float32, torch.float64)
                and (case["grad_subset"] is None or k in case["grad_subset"])]
    if case["view_grad"] and isinstance(args.get("viewmats"), torch.Tensor) and args["viewmats"].dtype in (
            torch.float32, torch.float64):
        grads_on.append("viewmats")
    out["grads"] = grads_on
    t0 = time.perf_counter()
    try:
        render, alphas, meta, grads = _forward_backward(geal_splat.rasterization, args, grads_on, seed)
    except (ValueError, TypeError) as e:
        out["time_s"] = time.perf_counter() - t0
        out["status"] = "rejected" if case["expect_error"] else "fail_rejected_valid"
        out["error"] = f"{type(e).__name__}: {e}"[:400]
        return out
    except Exception as e:  # RuntimeError from a C++ check, or worse: the Python layer should have caught it
        out["time_s"] = time.perf_counter() - t0
        out["status"] = "fail_other_exception"
        out["error"] = f"{type(e).__name__}: {e}"[:400] + "\n" + traceback.format_exc()[-800:]
        return out
    out["time_s"] = time.perf_counter() - t0
    out["nonempty"] = bool((alphas > 1e-3).any())
    if case["expect_error"]:
        out["status"] = "fail_accepted_invalid"
        return out
    problems = []
    for name, t in [("render", render), ("alphas", alphas)] + [(f"grad {k}", v) for k, v in grads.items()]:
        if not bool(torch.isfinite(t).all()):
            problems.append(f"{name} is not finite")
    if problems:
        out["status"] = "fail_nonfinite"
        out["problems"] = problems
        return out
    # Deterministic: the same forward again, bit for bit (by the same route: a viewmats gradient
    # projects through camera space, which rounds differently).
    with torch.set_grad_enabled("viewmats" in grads_on):
        a = {k: v for k, v in args.items()}
        if "viewmats" in grads_on:
            a["viewmats"] = a["viewmats"].detach().clone().requires_grad_(True)
        r2, al2, m2 = geal_splat.rasterization(a.pop("means"), a.pop("quats"), a.pop("scales"), a.pop("opacities"),
                                               a.pop("colors"), a.pop("viewmats"), a.pop("Ks"), a.pop("width"),
                                               a.pop("height"), **a)
    if not (torch.equal(r2, render.detach()) and torch.equal(al2, alphas.detach())):
        problems.append("forward differs when repeated")
    # The oracle on the same inputs and cotangents, in float64 (the reference, also for float32
    # cases). When the kernel disagrees, the oracle in float32 tells whether the case is
    # ill-conditioned: if the oracle itself moves by more than the float32 tolerance between the two
    # precisions, the digits compared are rounding noise (e.g. a det(Σ2D) that cancels to 1e-19 of
    # its terms), and the case is counted as such instead of as a disagreement.
    def cast(dt):
        return {k: (v.to(dt) if isinstance(v, torch.Tensor) else v) for k, v in args.items()}

    try:
        ref64 = _forward_backward(oracle.rasterization, cast(torch.float64), grads_on, seed)
    except Exception as e:
        out["status"] = "fail_oracle_exception"
        out["error"] = f"{type(e).__name__}: {e}"[:400]
        return out
    if not all(bool(torch.isfinite(t).all()) for t in [ref64[0], ref64[1], *ref64[3].values()]):
        out["status"] = "oracle_nonfinite"  # no reference: the kernel's finite result is not compared
        return out
    tol = TOL[case["dtype"]]
    got = (render, alphas, meta, grads)
    diff64 = _compare(got, ref64, tol, args["topk"], grads_on)
    out["status"] = "ok"
    if diff64:
        ref32 = _forward_backward(oracle.rasterization, cast(torch.float32), grads_on, seed)
        probe = _compare(ref32, ref64, TOL["float32"], args["topk"], grads_on)
        # A float32 case may also agree with the oracle in float32 (e.g. both cull a footprint
        # whose det overflows float32, which float64 renders).
        diff32 = _compare(got, ref32, tol, args["topk"], grads_on) if case["dtype"] == "float32" else diff64
        if not diff32:
            out["status"] = "ok_float32_oracle"
        elif probe:
            out["status"] = "ill_conditioned"
            out["problems"] = diff64[:4]
            out["oracle_float32_vs_float64"] = probe[:3]
        else:
            out["status"] = "fail_oracle"
            out["problems"] = diff64[:6]
    if problems:  # the repeat differed: never excused
        out["status"] = "fail_oracle"
        out["problems"] = problems + out.get("problems", [])
    return out


# ------------------------------------------------------------------------- child-process driver


def worker_main() -> None:
    """Reads seeds from stdin, one per line; writes one JSON result per line to stdout."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch  # noqa: F401  (import before the first case so that its time is not a case's)

    import geal_splat  # noqa: F401

    # The protocol gets its own descriptor; fd 1 and sys.stdout go to stderr, so that anything the
    # library prints (Python or C++) cannot corrupt it.
    sys.stdout.flush()
    real_stdout = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    real_stdout.write("ready\n")
    real_stdout.flush()
    for line in sys.stdin:
        seed = int(line)
        if seed == SELFTEST_CRASH:  # the harness's own test: a crash and a hang must be caught
            os.abort()
        if seed == SELFTEST_HANG:
            time.sleep(3600)
        try:
            result = run_case(seed)
        except Exception as e:  # a bug of the harness itself
            result = dict(seed=seed, status="fail_harness", error=f"{type(e).__name__}: {e}\n{traceback.format_exc()}")
        real_stdout.write(json.dumps(result) + "\n")
        real_stdout.flush()


class Worker:
    """One child process running cases; restarted after a crash or a hang."""

    def __init__(self, start_timeout: float):
        env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True, bufsize=1)
        self._stderr_tail = []
        line = self._readline(start_timeout)
        if line != "ready":
            raise RuntimeError(f"fuzz worker did not start: {line!r} {self.stderr_tail()}")

    def _readline(self, timeout: float):
        """A line of stdout, None on timeout, '' on EOF (the child died)."""
        deadline = time.monotonic() + timeout
        out = self.proc.stdout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([out, self.proc.stderr], [], [], left)
            if self.proc.stderr in ready:
                err = os.read(self.proc.stderr.fileno(), 65536).decode(errors="replace")
                if err:
                    self._stderr_tail = (self._stderr_tail + [err])[-20:]
            if out in ready:
                return out.readline().strip()

    def stderr_tail(self) -> str:
        return "".join(self._stderr_tail)[-1500:]

    def run(self, seed: int, timeout: float) -> dict:
        try:
            self.proc.stdin.write(f"{seed}\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            pass
        line = self._readline(timeout)
        if line is None:
            self.kill()
            return dict(seed=seed, status="hang", error=f"no result within {timeout:g} s")
        if line == "":
            rc = self.proc.wait(timeout=10)
            return dict(seed=seed, status="crash", returncode=rc, error=self.stderr_tail())
        return json.loads(line)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()  # the child this object started, by its pid
        self.proc.wait(timeout=10)

    def close(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=10)
        except Exception:
            self.kill()


def run_fuzz(seeds, timeout: float = 60.0, verbose: bool = False, log=None) -> dict:
    """Runs every seed in child processes; returns the summary and the per-case results."""
    results = []
    worker = None
    t0 = time.perf_counter()
    for seed in seeds:
        if worker is None:
            worker = Worker(start_timeout=120.0)
        r = worker.run(seed, timeout)
        if r["status"] in ("crash", "hang"):
            worker = None  # killed or dead: a fresh one for the next case
            try:  # what the case was (the child could not say)
                case = make_case(seed)
                r.update(kind=case["kind"], dtype=case["dtype"], notes=case["notes"])
            except Exception as e:
                r["notes"] = [f"make_case failed: {type(e).__name__}: {e}"]
        results.append(r)
        if log is not None and (verbose or r["status"] not in ("ok", "ok_float32_oracle", "rejected")):
            log.write(json.dumps(r) + "\n")
            log.flush()
    if worker is not None:
        worker.close()
    counts = {}
    for r in results:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    kinds = {}
    for r in results:
        k = kinds.setdefault(r.get("kind", "?"), {})
        k[r["status"]] = k.get(r["status"], 0) + 1
    failures = [r for r in results if r["status"] not in PASSING]
    summary = dict(
        cases=len(results),
        wall_s=round(time.perf_counter() - t0, 1),
        counts=counts,
        by_kind=kinds,
        crashes=counts.get("crash", 0),
        hangs=counts.get("hang", 0),
        nonfinite_without_exception=counts.get("fail_nonfinite", 0),
        oracle_disagreements=counts.get("fail_oracle", 0),
        compared_with_oracle=sum(r["status"] in ("ok", "ok_float32_oracle", "fail_oracle", "ill_conditioned")
                                 for r in results),
        agreed_only_with_float32_oracle=counts.get("ok_float32_oracle", 0),
        ill_conditioned=counts.get("ill_conditioned", 0),
        nonempty_renders=sum(bool(r.get("nonempty")) for r in results),
        failures=[r["seed"] for r in failures],
    )
    return dict(summary=summary, results=results)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--cases", type=int, default=1000, help="number of seeds, from --start (default 1000)")
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--seeds", type=int, nargs="*", help="run these seeds instead")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per case before it counts as a hang")
    p.add_argument("--json", help="write the summary and every result here")
    p.add_argument("--verbose", action="store_true", help="print every result, not only failures")
    args = p.parse_args(argv)
    if args.worker:
        worker_main()
        return 0
    seeds = args.seeds if args.seeds else range(args.start, args.start + args.cases)
    report = run_fuzz(seeds, timeout=args.timeout, verbose=args.verbose, log=sys.stdout)
    s = report["summary"]
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    print(json.dumps({k: v for k, v in s.items() if k != "failures"}, indent=1))
    print(f"failures: {s['failures'][:50]}{' ...' if len(s['failures']) > 50 else ''}")
    return 0 if not s["failures"] else 1


if __name__ == "__main__":
    sys.exit(main())
