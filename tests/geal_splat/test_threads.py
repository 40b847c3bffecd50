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
