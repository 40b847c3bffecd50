"""Bad input gets a clear exception naming the argument (never a crash, hang or silent NaN), and
the degenerate-but-valid cases render correctly (issue 2, deliverable 5)."""
import math

import pytest
import torch

import geal_splat
from geal_splat import _torch_impl as ref
from splat_scene import call, look_at, make_scene

_ops = torch.ops.geal_splat


@pytest.fixture
def scene():
    return make_scene(batch=(2,), n=6, n_cams=2, d=3, width=12, height=10, dtype=torch.float32)


@pytest.mark.parametrize("name", ["means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "backgrounds"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_inf_rejected(scene, name, bad):
    x = scene[name].clone()
    x.view(-1)[1] = bad
    with pytest.raises(ValueError, match=f"{name} contains NaN or Inf"):
        call(geal_splat.rasterization, scene, **{name: x})


def test_nan_covars_rejected(scene):
    cov = torch.eye(3).expand(2, 6, 3, 3).clone() * 0.01
    cov[0, 0, 0, 0] = math.nan
    with pytest.raises(ValueError, match="covars contains NaN"):
        call(geal_splat.rasterization, scene, covars=cov)


@pytest.mark.parametrize("name,shape,pattern", [
    ("means", (2, 6, 2), r"means must have shape \[\.\.\., N, 3\]"),
    ("means", (6,), r"means must have shape \[\.\.\., N, 3\]"),
    ("quats", (2, 6, 3), r"quats must have shape \[\.\.\., N, 4\]"),
    ("quats", (2, 5, 4), r"quats must have shape"),  # mismatched N
    ("scales", (2, 6), r"scales must have shape \[\.\.\., N, 3\]"),
    ("opacities", (2, 7), r"opacities must have shape \[\.\.\., N\]"),
    ("opacities", (2, 6, 1), r"opacities must have shape"),
    ("colors", (2, 5, 3), r"colors must have shape"),  # mismatched N
    ("colors", (2, 3, 6, 3), r"colors must have shape"),  # mismatched C (per camera)
    ("viewmats", (2, 2, 3, 4), r"viewmats must have shape \[\.\.\., C, 4, 4\]"),
    ("viewmats", (3, 2, 4, 4), r"viewmats must have shape"),  # batch mismatch
    ("Ks", (2, 3, 3, 3), r"Ks must have shape \[\.\.\., C, 3, 3\]"),  # mismatched C
    ("Ks", (2, 2, 4, 4), r"Ks must have shape"),
    ("backgrounds", (2, 2, 4), r"backgrounds must have shape \[\.\.\., C, D\]"),
    ("backgrounds", (2, 3), r"backgrounds must have shape"),
])
def test_wrong_shapes(scene, name, shape, pattern):
    with pytest.raises(ValueError, match=pattern):
        call(geal_splat.rasterization, scene, **{name: torch.rand(shape)})


def test_zero_channels(scene):
    with pytest.raises(ValueError, match="D >= 1"):
        call(geal_splat.rasterization, scene, colors=torch.rand(2, 6, 0), backgrounds=None)


@pytest.mark.parametrize("kw,exc,pattern", [
    (dict(width=0), ValueError, "width must be >= 1"),
    (dict(height=-3), ValueError, "height must be >= 1"),
    (dict(width=12.5), TypeError, "width must be an int"),
    (dict(tile_size=4), ValueError, "tile_size must be one of"),
    (dict(tile_size=64), ValueError, "tile_size must be one of"),
    (dict(topk=-1), ValueError, "topk must be >= 0"),
    (dict(render_mode="RGBD"), ValueError, "render_mode must be one of"),
    (dict(render_mode="rgb"), ValueError, "render_mode must be one of"),
    (dict(near_plane=1.0, far_plane=0.5), ValueError, "near_plane must be < far_plane"),
    (dict(eps2d=math.nan), ValueError, "eps2d must be finite"),
    (dict(eps2d=-1.0), ValueError, "eps2d must be >= 0"),
])
def test_bad_scalars(scene, kw, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call(geal_splat.rasterization, scene, **kw)


def test_mixed_dtypes(scene):
    with pytest.raises(TypeError, match="colors has dtype torch.float64 but means has torch.float32"):
        call(geal_splat.rasterization, scene, colors=scene["colors"].double())


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.int64])
def test_unsupported_dtypes(scene, dtype):
    s = {k: (v.to(dtype) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}
    with pytest.raises(TypeError, match="means must be float32 or float64"):
        call(geal_splat.rasterization, s)


def test_not_a_tensor(scene):
    with pytest.raises(TypeError, match="opacities must be a torch.Tensor"):
        call(geal_splat.rasterization, scene, opacities=[0.5] * 6)


def test_non_cpu_tensor(scene):
    with pytest.raises(ValueError, match="CPU only"):
        call(geal_splat.rasterization, scene, means=scene["means"].to("meta"))


def test_missing_quats_without_covars(scene):
    with pytest.raises(ValueError, match="give quats and scales, or covars"):
        call(geal_splat.rasterization, scene, quats=None)


def test_direct_op_calls_raise_instead_of_crashing(scene):
    """The C++ drivers check too: a hand-made call with inconsistent tensors raises RuntimeError."""
    m2 = torch.rand(1, 4, 2) * 10
    con = torch.tensor([[1.0, 0.0, 1.0]]).expand(1, 4, 3).contiguous()
    col = torch.rand(1, 4, 3)
    op = torch.full((1, 4), 0.5)
    offsets = torch.zeros(1, 1, 1, dtype=torch.int64)
    with pytest.raises(RuntimeError, match="flat_ids must lie in"):
        _ops.rasterize_to_pixels(m2, con, col, op, None, None, offsets, torch.tensor([7], dtype=torch.int32), 8, 8, 8, 0,
                                 False, False)
    with pytest.raises(RuntimeError, match="tile_offsets must be non-decreasing"):
        _ops.rasterize_to_pixels(m2, con, col, op, None, None, torch.full((1, 1, 1), 5, dtype=torch.int64),
                                 torch.tensor([0], dtype=torch.int32), 8, 8, 8, 0, False, False)
    with pytest.raises(RuntimeError, match="tile_offsets must have shape"):
        _ops.rasterize_to_pixels(m2, con, col, op, None, None, offsets, torch.zeros(0, dtype=torch.int32), 100, 8, 8, 0,
                                 False, False)
    with pytest.raises(RuntimeError, match="colors must be"):
        _ops.rasterize_to_pixels(m2, con, torch.rand(1, 5, 3), op, None, None, offsets,
                                 torch.zeros(0, dtype=torch.int32), 8, 8, 8, 0, False, False)
    with pytest.raises(RuntimeError, match="means2d contains NaN"):
        _ops.intersect_tiles(torch.full((1, 4, 2), math.nan), con, op, torch.ones(1, 4),
                             torch.ones(1, 4, dtype=torch.int32), 8, 8, 8)
    with pytest.raises(RuntimeError, match="tile_size must be 8, 16 or 32"):
        _ops.intersect_tiles(m2, con, op, torch.ones(1, 4), torch.ones(1, 4, dtype=torch.int32), 8, 8, 12)
    with pytest.raises(RuntimeError, match="scales contains NaN"):
        _ops.projection_ewa(scene["means"], scene["quats"], torch.full_like(scene["scales"], math.nan), None,
                            scene["viewmats"], scene["Ks"], 12, 10, 0.3, 0.01, 1e10)
    with pytest.raises(RuntimeError, match="Ks must have shape"):
        _ops.projection_ewa(scene["means"], scene["quats"], scene["scales"], None, scene["viewmats"],
                            scene["Ks"][:, :1], 12, 10, 0.3, 0.01, 1e10)


def _background_only(render, alphas, bg):
    assert (alphas == 0).all()
    torch.testing.assert_close(render, bg[..., None, None, :].expand_as(render), rtol=0, atol=0)


def test_zero_gaussians(scene):
    s = dict(scene)
    for k in ("means", "quats", "scales", "opacities", "colors"):
        s[k] = s[k][:, :0]
    inputs = {k: s[k].clone().requires_grad_() for k in ("means", "opacities", "colors", "backgrounds")}
    render, alphas, meta = call(geal_splat.rasterization, s, **inputs, topk=2)
    _background_only(render, alphas, s["backgrounds"])
    assert (meta["topk_ids"] == -1).all()
    render.sum().backward()
    assert inputs["means"].grad.shape == (2, 0, 3)
    torch.testing.assert_close(inputs["backgrounds"].grad, torch.full_like(s["backgrounds"], 12 * 10.0))


def test_all_behind_camera(scene):
    means = scene["means"].clone()
    means[..., 2] = 5.0  # cameras sit at z = -2 looking towards +z: z = 5 is in front; flip them
    viewmats = scene["viewmats"].clone()
    viewmats[..., :3, :] *= -1  # camera looks the other way: every Gaussian is behind it
    viewmats[..., 3, :] = torch.tensor([0.0, 0.0, 0.0, 1.0])
    render, alphas, meta = call(geal_splat.rasterization, scene, means=means, viewmats=viewmats, packed=False)
    assert meta["depths"].shape == (2, 2, 6) and (meta["depths"] < 0).all() and (meta["radii"] == 0).all()
    _background_only(render, alphas, scene["backgrounds"])


def test_all_culled_by_opacity_or_far_plane(scene):
    render, alphas, _ = call(geal_splat.rasterization, scene, opacities=torch.full_like(scene["opacities"], 1 / 300))
    _background_only(render, alphas, scene["backgrounds"])
    render, alphas, _ = call(geal_splat.rasterization, scene, far_plane=0.5)
    _background_only(render, alphas, scene["backgrounds"])


def test_gaussian_covering_the_whole_image():
    width, height = 64, 48
    means = torch.tensor([[0.0, 0.0, 0.0]])
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    scales = torch.full((1, 3), 3.0)  # huge next to the 2-unit viewing distance
    viewmats = look_at((0.0, 0.0, -2.0), dtype=torch.float32)[None]
    Ks = torch.tensor([[[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]])
    args = (means, quats, scales, torch.tensor([0.7]), torch.ones(1, 2), viewmats, Ks, width, height)
    render, alphas, _ = geal_splat.rasterization(*args, tile_size=8)
    assert (alphas > 0.5).all() and (alphas <= 0.7 + 1e-6).all()
    _, alphas_ref, _ = ref.rasterization(*args)
    torch.testing.assert_close(alphas, alphas_ref, atol=1e-6, rtol=0)


def test_large_image_and_many_cameras():
    s = make_scene(n=50, n_cams=1, d=1, width=3000, height=2500, dtype=torch.float32, seed=3, scale=(0.003, 0.01))
    render, alphas, _ = call(geal_splat.rasterization, s, tile_size=32)
    assert render.shape == (1, 2500, 3000, 1) and alphas.max() > 0.3
    assert torch.isfinite(render).all()
    s = make_scene(n=20, n_cams=200, d=2, width=8, height=8, dtype=torch.float32, seed=4)
    render, alphas, _ = call(geal_splat.rasterization, s)
    assert render.shape == (200, 8, 8, 2) and (alphas.flatten(1).max(1).values > 0).all()


def test_non_contiguous_inputs_match_contiguous():
    s = make_scene(batch=(2,), n=15, n_cams=2, d=4, dtype=torch.float32, seed=6)
    nc = {}
    for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "backgrounds"):
        x = s[k]
        big = torch.zeros(x.shape + (2,), dtype=x.dtype)
        big[..., 0] = x
        nc[k] = big[..., 0]  # same values, stride 2 in the last dim
        assert not nc[k].is_contiguous()
    ref_out = call(geal_splat.rasterization, s, render_mode="RGB+ED", topk=2)
    out = call(geal_splat.rasterization, dict(s, **nc), render_mode="RGB+ED", topk=2)
    assert torch.equal(ref_out[0], out[0]) and torch.equal(ref_out[1], out[1])
    assert torch.equal(ref_out[2]["topk_ids"], out[2]["topk_ids"])
    # transposed colours too
    colors_t = s["colors"].transpose(-1, -2).contiguous().transpose(-1, -2)
    out = call(geal_splat.rasterization, s, colors=colors_t)
    assert torch.equal(call(geal_splat.rasterization, s)[0], out[0])


def test_no_leak_when_backward_never_runs():
    """Forward with grad-requiring inputs, no backward: nothing stays alive after the outputs go."""
    import gc
    import weakref

    s = make_scene(n=30, n_cams=2, d=3, dtype=torch.float32, seed=7)
    means = s["means"].clone().requires_grad_()
    render, alphas, meta = call(geal_splat.rasterization, s, means=means)
    ref_ids = weakref.ref(meta["flat_ids"])
    ref_render = weakref.ref(render)
    del render, alphas, meta
    gc.collect()
    assert ref_render() is None and ref_ids() is None
