"""The ISA paths of the compositing, projection and binning kernels (baseline / avx2 / avx512, csrc/isa_dispatch.h).

Forcing a path (GEAL_SPLAT_ISA at import, geal_splat.set_isa after), its errors, the paths'
agreement with each other and with the float64 oracle in float32, bitwise thread-count determinism
on each path, and a check of the built library: no instruction wider than the x86-64 baseline
outside the dispatched kernels (the default build has no -march=native).

Where the paths may differ: avx2 and avx512 contract multiply-adds into FMA (the baseline SSE2 path
has no FMA), and the lane width sets the order of the vector reductions (the backward's per-hit sums,
the wide-channel dot products), so float32 results differ in the last bits; a pixel whose alpha lies
within that rounding of the 1/255 skip or the 1e-4 stop can then take a Gaussian one path skips.
Hence a tolerance between paths, and bit-for-bit only within one path.
"""
import os
import re
import shutil
import subprocess
import sys

import pytest
import torch

import geal_splat
from splat_scene import make_scene
from test_vs_oracle import assert_close_scaled, check, run_both
from test_vs_oracle import make_scene as oracle_scene

INFO = geal_splat.build_info()
COMPILED, AVAILABLE = INFO["isa_compiled"], INFO["isa_available"]
OPS = torch.ops.geal_splat


def per_path():
    return [pytest.param(p, marks=() if p in AVAILABLE else pytest.mark.skip(reason=f"this CPU cannot run {p}"),
                         id=p) for p in COMPILED]


def on_path(path, fn):
    before = geal_splat.current_isa()
    geal_splat.set_isa(path)
    try:
        return fn()
    finally:
        geal_splat.set_isa(before)


def _import_with(value):
    env = dict(os.environ, GEAL_SPLAT_ISA=value)
    code = "import geal_splat; i = geal_splat.build_info(); print(i['isa'], i['simd'])"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_build_info_names_the_paths():
    assert "baseline" in AVAILABLE and set(AVAILABLE) <= set(COMPILED)
    assert INFO["isa"] in AVAILABLE
    assert INFO["isa"] == AVAILABLE[-1] or "GEAL_SPLAT_ISA" in os.environ  # the widest by default
    assert "-march=native" not in INFO["flags"]


@pytest.mark.parametrize("path", per_path())
def test_environment_variable_forces_the_path(path):
    r = _import_with(path)
    assert r.returncode == 0, r.stderr
    isa, simd = r.stdout.split()
    assert isa == path
    assert simd == {"avx512": "AVX512", "avx2": "AVX2"}.get(path, simd)


def test_unknown_environment_value_fails_the_import_with_its_reason():
    r = _import_with("sse9")
    assert r.returncode == 1, (r.returncode, r.stderr)  # an exception, not a signal
    assert "ValueError" in r.stderr and "unknown ISA path 'sse9'" in r.stderr


def test_set_isa_rejects_an_unknown_path():
    with pytest.raises(ValueError, match="unknown ISA path"):
        geal_splat.set_isa("avx1024")
    assert geal_splat.current_isa() in AVAILABLE


def test_a_path_the_cpu_lacks_raises_instead_of_sigill():
    missing = [p for p in COMPILED if p not in AVAILABLE]
    if not missing:
        pytest.skip("this CPU runs every compiled path, so none can be refused here")
    for p in missing:
        with pytest.raises(RuntimeError, match="need a CPU"):
            geal_splat.set_isa(p)
        r = _import_with(p)
        assert r.returncode == 1 and "RuntimeError" in r.stderr, r.stderr


