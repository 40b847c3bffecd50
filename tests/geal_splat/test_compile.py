"""torch.compile(fullgraph=True) traces through rasterization (fake kernels, dynamic intersection
count) and gives eager's values and gradients."""
import torch

import geal_splat
from splat_scene import make_scene


def _render(means, quats, scales, opacities, colors, viewmats, Ks, backgrounds):
    render, alphas, meta = geal_splat.rasterization(means, quats, scales, opacities, colors, viewmats, Ks, 24, 20,
                                                    backgrounds=backgrounds, render_mode="RGB+ED", topk=2)
    return render, alphas, meta["topk_ids"]


def test_compile_fullgraph_matches_eager():
    torch._dynamo.reset()
    s = make_scene(n=20, n_cams=3, d=5, width=24, height=20, dtype=torch.float32, seed=2)
    names = ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "backgrounds")
    eager_in = [s[k].clone().requires_grad_(k in ("means", "colors", "opacities")) for k in names]
    comp_in = [x.detach().clone().requires_grad_(x.requires_grad) for x in eager_in]

    compiled = torch.compile(_render, fullgraph=True, backend="aot_eager")
    r_c, a_c, ids_c = compiled(*comp_in)
    r_e, a_e, ids_e = _render(*eager_in)
    assert a_e.max() > 0.5
    torch.testing.assert_close(r_c, r_e)
    torch.testing.assert_close(a_c, a_e)
    assert torch.equal(ids_c, ids_e)

    g = torch.randn_like(r_e)
    (r_c * g).sum().backward()
    (r_e * g).sum().backward()
    for xc, xe in zip(comp_in, eager_in):
        if xe.requires_grad:
            torch.testing.assert_close(xc.grad, xe.grad)
            assert xe.grad.abs().sum() > 0


def test_compile_inductor_forward():
    torch._dynamo.reset()
    s = make_scene(n=10, n_cams=2, d=3, width=16, height=12, dtype=torch.float32, seed=4)
    names = ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "backgrounds")
    xs = [s[k] for k in names]
    compiled = torch.compile(_render, fullgraph=True)
    r_c, a_c, _ = compiled(*xs)
    r_e, a_e, _ = _render(*xs)
    torch.testing.assert_close(r_c, r_e)
    torch.testing.assert_close(a_c, a_e)
