"""The C++ ops one by one: torch.library.opcheck (schema, fake kernel, autograd registration,
AOT dispatch) and float64 gradcheck through rasterization on tiny, non-empty scenes."""
import pytest
import torch

import geal_splat
from geal_splat import ops
from splat_scene import call, make_scene

_ops = torch.ops.geal_splat


def _flat_scene(seed=0, n=10, n_cams=2, d=3, dtype=torch.float64):
    s = make_scene(batch=(1,), n=n, n_cams=n_cams, d=d, dtype=dtype, seed=seed)
    return s


def _projected(s):
    means2d, conics, depths, radii = ops.project(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"],
                                                 s["width"], s["height"])
    I, N = means2d.shape[0] * means2d.shape[1], means2d.shape[2]
    return means2d.reshape(I, N, 2), conics.reshape(I, N, 3), depths.reshape(I, N), radii.amax(-1).reshape(I, N)


def test_opcheck_projection_quats():
    s = _flat_scene()
    args = (s["means"].requires_grad_(), s["quats"].requires_grad_(), s["scales"].requires_grad_(), None,
            s["viewmats"], s["Ks"], s["width"], s["height"], 0.3, 0.01, 1e10)
    torch.library.opcheck(_ops.projection_ewa, args)


def test_opcheck_projection_covars():
    s = _flat_scene()
    a = torch.randn(1, 10, 3, 3, dtype=torch.float64) * 0.1
    covars = (a @ a.transpose(-1, -2) + 0.01 * torch.eye(3, dtype=torch.float64)).requires_grad_()
    args = (s["means"].requires_grad_(), None, None, covars, s["viewmats"], s["Ks"], s["width"], s["height"],
            0.3, 0.01, 1e10)
    torch.library.opcheck(_ops.projection_ewa, args)


def test_opcheck_intersect_tiles():
    s = _flat_scene()
    means2d, conics, depths, radii = _projected(s)
    opac = s["opacities"].reshape(1, -1)
    offsets, ids = _ops.intersect_tiles(means2d, conics, opac, depths, radii, s["width"], s["height"], 8)
    assert ids.numel() > 0 and ids.dtype == torch.int32 and offsets.dtype == torch.int64
    torch.library.opcheck(_ops.intersect_tiles, (means2d, conics, opac, depths, radii, s["width"], s["height"], 8),
                          test_utils=("test_schema", "test_faketensor"))


@pytest.mark.parametrize("keep_hits", [False, True])
@pytest.mark.parametrize("with_bg,topk,depth,with_colors", [
    (False, 0, None, True), (True, 3, None, True),  # colours only
    (False, 0, "D", True), (True, 2, "ED", True),  # colours + a depth channel
    (False, 0, "ED", False), (False, 0, "D", False),  # depth only
])
def test_opcheck_rasterize(with_bg, topk, depth, with_colors, keep_hits):
    s = _flat_scene(d=4)
    means2d, conics, depths, radii = _projected(s)
    opac = s["opacities"].reshape(1, -1)
    offsets, ids = _ops.intersect_tiles(means2d, conics, opac, depths, radii, s["width"], s["height"], 8)
    colors = s["colors"].reshape(1, -1, 4).requires_grad_() if with_colors else None
    bg = s["backgrounds"].reshape(2, 4).requires_grad_() if with_bg else None
    dep = depths.detach().requires_grad_() if depth else None
    args = (means2d.detach().requires_grad_(), conics.detach().requires_grad_(), colors, opac.requires_grad_(), dep,
            bg, offsets, ids, s["width"], s["height"], 8, topk, depth == "ED", keep_hits)
    out = _ops.rasterize_to_pixels(*args)
    assert out[1].max() > 0.1
    assert out[0].shape[-1] == (4 if with_colors else 0) + (1 if depth else 0)
    hit_starts, hit_pixels, hit_values = out[4:]
    if keep_hits:  # one start per intersection (and the end), every hit of the log inside its tile
        assert hit_starts.shape == (ids.numel() + 1,) and int(hit_starts[-1]) == hit_pixels.numel() > 0
        assert hit_values.shape == (2, hit_pixels.numel()) and bool((hit_pixels >= 0).all() and (hit_pixels < 64).all())
    else:
        assert hit_starts.numel() == 0 and hit_pixels.numel() == 0
    torch.library.opcheck(_ops.rasterize_to_pixels, args)