CASES = {  # (channels, render mode, extra arguments): the D <= 4 path, the general path, top-K
    "rgb": (3, "RGB", dict(tile_size=16)),
    "rgba-D": (4, "RGB+D", dict(tile_size=8)),
    "wide-ED": (19, "RGB+ED", dict(tile_size=32)),
    "topk": (5, "RGB", dict(tile_size=16, topk=3)),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("path", per_path())
def test_paths_agree_with_each_other_and_the_oracle(path, case):
    d, mode, kw = CASES[case]
    scene = oracle_scene(n=40, width=28, height=24, d=d, seed=60 + d, dtype=torch.float32)
    kernel, ref = on_path(path, lambda: run_both(scene, render_mode=mode, **kw))
    # The float32 tolerance of test_vs_oracle's float32 test, on every path.
    check(kernel, ref, rtol=1e-4, atol_rel=2e-5, grad_rtol=1e-3, grad_atol_rel=2e-4)
    base, _ = on_path("baseline", lambda: run_both(scene, render_mode=mode, **kw))
    for key in ("render", "alphas"):
        assert_close_scaled(kernel[key], base[key], 1e-5, 1e-6, key)
    for key, g in base["grads"].items():
        assert_close_scaled(kernel["grads"][key], g, 1e-4, 2e-5, f"grad {key}")


@pytest.mark.parametrize("covars", [False, True], ids=["quats", "covars"])
@pytest.mark.parametrize("path", per_path())
def test_projection_runs_on_the_path_and_agrees_with_the_baseline(path, covars):
    # The EWA projection is one of each level's kernels: on every path its forward and backward agree
    # with the baseline's to float32 rounding (FMA contraction), cull the same pairs, and do not
    # depend on the thread count (512 Gaussians x 8 cameras: above kProjectionSerialPairs / 2, so the
    # backward runs in parallel chunks on 2 threads).
    s = make_scene(batch=(2,), n=512, n_cams=8, d=3, width=64, height=48, dtype=torch.float32, seed=9,
                   spread=3.0, scale=(0.01, 0.08))  # spread: some Gaussians off screen
    cov = None
    quats, scales = s["quats"], s["scales"]
    if covars:
        from geal_splat._torch_impl import quat_scale_to_covariance

        cov, quats, scales = quat_scale_to_covariance(s["quats"], s["scales"]).contiguous(), None, None
    g = torch.Generator().manual_seed(4)
    v = [torch.randn(2, 8, 512, k, generator=g) for k in (2, 3)] + [torch.randn(2, 8, 512, generator=g)]

    def run(threads):
        old = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            fwd = OPS.projection_ewa(s["means"], quats, scales, cov, s["viewmats"], s["Ks"], 64, 48, 0.3, 0.01, 1e10)
            bwd = OPS.projection_ewa_backward(s["means"], quats, scales, cov, s["viewmats"], s["Ks"], 64, 48, 0.3,
                                              0.01, 1e10, *v)
            return list(fwd) + [b for b in bwd if b.numel()]
        finally:
            torch.set_num_threads(old)

    one = on_path(path, lambda: run(1))
    two = on_path(path, lambda: run(2))
    for a, b in zip(one, two):
        assert torch.equal(a, b)
    base = on_path("baseline", lambda: run(1))
    visible = (base[3] > 0).all(-1)
    assert 0 < int(visible.sum()) < visible.numel()
    assert torch.equal(one[3], base[3])  # radii, hence culling, identical
    for name, a, b in zip(("means2d", "conics", "depths"), one[:3], base[:3]):
        assert_close_scaled(a[visible], b[visible], 1e-5, 1e-6, name)
    for index, (a, b) in enumerate(zip(one[4:], base[4:])):
        assert_close_scaled(a, b, 1e-4, 2e-5, f"gradient {index}")


@pytest.mark.parametrize("path", per_path())
def test_binning_runs_on_the_path_and_lists_what_the_baseline_lists(path):
    # The tile binning is one of each level's kernels (vectorised rectangles and thresholds above the
    # baseline): on a fixed scene every path lists the same (tile, Gaussian) entries in the same
    # order as the baseline's scalar passes, and 1 and 2 threads agree bit for bit (12 images x 3000
    # Gaussians: above kIntersectSerialPairs, so the images run in parallel chunks on 2 threads).
    s = make_scene(batch=(2,), n=3000, n_cams=6, d=3, width=80, height=72, dtype=torch.float32, seed=13,
                   spread=1.5, scale=(0.005, 0.08))
    with torch.no_grad():
        m2, con, dep, radii = OPS.projection_ewa(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"],
                                                 80, 72, 0.3, 0.01, 1e10)
    I, N = 12, 3000
    args = (m2.reshape(I, N, 2), con.reshape(I, N, 3), s["opacities"], dep.reshape(I, N),
            radii.amax(-1).reshape(I, N), 80, 72, 16)

    def run(threads):
        old = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            return OPS.intersect_tiles(*args)
        finally:
            torch.set_num_threads(old)

    base_offsets, base_ids = on_path("baseline", lambda: run(1))
    assert base_ids.numel() > 2 * int((radii.amax(-1) > 0).sum())  # many Gaussians span several tiles
    for threads in (1, 2):
        offsets, ids = on_path(path, lambda: run(threads))
        assert torch.equal(offsets, base_offsets) and torch.equal(ids, base_ids)


@pytest.mark.parametrize("path", per_path())
def test_thread_count_does_not_change_a_bit(path):
    # Large enough to run in parallel chunks (above RasterArgs::kSerialWork): 12 images, 96^2.
    s = make_scene(batch=(2,), n=1500, n_cams=6, d=6, width=96, height=96, dtype=torch.float32, seed=5,
                   spread=0.9, scale=(0.02, 0.06))
    S, C, N = 2, 6, 1500
    with torch.no_grad():
        m2, con, dep, radii = OPS.projection_ewa(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"],
                                                 96, 96, 0.3, 0.01, 1e10)
    m2, con, dep, radii = m2.reshape(S * C, N, 2), con.reshape(S * C, N, 3), dep.reshape(S * C, N), radii.amax(-1).reshape(S * C, N)
    opac, colors = s["opacities"], s["colors"]
    bg = s["backgrounds"].reshape(S * C, 6)
    offsets, ids = OPS.intersect_tiles(m2, con, opac, dep, radii, 96, 96, 16)
    g = torch.Generator().manual_seed(2)
    v_render, v_alpha = torch.randn(S * C, 96, 96, 7, generator=g), torch.randn(S * C, 96, 96, 1, generator=g)

    def run(threads, keep_hits):
        old = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            fwd = OPS.rasterize_to_pixels(m2, con, colors, opac, dep, bg, offsets, ids, 96, 96, 16, 2, True, keep_hits)
            bwd = OPS.rasterize_to_pixels_backward(m2, con, colors, opac, dep, bg, offsets, ids, 96, 96, 16, True,
                                                   v_render, v_alpha, fwd[4], fwd[5], fwd[6])
            return list(fwd[:4]) + list(bwd)
        finally:
            torch.set_num_threads(old)

    for keep_hits in (True, False):
        one = on_path(path, lambda: run(1, keep_hits))
        two = on_path(path, lambda: run(2, keep_hits))
        assert float(one[1].max()) > 0.5
        for a, b in zip(one, two):
            assert torch.equal(a, b)


WIDE = re.compile(r"%[yz]mm\d|%k[0-7]\b|\tv[a-z]")  # AVX / AVX-512 registers, VEX / EVEX instructions
FUNC = re.compile(r"^[0-9a-f]+ <(.*)>:$")


def test_no_instruction_above_the_baseline_outside_the_dispatched_kernels():
    so = geal_splat._C.__file__
    if shutil.which("objdump") is None:
        pytest.skip("objdump (binutils) is not installed")
    if not any(p in COMPILED for p in ("avx2", "avx512")):
        pytest.skip("no x86-64 kernel levels in this build")
    text = subprocess.run(["objdump", "-d", "-C", "--no-show-raw-insn", so], capture_output=True, text=True,
                          check=True).stdout
    # The binning's vector rectangles, the blend, the projection and the backward of each wide level
    # are compiled for it (the binning was compiled out of the portable build once: no __AVX__ there).
    kernels = ("tile_rects", "blend_gaussian", "projection_forward", "backward_tile")
    wide_kernels, offenders, name = 0, set(), None
    wide_ops = set()  # which kernels of a wide level use its registers
    for line in text.splitlines():
        m = FUNC.match(line)
        if m:
            name = m.group(1)
            continue
        if name and WIDE.search(line):
            if "isa_avx2::" in name or "isa_avx512::" in name:
                wide_kernels += 1
                level = "avx2" if "isa_avx2::" in name else "avx512"
                for op in kernels:
                    if f"isa_{level}::{op}" in name:
                        wide_ops.add((level, op))
            else:
                offenders.add(name)
    assert wide_kernels > 1000  # the kernels were found, and they do use the wide units
    assert not offenders, sorted(offenders)[:20]
    for level in ("avx2", "avx512"):
        if level in COMPILED:
            for op in kernels:
                assert (level, op) in wide_ops, f"{op} of isa_{level} uses no {level} register"
