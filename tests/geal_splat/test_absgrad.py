"""gsplat's absgrad (AbsGS): ``rasterization(..., absgrad=True)`` leaves on ``meta["means2d"]`` an
``.absgrad`` with, per Gaussian and camera, Σ over pixels of |each pixel's term of dL/dmeans2d| per
component. Checked against the dense oracle (plain autograd on per-pixel copies of the means), by
the triangle inequality, on a one-pixel image (where it is |grad|), across thread counts and ISA
paths, in both packed layouts, and in a short densification run."""
import os
import subprocess
import sys

import pytest
import torch

import geal_splat
from geal_splat import _torch_impl as oracle
from geal_splat import ops
from geal_splat.strategy import DensifyStrategy
from test_vs_oracle import make_scene

OPS = torch.ops.geal_splat


def _render(impl, scene, cot_seed=3, dtype=None, **kw):
    """Renders with requires_grad means, backprops a random linear loss of colours and alphas;
    returns (meta, means2d grad) with meta["means2d"] kept."""
    s = {k: (v.to(dtype) if dtype is not None and torch.is_tensor(v) else v) for k, v in scene.items()}
    s["means"] = s["means"].detach().clone().requires_grad_(True)
    render, alphas, meta = impl(**s, **kw)
    meta["means2d"].retain_grad()
    g = torch.Generator().manual_seed(cot_seed)
    cot = torch.randn(render.shape, generator=g, dtype=torch.float64).to(render.dtype)
    cot_a = torch.randn(alphas.shape, generator=g, dtype=torch.float64).to(render.dtype)
    ((render * cot).sum() + (alphas * cot_a).sum()).backward()
    return meta


def _reference(scene, **kw):
    kw.pop("packed", None)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _render(oracle.rasterization, scene, dtype=torch.float64, absgrad=True, **kw)
    finally:
        torch.set_num_threads(threads)


CASES = [
    # (batch, n_cams, d, render_mode, extra)
    ((), 1, 3, "RGB", {}),
    ((), 2, 1, "RGB+ED", {}),
    ((2,), 2, 4, "RGB+D", {}),
    ((2,), 3, 7, "RGB", dict(per_camera_colors=True)),
    ((2, 1), 2, 2, "ED", {}),
]


@pytest.mark.parametrize("batch,n_cams,d,render_mode,extra", CASES)
def test_absgrad_matches_oracle_float64(batch, n_cams, d, render_mode, extra):
    scene = make_scene(batch=batch, n=30, n_cams=n_cams, d=d, seed=11 + d, **extra)
    if render_mode in ("D", "ED"):
        scene["colors"], scene["backgrounds"] = None, None
    meta = _render(geal_splat.rasterization, scene, packed=False, absgrad=True, render_mode=render_mode)
    ref = _reference(scene, render_mode=render_mode)
    got, want = meta["means2d"].absgrad, ref["means2d"].absgrad
    assert got.shape == batch + (n_cams, 30, 2) and got.dtype == torch.float64
    assert want.abs().max() > 0
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-12 * want.abs().max().item())
    # The ordinary gradient is unchanged by asking for absgrad.
    torch.testing.assert_close(meta["means2d"].grad, ref["means2d"].grad, rtol=1e-8, atol=1e-11)


@pytest.mark.parametrize("d,render_mode", [(3, "RGB"), (6, "RGB+ED"), (40, "RGB")])
def test_absgrad_matches_oracle_float32(d, render_mode, isa_path):
    scene = make_scene(batch=(2,), n=40, n_cams=2, d=d, width=40, height=24, seed=5 + d, dtype=torch.float32)
    meta = _render(geal_splat.rasterization, scene, packed=False, absgrad=True, render_mode=render_mode)
    ref = _reference(scene, render_mode=render_mode)
    got, want = meta["means2d"].absgrad, ref["means2d"].absgrad
    assert got.dtype == torch.float32 and want.abs().max() > 0
    torch.testing.assert_close(got.double(), want, rtol=2e-4, atol=2e-5 * want.abs().max().item())