@pytest.mark.parametrize("depth", [None, "ED"])
def test_backward_from_hit_log_equals_replay(depth):
    """The backward reading the forward's hit log gives the replay's gradients bit for bit."""
    s = _flat_scene(d=4)
    means2d, conics, depths, radii = _projected(s)
    opac = s["opacities"].reshape(1, -1)
    offsets, ids = _ops.intersect_tiles(means2d, conics, opac, depths, radii, s["width"], s["height"], 8)
    colors, bg = s["colors"].reshape(1, -1, 4), s["backgrounds"].reshape(2, 4)
    dep = depths if depth else None
    out = _ops.rasterize_to_pixels(means2d, conics, colors, opac, dep, bg, offsets, ids, s["width"], s["height"], 8, 0,
                                   depth == "ED", True)
    gen = torch.Generator().manual_seed(5)
    g = torch.randn(out[0].shape, generator=gen, dtype=out[0].dtype)
    ga = torch.randn(out[1].shape, generator=gen, dtype=out[1].dtype)
    common = (means2d, conics, colors, opac, dep, bg, offsets, ids, s["width"], s["height"], 8, depth == "ED", g, ga)
    from_log = _ops.rasterize_to_pixels_backward(*common, *out[4:])
    replay = _ops.rasterize_to_pixels_backward(*common, None, None, None)
    assert from_log[0].abs().sum() > 0
    for a, b in zip(from_log, replay):
        assert torch.equal(a, b)
    # A log that does not belong to these tile lists is refused, not read out of bounds.
    bad_pixels = out[5].clone()
    bad_pixels[0] = 63 if int(bad_pixels[0]) != 63 else 0
    bad_pixels[-1] = 1000
    with pytest.raises(RuntimeError, match="hit_starts / hit_pixels do not match"):
        _ops.rasterize_to_pixels_backward(*common, out[4], bad_pixels, out[6])
    with pytest.raises(RuntimeError, match="hit_starts / hit_pixels do not match"):
        _ops.rasterize_to_pixels_backward(*common, out[4][:-1], out[5], out[6])


def _small_footprint_scene(n=300, width=40, height=24, d=3, seed=0):
    """Float32 2D Gaussians of 0.4 to 3 px: most have fewer hits per tile than one vector of lanes,
    some more (the log copy's whole and partial vectors, and the groups at the log's end)."""
    gen = torch.Generator().manual_seed(seed)
    means2d = torch.rand(1, n, 2, generator=gen) * torch.tensor([width, height])
    sigma = 0.4 + 2.6 * torch.rand(1, n, 2, generator=gen)
    rho = 0.6 * (torch.rand(1, n, generator=gen) - 0.5)
    sx, sy = sigma[..., 0], sigma[..., 1]
    det = (sx * sy) ** 2 * (1 - rho ** 2)
    conics = torch.stack([sy ** 2 / det, -rho * sx * sy / det, sx ** 2 / det], -1)
    radii = (3 * sigma.amax(-1)).ceil().to(torch.int32)
    opac = 0.3 + 0.6 * torch.rand(1, n, generator=gen)
    depths = 1 + torch.rand(1, n, generator=gen)
    colors = torch.randn(1, n, d, generator=gen)
    return means2d, conics, depths, radii, opac, colors, width, height


