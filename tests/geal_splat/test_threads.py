"""Determinism: repeated runs are bit-identical; 1 and 2 threads agree (within 1e-6)."""
import pytest
import torch

import geal_splat
from splat_scene import call, make_scene


def _run(s, threads):
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        inputs = {k: s[k].clone().requires_grad_() for k in ("means", "quats", "scales", "opacities", "colors",
                                                              "backgrounds")}
        render, alphas, meta = call(geal_splat.rasterization, s, **inputs, render_mode="RGB+ED", topk=3, tile_size=8)
        g = torch.linspace(-1, 1, render.numel(), dtype=render.dtype).reshape(render.shape)
        ((render * g).sum() + alphas.sum()).backward()
        return [render, alphas, meta["topk_ids"], meta["topk_weights"]] + [inputs[k].grad for k in sorted(inputs)]
    finally:
        torch.set_num_threads(old)


@pytest.fixture(scope="module")
def scene():
    # Many overlapping Gaussians over several tiles and images so the work really is split.
    return make_scene(batch=(2,), n=300, n_cams=3, d=6, width=40, height=32, dtype=torch.float32, seed=9,
                      spread=0.9, scale=(0.02, 0.08))


def test_repeated_runs_bit_identical(scene):
    a = _run(scene, 2)
    b = _run(scene, 2)
    assert a[1].max() > 0.5
    for x, y in zip(a, b):
        assert torch.equal(x, y)


def test_one_vs_two_threads(scene):
    a = _run(scene, 1)
    b = _run(scene, 2)
    for x, y in zip(a, b):
        if x.dtype.is_floating_point:
            assert (x - y).abs().max() <= 1e-6
        else:
            assert torch.equal(x, y)


def test_projection_bitwise_above_and_below_the_serial_threshold():
    # 2 x 3 x 6000 = 36000 (camera, Gaussian) pairs: above kProjectionSerialPairs (2^15), so the
    # forward and the backward run in parallel chunks on 2 threads; the first 500 Gaussians alone
    # (3000 pairs) run inline. Every Gaussian's outputs are its own: all four agree bit for bit.
    s = make_scene(batch=(2,), n=6000, n_cams=3, d=3, width=64, height=48, dtype=torch.float32, seed=4,
                   spread=0.9, scale=(0.02, 0.08))
    ops = torch.ops.geal_splat
    g = torch.Generator().manual_seed(3)
    cot = [torch.randn(2, 3, 6000, k, generator=g) for k in (2, 3)] + [torch.randn(2, 3, 6000, generator=g)]

    def run(threads, n):
        old = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            args = (s["means"][:, :n].contiguous(), s["quats"][:, :n].contiguous(), s["scales"][:, :n].contiguous(),
                    None, s["viewmats"], s["Ks"], 64, 48, 0.3, 0.01, 1e10)
            fwd = ops.projection_ewa(*args)
            bwd = ops.projection_ewa_backward(*args, *(c[:, :, :n].contiguous() for c in cot))
            return [x[:, :, :500] for x in fwd] + [x[:, :500] for x in bwd if x.numel() > 0]
        finally:
            torch.set_num_threads(old)

    one, two, small_one, small_two = run(1, 6000), run(2, 6000), run(1, 500), run(2, 500)
    assert bool((one[3] > 0).any())
    for a, b, c, d in zip(one, two, small_one, small_two):
        assert torch.equal(a, b) and torch.equal(a, c) and torch.equal(a, d)


def test_binning_bitwise_across_thread_counts():
    # 6 images x 6000 Gaussians: above kIntersectSerialPairs (2^15), so binning splits the images
    # between 2 threads; the lists must be the same.
    s = make_scene(batch=(2,), n=6000, n_cams=3, d=3, width=64, height=48, dtype=torch.float32, seed=6,
                   spread=0.9, scale=(0.02, 0.08))
    ops = torch.ops.geal_splat
    m2, con, dep, radii = ops.projection_ewa(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"], 64, 48,
                                             0.3, 0.01, 1e10)
    args = (m2.reshape(6, 6000, 2), con.reshape(6, 6000, 3), s["opacities"], dep.reshape(6, 6000),
            radii.amax(-1).reshape(6, 6000), 64, 48, 8)
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = ops.intersect_tiles(*args)
        torch.set_num_threads(2)
        two = ops.intersect_tiles(*args)
    finally:
        torch.set_num_threads(old)
    assert one[1].numel() > 6000
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])


def _worker_cpu_ticks():
    """CPU time (clock ticks) of this process's threads other than the calling one (Linux)."""
    import os
    import threading

    main, total = threading.get_native_id(), 0
    for t in os.listdir("/proc/self/task"):
        if int(t) != main:
            with open(f"/proc/self/task/{t}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime
    return total


def test_small_render_opens_no_parallel_region():
    # Issue 9: a render as small as scene (b) (a few ms on one core) must not open a parallel
    # region on 2 threads, neither in the C++ ops nor in the torch ops around them: each region
    # waits a scheduler slice for its second thread when another process holds that core, and
    # libgomp's idle workers spin for milliseconds after it. An opened region shows as CPU time
    # of the OpenMP worker threads (they spin after every region).
    import os
    import sys

    if not sys.platform.startswith("linux") or (os.cpu_count() or 1) < 2 or "OpenMP" not in torch.__config__.parallel_info():
        pytest.skip("needs Linux /proc, 2 cores and torch's OpenMP backend")
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        big = torch.ones(1 << 22)
        start = _worker_cpu_ticks()
        for _ in range(100):  # parallel regions, for sure: the check sees them
            big.add_(1.0)
        if _worker_cpu_ticks() == start:
            pytest.skip("the OpenMP workers' CPU time does not show parallel regions here")
        import time

        time.sleep(0.3)  # the workers stop spinning
        s = make_scene(n=2048, n_cams=1, d=3, width=112, height=112, dtype=torch.float32, seed=8, spread=0.9,
                       scale=(0.01, 0.05))
        inputs = {k: s[k].clone().requires_grad_() for k in ("means", "quats", "scales", "opacities", "colors")}
        v_render, v_alpha = torch.ones(1, 112, 112, 3), torch.ones(1, 112, 112, 1)  # (a fill of 37632 is parallel)
        time.sleep(0.3)
        start = _worker_cpu_ticks()
        for _ in range(60):
            render, alphas, meta = call(geal_splat.rasterization, s, **inputs)
            torch.autograd.grad([render, alphas], list(inputs.values()), [v_render, v_alpha])
            with torch.no_grad():
                call(geal_splat.rasterization, s, **inputs)
        assert _worker_cpu_ticks() == start
    finally:
        torch.set_num_threads(old)
