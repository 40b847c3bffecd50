"""geal_splat.rasterization as a drop-in gsplat: argument order, unsupported keywords, viewmats and
means2d gradients, radii, packed meta, depth-only renders without colours, SH colours, antialiasing,
radius_clip and the off-centre principal-point clamp. Values and gradients are compared with the dense
oracle (geal_splat._torch_impl), gradients also by float64 gradcheck."""
import inspect
import math

import pytest
import torch

import geal_splat
from geal_splat import _torch_impl as oracle
from geal_splat.rendering import antialias_compensation
from test_vs_oracle import check, check_projection_meta, make_scene, run_both

# gsplat 1.x's rasterization(), positional order (gsplat/rendering.py).
GSPLAT_ORDER = ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "width", "height", "near_plane",
                "far_plane", "radius_clip", "eps2d", "sh_degree", "packed", "tile_size", "backgrounds", "render_mode",
                "sparse_grad", "absgrad", "rasterize_mode", "channel_chunk", "distributed", "camera_model",
                "segmented", "covars")
WITH_VIEW = ("means", "quats", "scales", "opacities", "colors", "backgrounds", "viewmats")


def _args(scene, **kw):
    s = dict(scene)
    s.update(kw)
    return [s.pop(k) for k in GSPLAT_ORDER[:9]], s


# ------------------------------------------------------------------------------- signature


def test_positional_order_is_gsplats():
    params = list(inspect.signature(geal_splat.rasterization).parameters.values())
    positional = [p.name for p in params if p.kind == p.POSITIONAL_OR_KEYWORD]
    assert tuple(positional) == GSPLAT_ORDER
    defaults = {p.name: p.default for p in params}
    assert (defaults["near_plane"], defaults["far_plane"], defaults["radius_clip"], defaults["eps2d"]) == (0.01, 1e10, 0.0, 0.3)
    assert defaults["packed"] is True and defaults["tile_size"] == 16 and defaults["rasterize_mode"] == "classic"
    # topk is geal_splat's own: keyword-only, so it can never take a gsplat argument's place.
    assert inspect.signature(geal_splat.rasterization).parameters["topk"].kind == inspect.Parameter.KEYWORD_ONLY


def test_positional_call_reaches_the_right_arguments():
    scene = make_scene(n=20, n_cams=1, width=16, height=12, seed=4)
    pos, kw = _args(scene)
    # ..., near_plane, far_plane, radius_clip, eps2d: a huge radius_clip (12th) culls everything,
    # a large eps2d (13th) blurs the render.
    base, _, _ = geal_splat.rasterization(*pos, 0.01, 1e10, 0.0, 0.3, backgrounds=kw["backgrounds"])
    clipped, alphas, _ = geal_splat.rasterization(*pos, 0.01, 1e10, 1e6, 0.3)
    assert (alphas == 0).all() and clipped.abs().max() == 0
    blurred, _, _ = geal_splat.rasterization(*pos, 0.01, 1e10, 0.0, 5.0, backgrounds=kw["backgrounds"])
    ref_blur, _, _ = oracle.rasterization(*pos, 0.01, 1e10, 0.0, 5.0, backgrounds=kw["backgrounds"])
    torch.testing.assert_close(blurred, ref_blur, rtol=1e-9, atol=1e-10)
    assert (blurred - base).abs().max() > 1e-2


@pytest.mark.parametrize("kw,name", [
    (dict(sparse_grad=True), "sparse_grad"),
    (dict(distributed=True), "distributed"),
    (dict(camera_model="fisheye"), "camera_model"),
    (dict(camera_model="ortho"), "camera_model"),
    (dict(with_ut=True), "with_ut"),
    (dict(radial_coeffs=torch.zeros(1, 6)), "radial_coeffs"),
])
def test_unsupported_gsplat_features_raise_type_error(kw, name):
    scene = make_scene(n=4, n_cams=1, seed=2)
    pos, rest = _args(scene)
    with pytest.raises(TypeError, match=f"{name}.*unsupported gsplat feature"):
        geal_splat.rasterization(*pos, **kw)


