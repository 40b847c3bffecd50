"""The pool of large op outputs (csrc/large_alloc.h): a render written into a reused block, whose
old contents are NaN, equals a render into fresh memory, forward and backward; the pool keeps what
it may, releases on empty_cache, and GEAL_SPLAT_POOL_MB is checked at import."""
import os
import subprocess
import sys

import pytest
import torch

import geal_splat
from splat_scene import make_scene


@pytest.fixture
def small_pool():
    """Every output of 1 byte or more through the pool (the default minimum is 16 MiB), 64 MiB kept."""
    geal_splat.empty_cache()
    previous = geal_splat._C.configure_memory_pool(1, 64 << 20)
    try:
        yield
    finally:
        geal_splat._C.configure_memory_pool(*previous)
        geal_splat.empty_cache()


def _ops_outputs(s, topk=3):
    """rasterize_to_pixels (with top-K and the hit log) and its backward on scene s, float32."""
    ops = torch.ops.geal_splat
    W, H = s["width"], s["height"]
    with torch.no_grad():
        m2, con, dep, radii = ops.projection_ewa(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"],
                                                 W, H, 0.3, 0.01, 1e10)
    C, N = s["viewmats"].shape[1], s["means"].shape[1]
    m2, con, dep, radii = m2.reshape(C, N, 2), con.reshape(C, N, 3), dep.reshape(C, N), radii.amax(-1).reshape(C, N)
    opac = (s["opacities"] * (radii > 0)).contiguous()
    colors = s["colors"].expand(C, -1, -1).contiguous()
    off, ids = ops.intersect_tiles(m2, con, opac, dep, radii, W, H, 16)
    fwd = ops.rasterize_to_pixels(m2, con, colors, opac, dep, None, off, ids, W, H, 16, topk, True, True)
    g = torch.Generator().manual_seed(1)
    v_render = torch.randn(fwd[0].shape, generator=g)
    v_alpha = torch.randn(fwd[1].shape, generator=g)
    bwd = ops.rasterize_to_pixels_backward(m2, con, colors, opac, dep, None, off, ids, W, H, 16, True, v_render,
                                           v_alpha, fwd[4], fwd[5], fwd[6])
    return [t.clone() for t in fwd], [t.clone() for t in bwd], fwd


def test_a_reused_block_gives_the_same_outputs_as_fresh_memory(small_pool):
    s = make_scene(batch=(1,), n=40, n_cams=3, d=5, width=40, height=28, dtype=torch.float32, seed=3)
    fresh_fwd, fresh_bwd, live = _ops_outputs(s)
    assert live[5].numel() > 0, "the scene must keep a hit log"
    for t in live:  # poison the blocks, then free them into the pool
        if t.is_floating_point():
            t.fill_(float("nan"))
        else:
            t.fill_(-7)
    del live
    poisoned = geal_splat.cached_memory()
    assert poisoned > 0
    again_fwd, again_bwd, live = _ops_outputs(s)
    assert geal_splat.cached_memory() < poisoned  # the second call took the poisoned blocks
    for a, b in zip(fresh_fwd + fresh_bwd, again_fwd + again_bwd):
        assert torch.equal(a, b)


def test_pool_keeps_freed_blocks_up_to_its_limit_and_empty_cache_frees_them(small_pool):
    s = make_scene(n=20, n_cams=2, d=3, width=64, height=48, dtype=torch.float32, seed=1)
    render, _, _ = geal_splat.rasterization(s["means"], s["quats"], s["scales"], s["opacities"], s["colors"],
                                            s["viewmats"], s["Ks"], s["width"], s["height"])
    assert geal_splat.cached_memory() == 0
    del render
    kept = geal_splat.cached_memory()
    assert kept >= 2 * 64 * 48 * 3 * 4 and kept % (2 << 20) == 0  # blocks are whole 2 MiB pages
    assert geal_splat.empty_cache() == kept
    assert geal_splat.cached_memory() == 0
    # A limit below one block keeps nothing.
    geal_splat._C.configure_memory_pool(-1, 1 << 20)
    render, _, _ = geal_splat.rasterization(s["means"], s["quats"], s["scales"], s["opacities"], s["colors"],
                                            s["viewmats"], s["Ks"], s["width"], s["height"])
    del render
    assert geal_splat.cached_memory() == 0


def test_a_pooled_output_is_an_ordinary_tensor(small_pool):
    s = make_scene(n=10, n_cams=1, d=4, width=20, height=20, dtype=torch.float32, seed=2)
    render, _, _ = geal_splat.rasterization(s["means"], s["quats"], s["scales"], s["opacities"], s["colors"],
                                            s["viewmats"], s["Ks"], s["width"], s["height"])
    expected = render.clone()
    render.resize_(3, 20, 20, 4)  # a larger storage: allocated and copied like any CPU tensor's (rest uninitialised)
    assert torch.equal(render[:1], expected)
    assert torch.equal(torch.from_numpy(render.numpy())[:1], expected)


@pytest.mark.parametrize("value", ["lots", "-5", "1.5"])
def test_bad_pool_size_variable_fails_the_import_with_its_name(value):
    code = "import geal_splat"
    env = dict(os.environ, GEAL_SPLAT_POOL_MB=value)
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert run.returncode != 0
    assert "GEAL_SPLAT_POOL_MB must be a non-negative integer" in run.stderr


def test_pool_size_variable_zero_turns_the_pool_off():
    code = ("import torch, geal_splat\n"
            "geal_splat._C.configure_memory_pool(1, -1)\n"
            "r = torch.ops.geal_splat.rasterize_to_pixels(torch.zeros(1, 1, 2), torch.ones(1, 1, 3), "
            "torch.ones(1, 1, 3), torch.ones(1, 1), None, None, torch.zeros(1, 1, 1, dtype=torch.long), "
            "torch.zeros(0, dtype=torch.int32), 16, 16, 16, 0, False, False)\n"
            "del r\n"
            "print(geal_splat.cached_memory())\n")
    env = dict(os.environ, GEAL_SPLAT_POOL_MB="0")
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "0"