@pytest.mark.parametrize("d,depth,tile", [(3, None, 16), (3, "ED", 8), (64, "ED", 16), (5, None, 16)])
def test_backward_from_hit_log_equals_replay_small_footprints(d, depth, tile):
    """Float32 with small footprints: the log copy's vectors (whole, and partial ones masked past the
    Gaussian's hits) give the replay's gradients bit for bit, and a foreign pixel among a partial
    vector's own lanes is refused."""
    means2d, conics, depths, radii, opac, colors, W, H = _small_footprint_scene(d=d)
    offsets, ids = _ops.intersect_tiles(means2d, conics, opac, depths, radii, W, H, tile)
    dep = depths if depth else None
    out = _ops.rasterize_to_pixels(means2d, conics, colors, opac, dep, None, offsets, ids, W, H, tile, 0,
                                   depth == "ED", True)
    starts = out[4]
    per_entry = starts[1:] - starts[:-1]
    assert bool((per_entry % 8 != 0).any()) and bool((per_entry > 8).any()) and bool((per_entry < 8).any())
    gen = torch.Generator().manual_seed(1)
    g = torch.randn(out[0].shape, generator=gen)
    ga = torch.randn(out[1].shape, generator=gen)
    common = (means2d, conics, colors, opac, dep, None, offsets, ids, W, H, tile, depth == "ED", g, ga)
    from_log = _ops.rasterize_to_pixels_backward(*common, *out[4:])
    replay = _ops.rasterize_to_pixels_backward(*common, None, None, None)
    assert from_log[0].abs().sum() > 0
    for a, b in zip(from_log, replay):
        assert torch.equal(a, b)
    # The first entry in the middle of the log with 1 to 7 hits: a pixel outside the tile in its own lanes.
    e = int(((per_entry > 0) & (per_entry < 8) & (starts[:-1] > starts[-1] // 2)).nonzero()[0])
    bad = out[5].clone()
    bad[int(starts[e + 1]) - 1] = tile * tile + 3
    with pytest.raises(RuntimeError, match="hit_starts / hit_pixels do not match"):
        _ops.rasterize_to_pixels_backward(*common, starts, bad, out[6])


def test_opcheck_backward_ops():
    s = _flat_scene()
    means2d, conics, depths, radii = _projected(s)
    opac = s["opacities"].reshape(1, -1)
    offsets, ids = _ops.intersect_tiles(means2d, conics, opac, depths, radii, s["width"], s["height"], 16)
    colors = s["colors"].reshape(1, -1, 3)
    g = torch.randn(2, s["height"], s["width"], 3, dtype=torch.float64)
    ga = torch.randn(2, s["height"], s["width"], 1, dtype=torch.float64)
    torch.library.opcheck(_ops.rasterize_to_pixels_backward,
                          (means2d, conics, colors, opac, None, None, offsets, ids, s["width"], s["height"], 16, False,
                           g, ga, None, None, None),
                          test_utils=("test_schema", "test_faketensor"))
    log = _ops.rasterize_to_pixels(means2d, conics, colors, opac, None, None, offsets, ids, s["width"], s["height"], 16,
                                   0, False, True)[4:]
    torch.library.opcheck(_ops.rasterize_to_pixels_backward,
                          (means2d, conics, colors, opac, None, None, offsets, ids, s["width"], s["height"], 16, False,
                           g, ga, *log),
                          test_utils=("test_schema", "test_faketensor"))
    vm = torch.randn(1, 2, 10, 2, dtype=torch.float64)
    vc = torch.randn(1, 2, 10, 3, dtype=torch.float64)
    vd = torch.randn(1, 2, 10, dtype=torch.float64)
    torch.library.opcheck(_ops.projection_ewa_backward,
                          (s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"], s["width"], s["height"],
                           0.3, 0.01, 1e10, vm, vc, vd), test_utils=("test_schema", "test_faketensor"))


def _gradcheck_scene(render_mode, with_bg, per_camera, covars=False, batch=()):
    s = make_scene(batch=batch, n=8, n_cams=2, d=2, width=10, height=8, seed=3, scale=(0.15, 0.3), spread=0.5)
    inputs = {k: s[k].clone().requires_grad_() for k in ("means", "quats", "scales", "opacities", "colors")}
    if per_camera:
        inputs["colors"] = torch.rand(batch + (2, 8, 2), dtype=torch.float64).requires_grad_()
    bg = s["backgrounds"].clone().requires_grad_() if with_bg else None
    cov = None
    if covars:
        a = torch.randn(batch + (8, 3, 3), dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.15
        cov = (a @ a.transpose(-1, -2) + 0.01 * torch.eye(3, dtype=torch.float64)).requires_grad_()
    names = list(inputs) + (["backgrounds"] if with_bg else []) + (["covars"] if covars else [])

    def fn(*xs):
        kw = dict(zip(names, xs))
        q = None if covars else kw["quats"]
        sc = None if covars else kw["scales"]
        render, alphas, _ = geal_splat.rasterization(
            kw["means"], q, sc, kw["opacities"], kw["colors"], s["viewmats"], s["Ks"], s["width"], s["height"],
            backgrounds=kw.get("backgrounds"), render_mode=render_mode, tile_size=8, covars=kw.get("covars"))
        return render, alphas

    xs = [inputs[n] for n in inputs] + ([bg] if with_bg else []) + ([cov] if covars else [])
    render, alphas = fn(*xs)
    # A gradcheck on an empty image proves nothing: most pixels must see a Gaussian.
    assert (alphas > 0.05).float().mean() > 0.3, "test scene renders (almost) nothing"
    # fast_mode checks random directional derivatives (v^T J u) of every input: same power to catch a
    # wrong gradient, far fewer forward calls.
    assert torch.autograd.gradcheck(fn, xs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED", "D"])
def test_gradcheck_rasterization(render_mode):
    _gradcheck_scene(render_mode, with_bg=render_mode != "D", per_camera=False)


def test_gradcheck_per_camera_colors_and_batch():
    _gradcheck_scene("RGB+D", with_bg=True, per_camera=True, batch=(2,))


def test_gradcheck_covars():
    _gradcheck_scene("ED", with_bg=False, per_camera=False, covars=True)


@pytest.mark.parametrize("d", [1, 3, 4, 64, 129, 512])
def test_any_channel_count(d):
    s = make_scene(n=8, d=d, dtype=torch.float32)
    render, alphas, _ = call(geal_splat.rasterization, s)
    assert render.shape == (2, s["height"], s["width"], d)
    # every channel is composited with the same weights: channel j = sum_i w_i c_ij + T bg_j
    colors = s["colors"]
    w_render, _, _ = call(geal_splat.rasterization, s, colors=torch.ones_like(colors[..., :1]),
                          backgrounds=torch.zeros(2, 1))
    assert torch.allclose(alphas, w_render, atol=1e-5)
    assert alphas.max() > 0.5