def test_unknown_keyword_and_defaults_of_unsupported_features():
    scene = make_scene(n=4, n_cams=1, seed=2)
    pos, _ = _args(scene)
    with pytest.raises(TypeError, match="unexpected keyword argument 'not_an_arg'"):
        geal_splat.rasterization(*pos, not_an_arg=1)
    # gsplat's defaults (and None for later releases' options) are accepted; channel_chunk and segmented
    # change nothing.
    a, _, _ = geal_splat.rasterization(*pos, sparse_grad=False, absgrad=False, distributed=False, camera_model="pinhole",
                                       with_ut=False, radial_coeffs=None)
    b, _, _ = geal_splat.rasterization(*pos, channel_chunk=1, segmented=True)
    assert torch.equal(a, b)
    with pytest.raises(TypeError, match="packed must be a bool"):
        geal_splat.rasterization(*pos, packed=1)
    with pytest.raises(ValueError, match="rasterize_mode must be one of"):
        geal_splat.rasterization(*pos, rasterize_mode="mip")


# ------------------------------------------------------------------------------- viewmats


@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED", "D"])
def test_viewmats_gradient_matches_oracle(render_mode):
    scene = make_scene(n=24, n_cams=3, seed=11)
    inputs = WITH_VIEW if render_mode != "D" else ("means", "quats", "scales", "opacities", "viewmats")
    kernel, ref = run_both(scene, grad_inputs=inputs, render_mode=render_mode)
    check(kernel, ref)
    check_projection_meta(kernel, ref)
    g = kernel["grads"]["viewmats"]
    assert g[..., :3, :].abs().max() > 0 and (g[..., 3, :] == 0).all()  # the bottom row is not used


def test_viewmats_gradient_with_batch_and_covars_matches_oracle():
    scene = make_scene(batch=(2,), n=16, n_cams=2, seed=12)
    a = torch.randn(2, 16, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) * 0.1
    scene["covars"] = a @ a.transpose(-1, -2) + 0.002 * torch.eye(3, dtype=torch.float64)
    scene["quats"] = scene["scales"] = None
    kernel, ref = run_both(scene, grad_inputs=("means", "covars", "opacities", "colors", "viewmats"),
                           render_mode="RGB+D")
    check(kernel, ref)


def test_viewmats_gradient_float32_close_to_float64_oracle():
    scene = make_scene(n=24, n_cams=2, seed=13, dtype=torch.float32)
    kernel, ref = run_both(scene, grad_inputs=WITH_VIEW)
    for k, expected in ref["grads"].items():
        scale = expected.abs().max().item()
        torch.testing.assert_close(kernel["grads"][k].double(), expected, rtol=1e-3, atol=2e-4 * scale)


