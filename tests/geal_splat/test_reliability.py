"""Issue 13, items 5-7: empty renders in every mode, finite gradients for degenerate float32
footprints, validated covariances, a bounded output size; and build_info()'s real flags."""
import math
import os
import subprocess
import sys
import time

import pytest
import torch

import geal_splat
from geal_splat import _C
from geal_splat import _torch_impl as ref
from splat_scene import call, make_scene

_ops = torch.ops.geal_splat
MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
GRAD_KEYS = ("means", "quats", "scales", "opacities", "colors", "backgrounds")


def _expected_background(render_mode, bg, shape):
    """What a render with no visible Gaussian holds: the background in the colour channels, 0 depth."""
    if render_mode in ("D", "ED"):
        return torch.zeros(shape, dtype=bg.dtype)
    full = bg if render_mode == "RGB" else torch.cat([bg, torch.zeros_like(bg[..., :1])], dim=-1)
    return full[..., None, None, :].expand(shape)


def _render_with_grads(fn, s, **kw):
    """Render with gradients on every input, back-propagate random cotangents; returns (render, alphas, meta, grads)."""
    inputs = {k: s[k].clone().requires_grad_() for k in GRAD_KEYS if s.get(k) is not None}
    inputs.update(kw)
    render, alphas, meta = call(fn, s, **inputs)
    g = torch.Generator().manual_seed(1)
    loss = (render * torch.randn(render.shape, generator=g, dtype=render.dtype)).sum()
    loss = loss + (alphas * torch.randn(alphas.shape, generator=g, dtype=alphas.dtype)).sum()
    if loss.requires_grad:  # the oracle builds no graph when every Gaussian is culled in a depth-only mode
        loss.backward()
    # Inputs a mode does not use (colours and backgrounds in "D"/"ED") get no gradient.
    return render, alphas, meta, {k: v.grad for k, v in inputs.items()
                                  if isinstance(v, torch.Tensor) and v.requires_grad and v.grad is not None}


# ------------------------------------------------------------------ item 5: N = 0, every mode


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("render_mode", MODES)
@pytest.mark.parametrize("d", [1, 3, 5])
def test_zero_gaussians_every_mode(render_mode, dtype, d):
    s = make_scene(batch=(2,), n=0, n_cams=3, d=d, width=19, height=11, dtype=dtype)
    render, alphas, meta, grads = _render_with_grads(geal_splat.rasterization, s, render_mode=render_mode, topk=2)
    assert torch.equal(render, _expected_background(render_mode, s["backgrounds"], render.shape))
    assert (alphas == 0).all() and (meta["topk_ids"] == -1).all() and (meta["topk_weights"] == 0).all()
    assert grads["means"].shape == (2, 0, 3)
    if render_mode not in ("D", "ED"):
        assert grads["colors"].shape == (2, 0, d)
    # Without a background the colour channels are 0 too.
    s_nobg = dict(s, backgrounds=None)
    render0, _, _ = call(geal_splat.rasterization, s_nobg, render_mode=render_mode)
    assert (render0 == 0).all()


@pytest.mark.parametrize("render_mode", MODES)
def test_zero_gaussians_background_gradient(render_mode):
    s = make_scene(batch=(2,), n=0, n_cams=2, d=3, width=12, height=10, dtype=torch.float64)
    bg = s["backgrounds"].clone().requires_grad_()
    render, alphas, _ = call(geal_splat.rasterization, s, backgrounds=bg, render_mode=render_mode)
    cot = torch.randn(render.shape, dtype=render.dtype, generator=torch.Generator().manual_seed(0))
    if render_mode in ("D", "ED"):  # the background is not used in the depth-only modes
        assert not render.requires_grad
    else:
        (render * cot).sum().backward()
        torch.testing.assert_close(bg.grad, cot[..., :3].sum((-3, -2)), rtol=1e-12, atol=1e-12)


