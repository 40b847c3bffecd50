"""Top-K contributors: the K largest weights alpha_i T_i per pixel in decreasing order, ties keep
the front-most, ids -1 (weight 0) where empty; checked on hand-made and random scenes."""
import torch

import geal_splat
from geal_splat import _torch_impl as ref
from splat_scene import call, make_scene


def _two_gaussians(o_front, o_back, depth_front=1.0, depth_back=2.0):
    """Two large isotropic Gaussians centred on the one pixel of a 1x1 image."""
    means = torch.tensor([[0.0, 0.0, depth_front], [0.0, 0.0, depth_back]], dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    scales = torch.full((2, 3), 1.0, dtype=torch.float64)
    opac = torch.tensor([o_front, o_back], dtype=torch.float64)
    colors = torch.tensor([[1.0], [2.0]], dtype=torch.float64)
    viewmats = torch.eye(4, dtype=torch.float64)[None]
    Ks = torch.tensor([[[10.0, 0, 0.5], [0, 10.0, 0.5], [0, 0, 1]]], dtype=torch.float64)
    return means, quats, scales, opac, colors, viewmats, Ks


def test_order_and_weights_closed_form():
    # Centred Gaussians: alpha = o exactly. Front 0.3, back 0.8: weights 0.3 and 0.8 * 0.7 = 0.56.
    _, _, meta = geal_splat.rasterization(*_two_gaussians(0.3, 0.8), 1, 1, topk=3)
    ids, w = meta["topk_ids"][0, 0, 0], meta["topk_weights"][0, 0, 0]
    assert ids.dtype == torch.int32
    assert ids.tolist() == [1, 0, -1]
    assert torch.allclose(w, torch.tensor([0.56, 0.3, 0.0], dtype=torch.float64), atol=1e-12)


def _exact_tie_opacities():
    """Opacities (front a, back b) with a == b * (1 - a) exactly in float64 (w_front == w_back)."""
    import numpy as np

    for a in (0.25, 0.375, 0.2, 0.3, 0.4, 0.1):
        b = a / (1.0 - a)
        for _ in range(64):
            b = float(np.nextafter(b, 0.0))
        for _ in range(128):
            if b * (1.0 - a) == a:
                return a, b
            b = float(np.nextafter(b, 1.0))
    raise AssertionError("no exactly tied opacities found")


def test_ties_keep_front_most():
    a, b = _exact_tie_opacities()
    means, quats, scales, _, colors, viewmats, Ks = _two_gaussians(0.5, 0.5)
    # Index 1 is in front (smaller depth) so "front-most first" differs from "lowest index first".
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    opac = torch.tensor([b, a], dtype=torch.float64)
    _, _, meta = geal_splat.rasterization(means, quats, scales, opac, colors, viewmats, Ks, 1, 1, topk=2)
    w = meta["topk_weights"][0, 0, 0]
    assert w[0] == w[1] and w[0] > 0
    assert meta["topk_ids"][0, 0, 0].tolist() == [1, 0]
    _, _, meta1 = geal_splat.rasterization(means, quats, scales, opac, colors, viewmats, Ks, 1, 1, topk=1)
    assert meta1["topk_ids"][0, 0, 0].tolist() == [1]


def test_empty_pixels_and_k_larger_than_contributors():
    s = make_scene(n=3, d=1, width=20, height=16, scale=(0.02, 0.03), seed=5)
    _, alphas, meta = call(geal_splat.rasterization, s, topk=5)
    ids, w = meta["topk_ids"], meta["topk_weights"]
    empty = alphas[..., 0] == 0
    assert empty.any() and (~empty).any()
    assert (ids[empty] == -1).all() and (w[empty] == 0).all()
    assert (ids[..., 3:] == -1).all()  # at most 3 Gaussians
    assert ((ids >= 0) == (w > 0)).all()
    assert (w[..., :-1] >= w[..., 1:]).all()


def test_matches_dense_oracle_random():
    s = make_scene(batch=(2,), n=40, n_cams=2, d=2, width=20, height=18, seed=8, scale=(0.05, 0.2))
    for k in (1, 4, 10):
        _, _, meta = call(geal_splat.rasterization, s, topk=k)
        _, _, meta_ref = call(ref.rasterization, s, topk=k)
        assert meta["topk_ids"].shape == s["means"].shape[:1] + (2, 18, 20, k)
        assert torch.equal(meta["topk_ids"], meta_ref["topk_ids"])
        torch.testing.assert_close(meta["topk_weights"], meta_ref["topk_weights"], atol=1e-12, rtol=0)


def test_weights_sum_to_alpha():
    s = make_scene(n=10, d=1, width=12, height=10, seed=1)
    _, alphas, meta = call(geal_splat.rasterization, s, topk=64)
    torch.testing.assert_close(meta["topk_weights"].sum(-1, keepdim=True), alphas, atol=1e-12, rtol=0)
    assert alphas.max() > 0.5