def test_viewmats_gradcheck_float64():
    scene = make_scene(n=16, n_cams=2, width=10, height=8, seed=3)
    pos, kw = _args(scene)
    views = scene["viewmats"].clone().requires_grad_()
    means = scene["means"].clone().requires_grad_()

    def fn(vm, mu):
        p = list(pos)
        p[0], p[5] = mu, vm
        render, alphas, _ = geal_splat.rasterization(*p, backgrounds=kw["backgrounds"], render_mode="RGB+ED",
                                                     tile_size=8)
        return render, alphas

    _, alphas = fn(views, means)
    assert (alphas > 0.05).float().mean() > 0.3, "test scene renders (almost) nothing"
    assert torch.autograd.gradcheck(fn, (views, means), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


def test_no_viewmats_gradient_path_without_requires_grad_is_identical():
    # The camera-space route (taken when viewmats needs a gradient) renders the same picture.
    scene = make_scene(n=24, n_cams=2, seed=14)
    pos, kw = _args(scene)
    plain, alpha_plain, _ = geal_splat.rasterization(*pos, backgrounds=kw["backgrounds"])
    pos[5] = pos[5].clone().requires_grad_()
    routed, alpha_routed, _ = geal_splat.rasterization(*pos, backgrounds=kw["backgrounds"])
    torch.testing.assert_close(routed.detach(), plain, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(alpha_routed.detach(), alpha_plain, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------------------- means2d


@pytest.mark.parametrize("all_visible", [False, True])
@pytest.mark.parametrize("packed", [False, True])
def test_meta_means2d_receives_the_gradient(packed, all_visible):
    # all_visible: every (camera, Gaussian) pair on screen, where packed meta["means2d"] is a view of
    # the projection's output instead of a gather (the fast path), so its layout and .grad must not change.
    scene = make_scene(batch=(2,), n=20, n_cams=2, seed=21, spread=0.5 if all_visible else 2.0)
    pos, kw = _args(scene)
    assert bool((oracle.rasterization(*pos)[2]["valid"]).all()) == all_visible
    g = torch.Generator().manual_seed(5)
    means = pos[0]
    pos[0] = means.clone().requires_grad_()
    render, alphas, meta = geal_splat.rasterization(*pos, backgrounds=kw["backgrounds"], packed=packed)
    meta["means2d"].retain_grad()
    cot = torch.randn(render.shape, generator=g, dtype=torch.float64)
    (render * cot).sum().backward()
    pos[0] = means.clone().requires_grad_()
    r_render, _, r_meta = oracle.rasterization(*pos, backgrounds=kw["backgrounds"])
    r_meta["means2d"].retain_grad()
    (r_render * cot).sum().backward()
    expected = r_meta["means2d"].grad
    valid = r_meta["valid"]
    if packed:
        assert meta["means2d"].shape == (int(valid.sum()), 2)
        expected = expected[valid]
    else:
        assert meta["means2d"].shape == (2, 2, 20, 2)
    got = meta["means2d"].grad
    assert got is not None and expected.abs().max() > 0
    torch.testing.assert_close(got, expected, rtol=1e-7, atol=1e-9 * expected.abs().max().item())


# ------------------------------------------------------------------------------- radii, packed


def test_radii_per_axis_zero_off_screen():
    scene = make_scene(n=30, n_cams=2, width=24, height=20, seed=31, spread=3.0)  # many off screen
    pos, kw = _args(scene)
    _, _, meta = geal_splat.rasterization(*pos, packed=False)
    _, _, ref = oracle.rasterization(*pos)
    radii = meta["radii"]
    assert radii.shape == (2, 30, 2) and radii.dtype == torch.int32
    assert torch.equal(radii, ref["radii"])
    assert (radii > 0).all(-1).shape == (2, 30)
    m2, r = meta["means2d"].detach(), radii
    on_screen = ((m2[..., 0] + r[..., 0] > 0) & (m2[..., 0] - r[..., 0] < 24) & (m2[..., 1] + r[..., 1] > 0)
                 & (m2[..., 1] - r[..., 1] < 20))
    assert ((radii > 0).all(-1) <= on_screen).all()
    # Both off-screen (projected but outside) and on-screen Gaussians occur in this scene.
    projected = (meta["depths"] > 0.01)
    assert ((radii == 0).all(-1) & projected).any() and (radii > 0).all(-1).any()
    # Per axis from Σ2D's diagonal: ceil(3.33 sqrt(Σ_xx)), ceil(3.33 sqrt(Σ_yy)).
    proj = oracle.project_gaussians(scene["means"], oracle.quat_scale_to_covariance(scene["quats"], scene["scales"]),
                                    scene["viewmats"], scene["Ks"], 24, 20)
    sd = proj["covars2d"][..., [0, 2]].sqrt()
    keep = (radii > 0).all(-1)
    assert torch.equal(radii[keep].double(), torch.ceil(3.33 * sd[keep]))


@pytest.mark.parametrize("radius_clip", [0.0, 2.5])
def test_visible_radii_follows_the_torch_rule(radius_clip):
    # _C.visible_radii (eager rasterization()) against the torch ops torch.compile traces: radii with
    # one axis 0 (a degenerate footprint), both 0 (culled) and around the clip.
    g = torch.Generator().manual_seed(3)
    radii = torch.randint(0, 5, (2, 3, 50, 2), generator=g, dtype=torch.int32)
    visible, masked, largest, every = geal_splat._C.visible_radii(radii, radius_clip)
    expected = (radii > 0).all(-1)
    if radius_clip > 0:
        expected &= (radii > radius_clip).any(-1)
    assert expected.any() and not expected.all() and not every
    assert torch.equal(visible, expected)
    assert torch.equal(masked, radii * expected[..., None]) and masked.dtype == torch.int32
    assert torch.equal(largest, (radii * expected[..., None]).amax(-1))
    assert geal_splat._C.visible_radii(torch.ones(4, 2, dtype=torch.int32), radius_clip)[3] == (radius_clip < 1)
    with pytest.raises(RuntimeError, match="int32"):
        geal_splat._C.visible_radii(radii.float(), radius_clip)


def test_packed_meta_computed_on_read_behaves_as_a_full_dict():
    # The packed per-pair rows and gsplat's intersection keys are computed on first read: every way
    # of reading the dict sees them, with the values an eager dict would hold, and rows that carry a
    # gradient keep it when read later under no_grad.
    scene = make_scene(batch=(2,), n=24, n_cams=3, seed=42, spread=1.5)
    pos, kw = _args(scene)
    pos[0] = pos[0].clone().requires_grad_()
    _, _, meta = geal_splat.rasterization(*pos, backgrounds=kw["backgrounds"], packed=True)
    lazy = ("batch_ids", "camera_ids", "gaussian_ids", "radii", "depths", "conics", "opacities", "isect_ids",
            "flatten_ids", "tiles_per_gauss", "isect_offsets")
    assert all(key in meta for key in lazy) and set(lazy) <= set(iter(meta))
    count = len(meta)
    with torch.no_grad():
        conics = meta["conics"]
    assert conics.requires_grad and conics.grad_fn is not None  # the render's autograd mode
    assert meta.get("gaussian_ids") is not None and meta.get("no_such_key", 7) == 7
    plain = dict(meta)  # keys() and __getitem__: every entry, computed
    assert len(plain) == count == len(meta) and set(plain) == set(meta.keys())
    assert all(isinstance(v, torch.Tensor) for k, v in plain.items() if k in lazy)
    meta["radii"] = "replaced"  # an assignment wins over a not-yet-computed entry
    assert meta["radii"] == "replaced"
    with pytest.raises(KeyError):
        meta["no_such_key"]
    # Without a graph meta["means2d"] is gathered on read: the same rows as with one.
    with torch.no_grad():
        _, _, cold = geal_splat.rasterization(*[p.detach() if torch.is_tensor(p) else p for p in pos],
                                              backgrounds=kw["backgrounds"], packed=True)
    assert "means2d" in cold and not cold["means2d"].requires_grad
    torch.testing.assert_close(cold["means2d"], meta["means2d"].detach(), rtol=0, atol=0)
    for key in ("gaussian_ids", "depths", "isect_ids", "flatten_ids"):
        assert torch.equal(cold[key], plain[key].detach())


def test_packed_meta_matches_dense():
    scene = make_scene(batch=(2,), n=24, n_cams=3, seed=41, spread=1.5)
    pos, kw = _args(scene)
    rd, ad, dense = geal_splat.rasterization(*pos, backgrounds=kw["backgrounds"], packed=False)
    rp, ap, pk = geal_splat.rasterization(*pos, backgrounds=kw["backgrounds"], packed=True)
    assert torch.equal(rd, rp) and torch.equal(ad, ap)
    valid = (dense["radii"] > 0).all(-1)
    assert 0 < int(valid.sum()) < valid.numel()
    b, c, g = valid.nonzero().unbind(-1)
    assert torch.equal(pk["batch_ids"], b) and torch.equal(pk["camera_ids"], c) and torch.equal(pk["gaussian_ids"], g)
    for key in ("radii", "means2d", "depths", "conics", "opacities"):
        torch.testing.assert_close(pk[key], dense[key][valid], rtol=0, atol=0)
    assert dense["batch_ids"] is None and dense["camera_ids"] is None and dense["gaussian_ids"] is None
    # gsplat's intersection keys agree with geal_splat's own and with each other.
    for meta, rows in ((dense, None), (pk, valid.reshape(-1))):
        M = meta["flat_ids"].numel()
        assert meta["isect_ids"].shape == (M,) and meta["flatten_ids"].shape == (M,) and M > 0
        assert (meta["isect_ids"][1:] >= meta["isect_ids"][:-1]).all()  # sorted, as gsplat's
        assert int(meta["tiles_per_gauss"].sum()) == M
        assert meta["isect_offsets"].shape == (2, 3, meta["tile_height"], meta["tile_width"])
        assert torch.equal(meta["isect_offsets"].reshape(-1).long(), meta["tile_offsets"].reshape(-1))
        image = meta["isect_ids"] >> (32 + max((meta["tile_width"] * meta["tile_height"]).bit_length(), 1))
        dense_ids = image * 24 + meta["flat_ids"].long()
        if rows is None:
            assert torch.equal(meta["flatten_ids"].long(), dense_ids)
            assert meta["tiles_per_gauss"].shape == (2, 3, 24)
        else:
            lut = torch.full((rows.numel(),), -1, dtype=torch.long)
            lut[rows] = torch.arange(int(rows.sum()))
            assert torch.equal(meta["flatten_ids"].long(), lut[dense_ids])
            assert meta["tiles_per_gauss"].shape == (int(rows.sum()),)
        depth_bits = (meta["isect_ids"] & 0xFFFFFFFF).to(torch.int32).view(torch.float32)
        torch.testing.assert_close(depth_bits.double(), dense["depths"].reshape(-1)[dense_ids].float().double())
    assert "isect_ids" in pk and pk.get("flatten_ids") is not None


# ------------------------------------------------------------------------------- depth only


@pytest.mark.parametrize("render_mode", ["D", "ED"])
def test_depth_only_without_colors(render_mode):
    scene = make_scene(n=20, n_cams=2, seed=51)
    kernel, ref = run_both(dict(scene, colors=None), grad_inputs=("means", "quats", "scales", "opacities", "viewmats"),
                           render_mode=render_mode)
    check(kernel, ref)
    with_colors, _, _ = geal_splat.rasterization(*_args(scene)[0], render_mode=render_mode)
    torch.testing.assert_close(with_colors, kernel["render"], rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="colors may be None only in the depth-only"):
        geal_splat.rasterization(*_args(dict(scene, colors=None))[0], render_mode="RGB+D")


def test_lower_case_depth_modes_are_refused():
    # gsplat asserts render_mode in ["RGB", "D", "ED", "RGB+D", "RGB+ED"] (gsplat/rendering.py, also its
    # Literal type); it has no lower-case modes, so these are refused.
    scene = make_scene(n=4, n_cams=1, seed=2)
    for mode in ("d", "Ed", "RGB+d", "RGB-Ed"):
        with pytest.raises(ValueError, match="render_mode must be one of"):
            geal_splat.rasterization(*_args(scene)[0], render_mode=mode)


# ------------------------------------------------------------------------------- SH


def _fibonacci_sphere(n):
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (3 - math.sqrt(5)) * i
    r = torch.sqrt(1 - z * z)
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1)


def test_sh_basis_is_orthonormal_on_the_sphere():
    # Independent check of the 16 basis constants and polynomials: ∫ Y_i Y_j dΩ = δ_ij.
    dirs = _fibonacci_sphere(200_000)
    basis = []
    for k in range(16):
        coeffs = torch.zeros(16, 3, dtype=torch.float64)
        coeffs[k, 0] = 1.0
        basis.append(oracle.spherical_harmonics(3, dirs, coeffs.expand(dirs.shape[0], 16, 3))[:, 0])
    Y = torch.stack(basis, dim=-1)  # [P, 16]
    gram = Y.T @ Y * (4 * math.pi / dirs.shape[0])
    torch.testing.assert_close(gram, torch.eye(16, dtype=torch.float64), rtol=0, atol=1e-3)
    # Degree 1 in closed form: the linear band is -C1·y, C1·z, -C1·x.
    coeffs = torch.zeros(4, 3, dtype=torch.float64)
    coeffs[1:, 0] = torch.tensor([1.0, 2.0, 3.0])
    d = torch.tensor([[0.3, -0.5, 0.8]], dtype=torch.float64)
    u = d / d.norm()
    expect = oracle.SH_C1 * (-u[0, 1] * 1.0 + u[0, 2] * 2.0 - u[0, 0] * 3.0)
    torch.testing.assert_close(oracle.spherical_harmonics(1, d * 7.0, coeffs[None])[0, 0], expect)


def test_sh_gradcheck_float64():
    g = torch.Generator().manual_seed(0)
    dirs = torch.randn(6, 3, generator=g, dtype=torch.float64).requires_grad_()
    coeffs = torch.randn(6, 16, 3, generator=g, dtype=torch.float64).requires_grad_()
    for degree in range(4):
        assert torch.autograd.gradcheck(lambda d, c: oracle.spherical_harmonics(degree, d, c), (dirs, coeffs))


@pytest.mark.parametrize("degree,per_camera", [(0, False), (1, False), (3, False), (2, True)])
def test_sh_colors_match_oracle(degree, per_camera):
    scene = make_scene(n=24, n_cams=3, seed=61)
    g = torch.Generator().manual_seed(7)
    shape = (3, 24, 16, 3) if per_camera else (24, 16, 3)
    scene["colors"] = torch.randn(shape, generator=g, dtype=torch.float64) * 0.4
    kernel, ref = run_both(scene, grad_inputs=WITH_VIEW, sh_degree=degree, render_mode="RGB+D")
    check(kernel, ref)
    if degree < 3:  # bands above sh_degree are ignored
        unused = kernel["grads"]["colors"][..., (degree + 1) ** 2:, :]
        assert (unused == 0).all()


def test_sh_view_dependence_and_bad_shapes():
    scene = make_scene(n=24, n_cams=2, seed=62)
    scene["colors"] = torch.zeros(24, 4, 3, dtype=torch.float64)
    scene["colors"][:, 3, 0] = 1.0  # colour from the x band only: differs between the cameras
    pos, kw = _args(scene)
    render, _, _ = geal_splat.rasterization(*pos, sh_degree=1)
    flat, _, _ = geal_splat.rasterization(*pos, sh_degree=0)
    assert (render - flat).abs().max() > 1e-2
    with pytest.raises(ValueError, match="needs K >= 9"):
        geal_splat.rasterization(*pos, sh_degree=2)
    with pytest.raises(ValueError, match="sh_degree must be in 0..3"):
        geal_splat.rasterization(*pos, sh_degree=4)
    pos[4] = torch.zeros(24, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="with sh_degree, colors must have shape"):
        geal_splat.rasterization(*pos, sh_degree=0)


# ------------------------------------------------------------------------------- antialiased, radius_clip


def test_antialias_compensation_formula():
    g = torch.Generator().manual_seed(8)
    a = torch.randn(50, 2, 2, generator=g, dtype=torch.float64)
    cov = a @ a.transpose(-1, -2) * 3 + 0.3 * torch.eye(2, dtype=torch.float64)  # Σ2D with the eps2d dilation
    q = torch.linalg.inv(cov)
    conics = torch.stack([q[:, 0, 0], q[:, 0, 1], q[:, 1, 1]], dim=-1)
    direct = torch.sqrt(torch.linalg.det(cov - 0.3 * torch.eye(2, dtype=torch.float64)).clamp(min=0)
                        / torch.linalg.det(cov))
    torch.testing.assert_close(antialias_compensation(conics, 0.3), direct)


@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED"])
def test_antialiased_matches_oracle(render_mode):
    scene = make_scene(n=24, n_cams=2, seed=71)
    kernel, ref = run_both(scene, grad_inputs=WITH_VIEW, rasterize_mode="antialiased", render_mode=render_mode)
    check(kernel, ref)
    classic, _, _ = geal_splat.rasterization(*_args(scene)[0], render_mode=render_mode)
    assert (classic - kernel["render"]).abs().max() > 1e-3  # the compensation changes the picture
    comp = kernel["meta"]["opacities"] / scene["opacities"]
    assert (comp <= 1 + 1e-12).all() and (comp[kernel["meta"]["valid"]] > 0).all()


def test_radius_clip_matches_oracle():
    scene = make_scene(n=40, n_cams=2, seed=81)
    _, _, meta = geal_splat.rasterization(*_args(scene)[0], packed=False)
    clip = float(meta["radii"][(meta["radii"] > 0).all(-1)].max(-1).values.float().median())
    kernel, ref = run_both(scene, radius_clip=clip)
    check(kernel, ref)
    r = kernel["meta"]["radii"]
    kept = (r > 0).all(-1)
    assert kept.any() and ((meta["radii"] > 0).all(-1) & ~kept).any()  # some culled by the clip, some kept
    assert (r[kept].amax(-1) > clip).all()


# ------------------------------------------------------------------------------- principal point


def test_off_centre_principal_point_uses_gsplats_clamp():
    # cx shifted by 0.2 W: gsplat's clamp [-(cx/fx + 0.3 tan), (W - cx)/fx + 0.3 tan] differs from ±1.3 tan.
    W, H = 40, 30
    fx = fy = 30.0
    cx, cy = 0.7 * W, 0.5 * H
    K = torch.tensor([[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]], dtype=torch.float64)
    tan = 0.5 * W / fx
    tz = 2.0
    u_left = -(cx / fx + 0.3 * tan) - 0.4  # left of the clamp's lower bound (under ±1.3 tan it would be free)
    means = torch.tensor([[u_left * tz, 0.0, tz], [0.2, 0.1, tz]], dtype=torch.float64)
    scales = torch.tensor([[0.9, 0.3, 0.5], [0.2, 0.2, 0.2]], dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]], dtype=torch.float64)
    proj = oracle.project_gaussians(means, oracle.quat_scale_to_covariance(quats, scales), torch.eye(4)[None].double(),
                                    K, W, H)
    ux = -(cx / fx + 0.3 * tan)  # clamped
    J = torch.tensor([[fx / tz, 0, -fx * ux / tz], [0, fy / tz, 0.0]], dtype=torch.float64)
    cov2 = J @ torch.diag(scales[0] ** 2) @ J.T + 0.3 * torch.eye(2, dtype=torch.float64)
    torch.testing.assert_close(proj["covars2d"][0, 0], torch.stack([cov2[0, 0], cov2[0, 1], cov2[1, 1]]))
    scene = dict(means=means, quats=quats, scales=scales, opacities=torch.tensor([0.9, 0.8], dtype=torch.float64),
                 colors=torch.tensor([[1.0, 0.2, 0.1], [0.1, 0.5, 1.0]], dtype=torch.float64),
                 viewmats=torch.eye(4, dtype=torch.float64)[None], Ks=K, width=W, height=H)
    kernel, ref = run_both(scene, grad_inputs=WITH_VIEW[:5] + ("viewmats",))
    check(kernel, ref)
    check_projection_meta(kernel, ref)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_antialiased_point_gaussians_and_small_footprints_stay_finite(dtype):
    # Found by the fuzz harness: zero scales make det(Σ2D − eps2d·I) = 0 (sqrt's slope is infinite
    # there; rounding can even make it negative), and the expanded 1 − ε(a + c) + ε²(ac − b²) lost the
    # digits of small footprints in float32 (2e-4 relative in alpha).
    scene = make_scene(n=24, n_cams=2, seed=91, dtype=dtype)
    scene["scales"] = scene["scales"].clone()
    scene["scales"][:8] = 0.0  # points
    scene["scales"][8:16] *= 0.02  # footprints well below a pixel: compensation ≪ 1
    kernel, ref = run_both(scene, grad_inputs=WITH_VIEW, rasterize_mode="antialiased")
    for k, g in kernel["grads"].items():
        assert torch.isfinite(g).all(), k
    comp = kernel["meta"]["opacities"] / scene["opacities"]
    small = comp[:, 8:16][kernel["meta"]["valid"][:, 8:16]]
    assert small.numel() > 0 and (small < 0.5).all()
    assert (comp[:, :8][kernel["meta"]["valid"][:, :8]] == 0).all()
    if dtype == torch.float64:
        check(kernel, ref)
    else:
        torch.testing.assert_close(kernel["alphas"].double(), ref["alphas"], rtol=1e-5, atol=2e-6)