def _cull_all(s, how):
    if how == "behind":
        viewmats = s["viewmats"].clone()
        viewmats[..., :3, :] *= -1  # the cameras look away from the scene
        viewmats[..., 3, :] = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=viewmats.dtype)
        return dict(s, viewmats=viewmats)
    if how == "opacity":
        return dict(s, opacities=torch.full_like(s["opacities"], 1 / 300))
    if how == "far":
        return dict(s, far_plane=0.5)
    if how == "offscreen":
        return dict(s, means=s["means"] + torch.tensor([50.0, 0.0, 0.0], dtype=s["means"].dtype))
    raise ValueError(how)


@pytest.mark.parametrize("render_mode", MODES)
@pytest.mark.parametrize("how", ["behind", "opacity", "far", "offscreen"])
def test_every_gaussian_culled_every_mode(render_mode, how):
    s = _cull_all(make_scene(batch=(2,), n=8, n_cams=2, d=3, width=14, height=10, dtype=torch.float32), how)
    render, alphas, meta, grads = _render_with_grads(geal_splat.rasterization, s, render_mode=render_mode, topk=1)
    assert torch.equal(render, _expected_background(render_mode, s["backgrounds"], render.shape))
    assert (alphas == 0).all() and (meta["topk_ids"] == -1).all()
    for k, g in grads.items():
        assert torch.isfinite(g).all(), k
    r_ref, a_ref, _ = call(ref.rasterization, s, render_mode=render_mode)
    assert torch.equal(render, r_ref) and torch.equal(alphas, a_ref)


# ------------------------------------------- item 6: degenerate float32 footprints, finite gradients


DEGENERATE = {
    "eps2d=0, scales 1e-8": dict(eps2d=0.0, scale=1e-8),
    "eps2d=1e-12, scales 1e-8": dict(eps2d=1e-12, scale=1e-8),
    "eps2d=0, scales 1e-7": dict(eps2d=0.0, scale=1e-7),
    "eps2d=1e-12, scales 1e-7": dict(eps2d=1e-12, scale=1e-7),
    "eps2d=1e30": dict(eps2d=1e30, scale=0.05),
    "focal x 1e12": dict(eps2d=0.3, scale=0.05, focal=1e12),
}