@pytest.mark.parametrize("all_visible", [False, True])
@pytest.mark.parametrize("packed", [False, True])
def test_absgrad_bounds_the_gradient_and_follows_meta_layout(packed, all_visible):
    # all_visible: packed meta["means2d"] is then a view of the projection's output (no gather).
    scene = make_scene(batch=(2,), n=40, n_cams=3, d=3, width=32, height=24, seed=8,
                       spread=0.5 if all_visible else 2.0)
    meta = _render(geal_splat.rasterization, scene, packed=packed, absgrad=True)
    assert bool(meta["valid"].all()) == all_visible
    ab, grad = meta["means2d"].absgrad, meta["means2d"].grad
    assert ab.shape == meta["means2d"].shape == grad.shape
    if packed:
        assert ab.shape == (meta["gaussian_ids"].numel(), 2)
        dense = _render(geal_splat.rasterization, scene, packed=False, absgrad=True)
        valid = dense["valid"]
        torch.testing.assert_close(ab, dense["means2d"].absgrad[valid], rtol=0, atol=0)
    # Triangle inequality, per Gaussian, camera and component: |Σ terms| <= Σ |terms|; strictly
    # larger somewhere (pixels on both sides of a mean cancel in the plain gradient).
    assert (ab >= grad.abs() * (1 - 1e-12)).all()
    assert (ab > grad.abs() * 1.5 + 1e-12).any()
    assert (ab >= 0).all()


def test_absgrad_is_abs_grad_on_a_single_pixel():
    scene = make_scene(n=12, n_cams=2, width=1, height=1, spread=0.05, seed=4)
    meta = _render(geal_splat.rasterization, scene, packed=False, absgrad=True)
    ab, grad = meta["means2d"].absgrad, meta["means2d"].grad
    assert grad.abs().max() > 0
    torch.testing.assert_close(ab, grad.abs(), rtol=1e-12, atol=0)


def _projected_and_binned(s, width, height):
    """One camera's projected Gaussians of scene ``s`` and their tile lists, as the raster ops take them."""
    m2, con, dep, radii = ops.project(s["means"][None], s["quats"][None], s["scales"][None], None,
                                      s["viewmats"][None], s["Ks"][None], width, height)
    m2, con, dep, radii = m2[0], con[0], dep[0], radii[0].amax(-1)
    opac = s["opacities"][None]
    off, ids = ops.intersect_tiles(m2, con, opac, dep, radii, width, height)
    return m2, con, dep, opac, off, ids


def test_absgrad_false_sets_no_attribute():
    scene = make_scene(n=12, n_cams=2, seed=4)
    for packed in (False, True):
        meta = _render(geal_splat.rasterization, scene, packed=packed)
        assert meta["means2d"].grad is not None
        assert not hasattr(meta["means2d"], "absgrad")
    # The op computes nothing (an empty tensor) unless asked.
    s = make_scene(n=12, n_cams=1, seed=4)
    m2, con, dep, opac, off, ids = _projected_and_binned(s, 20, 16)
    col = s["colors"][None]
    v = torch.randn(1, 16, 20, 3, dtype=torch.float64)
    va = torch.randn(1, 16, 20, 1, dtype=torch.float64)
    plain = OPS.rasterize_to_pixels_backward(m2, con, col, opac, None, None, off, ids, 20, 16, 16, False, v, va,
                                             None, None, None)
    asked = OPS.rasterize_to_pixels_backward(m2, con, col, opac, None, None, off, ids, 20, 16, 16, False, v, va,
                                             None, None, None, True)
    assert plain[6].numel() == 0 and asked[6].shape == (1, 12, 2)
    for a, b in zip(plain[:6], asked[:6]):
        torch.testing.assert_close(a, b, rtol=1e-14, atol=0)


def test_absgrad_op_opcheck():
    s = make_scene(n=12, n_cams=1, seed=6)
    m2, con, dep, opac, off, ids = _projected_and_binned(s, 20, 16)
    v = torch.randn(1, 16, 20, 4, dtype=torch.float64)
    va = torch.randn(1, 16, 20, 1, dtype=torch.float64)
    torch.library.opcheck(OPS.rasterize_to_pixels_backward,
                          (m2, con, s["colors"][None], opac, dep, None, off, ids, 20, 16, 16, True, v, va, None, None,
                           None, True),
                          test_utils=("test_schema", "test_faketensor"))