def test_compile_fullgraph_with_gsplat_features():
    # viewmats gradient, SH colours, antialiasing and the packed layout (a data-dependent nnz) trace
    # with torch.compile(fullgraph=True) and match eager, gradients included.
    torch._dynamo.reset()
    scene = make_scene(n=20, n_cams=2, width=24, height=20, seed=95, dtype=torch.float32)
    sh = torch.randn(20, 4, 3, generator=torch.Generator().manual_seed(1)) * 0.3

    def f(means, colors, viewmats):
        render, _, meta = geal_splat.rasterization(means, scene["quats"], scene["scales"], scene["opacities"], colors,
                                                   viewmats, scene["Ks"], 24, 20, sh_degree=1,
                                                   rasterize_mode="antialiased", packed=True)
        return render, meta["means2d"]

    leaves = [[x.clone().requires_grad_() for x in (scene["means"], sh, scene["viewmats"])] for _ in range(2)]
    outs = [torch.compile(f, fullgraph=True, backend="aot_eager")(*leaves[0]), f(*leaves[1])]
    torch.testing.assert_close(outs[0][0], outs[1][0])
    assert outs[0][1].shape == outs[1][1].shape and outs[1][0].abs().max() > 0
    g = torch.randn_like(outs[1][0])
    for (render, _), xs in zip(outs, leaves):
        (render * g).sum().backward()
    for xc, xe in zip(*leaves):
        torch.testing.assert_close(xc.grad, xe.grad, rtol=1e-4, atol=1e-5)


def test_gradcheck_float64_sh_and_antialiased():
    scene = make_scene(n=16, n_cams=2, width=10, height=8, seed=3)
    pos, kw = _args(scene)
    sh = (torch.randn(16, 4, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 0.3)
    xs = [x.clone().requires_grad_() for x in (pos[0], pos[1], pos[2], pos[3], sh, pos[5])]

    def fn(means, quats, scales, opacities, colors, viewmats):
        p = list(pos)
        p[:6] = means, quats, scales, opacities, colors, viewmats
        render, alphas, _ = geal_splat.rasterization(*p, sh_degree=1, rasterize_mode="antialiased", tile_size=8,
                                                     render_mode="RGB+D")
        return render, alphas

    _, alphas = fn(*xs)
    assert (alphas > 0.05).float().mean() > 0.3, "test scene renders (almost) nothing"
    assert torch.autograd.gradcheck(fn, xs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)