@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED", "D"])
@pytest.mark.parametrize("case", list(DEGENERATE))
def test_degenerate_float32_footprints_give_finite_gradients(case, render_mode):
    c = DEGENERATE[case]
    s = make_scene(batch=(2,), n=10, n_cams=2, d=3, width=16, height=12, dtype=torch.float32, seed=4,
                   scale=(c["scale"], 1.5 * c["scale"]))
    if "focal" in c:
        Ks = s["Ks"].clone()
        Ks[..., 0, 0] *= c["focal"]
        Ks[..., 1, 1] *= c["focal"]
        s["Ks"] = Ks
    render, alphas, meta, grads = _render_with_grads(geal_splat.rasterization, s, eps2d=c["eps2d"],
                                                     render_mode=render_mode, packed=False)
    assert torch.isfinite(render).all() and torch.isfinite(alphas).all()
    for k, g in grads.items():
        assert torch.isfinite(g).all(), f"{case}: gradient of {k} is not finite"
    # The forward is (all but) empty: points too small to reach a pixel centre, or footprints that
    # overflow float32 and are culled (every one of them).
    assert alphas.max() < 1e-3
    if c["eps2d"] >= 1e30 or "focal" in c:
        assert (meta["radii"] == 0).all()
    # Gradients of the shape are zero (nothing reaches a pixel), not NaN.
    for k in ("quats", "scales", "opacities", "colors"):
        if k in grads:
            assert grads[k].abs().max() < 1e-3, k
    # The oracle culls the same overflowing footprints, renders the same, and its gradients are finite too.
    r_ref, a_ref, _, g_ref = _render_with_grads(ref.rasterization, s, eps2d=c["eps2d"], render_mode=render_mode)
    torch.testing.assert_close(render, r_ref, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(alphas, a_ref, rtol=1e-5, atol=1e-6)
    for k, g in g_ref.items():
        assert torch.isfinite(g).all(), f"oracle: {case}: gradient of {k}"


def test_small_footprints_still_match_the_oracle_in_float64():
    """The conic gradient as -Q (vQ Q) (no 1 / det^2): same values as the oracle on a normal scene
    with footprints from sub-pixel to large, in float64."""
    s = make_scene(batch=(2,), n=20, n_cams=2, d=3, width=20, height=16, dtype=torch.float64, seed=9,
                   scale=(0.002, 0.2))
    _, _, _, g = _render_with_grads(geal_splat.rasterization, s, eps2d=0.05, render_mode="RGB+ED")
    _, _, _, g_ref = _render_with_grads(ref.rasterization, s, eps2d=0.05, render_mode="RGB+ED")
    for k in g_ref:
        scale = g_ref[k].abs().max().item()
        assert scale > 0, k
        torch.testing.assert_close(g[k], g_ref[k], rtol=1e-7, atol=1e-8 * scale, msg=k)


# --------------------------------------------------------------------- item 7: covars validated


def _covars_from(s):
    return ref.quat_scale_to_covariance(s["quats"], s["scales"])


def test_valid_covars_match_quats_and_scales():
    s = make_scene(batch=(2,), n=10, n_cams=2, d=3, width=14, height=12, dtype=torch.float64, seed=2)
    cov = _covars_from(s)
    cov[0, 3] = 0.0  # a point: positive semi-definite, accepted
    # a flat Gaussian (one zero scale), slightly asymmetric within the tolerance
    flat = ref.quat_scale_to_covariance(s["quats"][1, 4], torch.tensor([0.1, 0.05, 0.0], dtype=torch.float64))
    flat[0, 1] += 1e-8
    cov[1, 4] = flat
    r1, a1, _ = call(geal_splat.rasterization, s, quats=None, scales=None, covars=cov)
    r2, a2, _ = call(ref.rasterization, s, quats=None, scales=None, covars=cov)
    torch.testing.assert_close(r1, r2, rtol=1e-9, atol=1e-10)
    assert a1.max() > 0.3


BAD_COVARS = {
    "asymmetric": lambda c: c.__setitem__((0, 1), c[0, 1] + 0.5 * c[0, 0]),
    "negative variance": lambda c: c.__setitem__((2, 2), -c[2, 2]),
    "indefinite": lambda c: (c.__setitem__((0, 1), 2.0 * math.sqrt(c[0, 0] * c[1, 1])),
                             c.__setitem__((1, 0), 2.0 * math.sqrt(c[0, 0] * c[1, 1]))),
    "negative definite": lambda c: c.mul_(-1),
    "zero diagonal, off-diagonal set": lambda c: (c.zero_(), c.__setitem__((0, 1), 1.0), c.__setitem__((1, 0), 1.0)),
}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", list(BAD_COVARS))
def test_bad_covars_rejected_by_kernel_and_oracle(kind, dtype):
    s = make_scene(batch=(2,), n=6, n_cams=2, d=3, width=12, height=10, dtype=dtype, seed=1)
    cov = _covars_from(s)
    BAD_COVARS[kind](cov[1, 2])  # matrix 1 * 6 + 2 = 8 over the leading dims
    pattern = r"covars must hold symmetric positive semi-definite .*matrix 8 "
    with pytest.raises(ValueError, match=pattern):
        call(geal_splat.rasterization, s, quats=None, scales=None, covars=cov)
    with pytest.raises(ValueError, match=pattern):
        call(ref.rasterization, s, quats=None, scales=None, covars=cov)
    # A direct op call (what torch.compile runs) raises too.
    with pytest.raises(RuntimeError, match="covars must hold symmetric positive semi-definite"):
        _ops.projection_ewa(s["means"], None, None, cov, s["viewmats"], s["Ks"], 12, 10, 0.3, 0.01, 1e10)


def test_covariance_rule_kernel_and_oracle_agree():
    """The C++ rule and the oracle's (written separately) classify random matrices alike."""
    g = torch.Generator().manual_seed(0)
    a = torch.randn(4000, 3, 3, dtype=torch.float64, generator=g)
    cov = a @ a.transpose(-1, -2)
    cov[:1000] += 0.3 * torch.randn(1000, 3, 3, dtype=torch.float64, generator=g)  # often asymmetric / indefinite
    sym = torch.randn(1000, 3, 3, dtype=torch.float64, generator=g)
    cov[1000:2000] = sym + sym.transpose(-1, -2)  # symmetric, usually indefinite
    kernel_bad = torch.tensor([_C.first_bad_covariance(c) == 0 for c in cov[:, None]])
    oracle_bad = ref.bad_covariances(cov)
    assert torch.equal(kernel_bad, oracle_bad)
    assert 500 < int(oracle_bad.sum()) < 2000 and not oracle_bad[2000:].any()


# ------------------------------------------------------------------ item 7: output size bound


@pytest.mark.parametrize("width,height,kw,per_pixel", [
    (1, 2**31, {}, 4),  # the height 2^31: RGB D = 3 + alpha
    (2**15, 2**15 + 1, dict(render_mode="D"), 2),
    (4096, 4096, dict(topk=64), 3 + 1 + 128),
])
def test_oversized_output_refused_up_front(width, height, kw, per_pixel):
    s = make_scene(batch=(2,), n=6, n_cams=2, d=3, dtype=torch.float32)
    n = 4 * width * height * per_pixel
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=f"output too large: 4 images x {height} x {width} pixels x {per_pixel} "
                                         f"values .* = {n:,} elements"):
        call(geal_splat.rasterization, s, width=width, height=height, **kw)
    assert time.perf_counter() - t0 < 1.0