def _op_absgrad(threads, keep_hits, scene):
    m2, con, dep, radii, opac, colors, bg, off, ids, v, va = scene
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        fwd = OPS.rasterize_to_pixels(m2, con, colors, opac, dep, bg, off, ids, 96, 96, 16, 0, True, keep_hits)
        return OPS.rasterize_to_pixels_backward(m2, con, colors, opac, dep, bg, off, ids, 96, 96, 16, True, v, va,
                                                fwd[4], fwd[5], fwd[6], True)
    finally:
        torch.set_num_threads(old)


def _big_scene(I=12, N=1500, d=6):
    s = make_scene(batch=(2,), n=N, n_cams=I // 2, d=d, width=96, height=96, seed=2, dtype=torch.float32,
                   spread=1.0)
    with torch.no_grad():
        m2, con, dep, radii = ops.project(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"], 96, 96)
    m2, con, dep, radii = m2.reshape(I, N, 2), con.reshape(I, N, 3), dep.reshape(I, N), radii.amax(-1).reshape(I, N)
    opac, colors, bg = s["opacities"], s["colors"], s["backgrounds"].reshape(I, d)
    off, ids = ops.intersect_tiles(m2, con, opac, dep, radii, 96, 96)
    g = torch.Generator().manual_seed(2)
    v, va = torch.randn(I, 96, 96, d + 1, generator=g), torch.randn(I, 96, 96, 1, generator=g)
    return m2, con, dep, radii, opac, colors, bg, off, ids, v, va


def test_absgrad_thread_count_determinism_float32(isa_path):
    """1 thread (direct sink) and 2 threads (per-entry buffers when units are few) give the same
    bits, with the hit log and with the replay."""
    scene = _big_scene()
    for keep_hits in (True, False):
        one = _op_absgrad(1, keep_hits, scene)
        two = _op_absgrad(2, keep_hits, scene)
        assert one[6].abs().max() > 0
        for a, b in zip(one, two):
            assert torch.equal(a, b)
    # The few-units case with many threads: one image, buffered reduction.
    small = tuple(x[:1] if torch.is_tensor(x) and x.dim() > 0 and x.shape[0] == 12 else x for x in scene)
    m2, con, dep, radii, opac, colors, bg, _, _, v, va = small
    off, ids = ops.intersect_tiles(m2, con, opac[:1], dep, radii, 96, 96)
    small = (m2, con, dep, radii, opac[:1], colors[:1], bg, off, ids, v, va)
    assert torch.equal(_op_absgrad(1, True, small)[6], _op_absgrad(4, True, small)[6])


def test_absgrad_isa_paths_agree():
    """Every ISA path this CPU runs gives the float32 absgrad of the baseline within float rounding
    (and float64 is the same kernels on every path)."""
    info = geal_splat.build_info()
    paths = [p for p in info["isa_compiled"] if p in info["isa_available"]]
    scene = _big_scene(I=4, N=600)
    before = geal_splat.current_isa()
    results = {}
    try:
        for p in paths:
            geal_splat.set_isa(p)
            results[p] = _op_absgrad(1, True, scene)
    finally:
        geal_splat.set_isa(before)
    base = results["baseline"]
    assert base[6].abs().max() > 0
    for p, r in results.items():
        torch.testing.assert_close(r[6], base[6], rtol=1e-4, atol=1e-5 * base[6].abs().max().item())
        torch.testing.assert_close(r[0], base[0], rtol=1e-4, atol=1e-5 * base[0].abs().max().item())


def test_absgrad_isa_forced_by_environment():
    """GEAL_SPLAT_ISA=baseline in a fresh process gives the same absgrad as set_isa('baseline')."""
    code = (
        "import torch, geal_splat, sys\n"
        "sys.path.insert(0, %r)\n"
        "from test_absgrad import _big_scene, _op_absgrad\n"
        "assert geal_splat.current_isa() == 'baseline'\n"
        "torch.save(_op_absgrad(1, True, _big_scene(I=2, N=300))[6], sys.argv[1])\n"
    ) % os.path.dirname(__file__)
    out = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"absgrad_{os.getpid()}.pt")
    env = dict(os.environ, GEAL_SPLAT_ISA="baseline", OMP_NUM_THREADS="1")
    subprocess.run([sys.executable, "-c", code, out], check=True, env=env, timeout=300)
    try:
        forced = torch.load(out)
    finally:
        os.remove(out)
    before = geal_splat.current_isa()
    try:
        geal_splat.set_isa("baseline")
        here = _op_absgrad(1, True, _big_scene(I=2, N=300))[6]
    finally:
        geal_splat.set_isa(before)
    assert torch.equal(forced, here)


def test_absgrad_with_viewmats_gradient_and_antialiased():
    """The camera-space projection path (viewmats with requires_grad) and antialiasing keep absgrad."""
    scene = make_scene(batch=(2,), n=20, n_cams=2, seed=9)
    scene["viewmats"] = scene["viewmats"].clone().requires_grad_(True)
    meta = _render(geal_splat.rasterization, scene, packed=True, absgrad=True, rasterize_mode="antialiased")
    ref = _reference(scene, rasterize_mode="antialiased")
    torch.testing.assert_close(meta["means2d"].absgrad, ref["means2d"].absgrad[ref["valid"]], rtol=1e-8,
                               atol=1e-12)


def test_densification_with_absgrad_grows():
    """A short fit whose strategy reads absgrad (threshold 0.0008) grows Gaussians, more of them than
    the plain gradient does at the same threshold (absgrad >= |grad|)."""
    from geal_splat.fitting import FitConfig, fit_3dgs

    grown = {}
    for absgrad in (True, False):
        cfg = FitConfig(steps=31, n_init=150, n_truth=3000, width=32, height=32)
        cfg.strategy = DensifyStrategy(absgrad=absgrad, grow_grad2d=8e-4, grow_scale3d=0.01, prune_opa=0.02,
                                       prune_scale3d=0.3, refine_start=30, refine_stop=200, refine_every=30,
                                       max_gaussians=4000)
        out = fit_3dgs(cfg)
        grown[absgrad] = out["cloned"] + out["split"]
        assert out["n_gaussians"] == 150 + grown[absgrad] - out["pruned"]
    assert grown[True] > 0 and grown[True] > grown[False]


def test_strategy_absgrad_needs_the_attribute():
    scene = make_scene(n=12, n_cams=1, seed=4)
    meta = _render(geal_splat.rasterization, scene, packed=False)
    strat = DensifyStrategy(absgrad=True)
    with pytest.raises(ValueError, match="absgrad=True"):
        strat._accumulate(meta, 12)
    meta = _render(geal_splat.rasterization, scene, packed=True, absgrad=True)
    strat._accumulate(meta, 12)
    plain = DensifyStrategy()
    plain._accumulate(meta, 12)
    assert (strat.grad2d >= plain.grad2d * (1 - 1e-12)).all() and (strat.grad2d > plain.grad2d).any()


def test_absgrad_under_torch_compile_with_a_graph_break():
    """torch.compile (fullgraph=False) runs absgrad's autograd Function eagerly (a graph break: its
    backward sets an attribute on a tensor outside it, which dynamo does not trace) and gives
    eager's values."""
    torch._dynamo.reset()
    scene = make_scene(n=20, n_cams=2, width=24, height=20, seed=95, dtype=torch.float32)

    def f(means):
        render, _, meta = geal_splat.rasterization(means, scene["quats"], scene["scales"], scene["opacities"],
                                                   scene["colors"], scene["viewmats"], scene["Ks"], 24, 20,
                                                   packed=False, absgrad=True)
        return render, meta["means2d"]

    outs = []
    for fn in (torch.compile(f, backend="aot_eager"), f):
        m = scene["means"].clone().requires_grad_()
        render, m2 = fn(m)
        render.sum().backward()
        outs.append(m2.absgrad)
    torch._dynamo.reset()
    assert outs[1].abs().max() > 0
    torch.testing.assert_close(outs[0], outs[1])