def test_oversized_output_allocates_nothing():
    """height 2^31 used to allocate ~3 GB before failing: the peak RSS must not move."""
    code = (
        "import resource, torch, geal_splat\n"
        "from splat_scene import make_scene, call\n"
        "s = make_scene(batch=(2,), n=6, n_cams=2, d=3, dtype=torch.float32)\n"
        "call(geal_splat.rasterization, s)\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "for h in (2**31, 2**40):\n"
        "    try:\n"
        "        call(geal_splat.rasterization, s, width=1, height=h)\n"
        "    except ValueError as e:\n"
        "        assert 'output too large' in str(e)\n"
        "    else:\n"
        "        raise SystemExit('not refused')\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)\n"
    )
    env = dict(os.environ, PYTHONPATH=os.path.dirname(__file__), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.split()[-1]) < 50_000  # KiB: under 50 MB more than a tiny render's peak


def test_oversized_output_refused_by_the_ops():
    """Direct op calls (torch.compile's path) refuse before allocating, with the size."""
    m2d = torch.zeros(1, 0, 2)
    con = torch.zeros(1, 0, 3)
    with pytest.raises(RuntimeError, match="output too large: 1 images x 1073741825 x 2 pixels x 2 values"):
        _ops.intersect_tiles(m2d, con, torch.zeros(1, 0), torch.zeros(1, 0), torch.zeros(1, 0, dtype=torch.int32),
                             2, 2**30 + 1, 16)
    with pytest.raises(RuntimeError, match="output too large"):
        _ops.rasterize_to_pixels(m2d, con, torch.zeros(1, 0, 3), torch.zeros(1, 0), None, None,
                                 torch.zeros(1, 1, 1, dtype=torch.int64), torch.zeros(0, dtype=torch.int32),
                                 2**16, 2**15 + 1, 16, 0, False, False)


def test_largest_allowed_size_is_the_stated_bound():
    assert geal_splat._validation.MAX_OUTPUT_ELEMENTS == 2**31
    # Just under the bound the check passes (the kernel is not run: the scene is validated only).
    from geal_splat._validation import check_output_size
    check_output_size(1, 2**14, 2**15, 3, 0)  # 2^29 pixels x 4 values = 2^31
    with pytest.raises(ValueError):
        check_output_size(1, 2**14, 2**15 + 1, 3, 0)


# ---------------------------------------------------------------------------------- build_info


def test_build_info_reports_the_real_flags():
    flags = geal_splat.build_info()["flags"]
    # setup.py's own flags (not reconstructible from predefined macros) must be there.
    for flag in ("-std=c++20", "-fvisibility=hidden", "-fno-wrapv"):
        assert flag in flags.split(), flags
