"""geal_splat.rasterization (C++ tile kernels) against the dense PyTorch oracle, values and gradients.

Every case renders one scene with both implementations, compares every output, then back-propagates
the same random cotangents through both and compares the gradient of every input. Scenes are small
(a few dozen Gaussians, images of a few hundred pixels) so the oracle stays fast, but each is built
to exercise something: anisotropic rotated Gaussians, unnormalised quaternions, Gaussians behind the
camera, off-screen Gaussians under the J clamp, heavy overlap (the 1e-4 termination and the 0.99
clamp), channel counts up to 512, batch dimensions, per-camera colours, every render mode, all tile
sizes and top-K contributors. Each scene asserts its render is not empty.
"""
import inspect
import math

import pytest
import torch

import geal_splat
from geal_splat import _torch_impl as oracle

F64 = dict(rtol=1e-9, atol=1e-10)  # float rounding of two float64 evaluations of the same sums
GRAD_INPUTS = ("means", "quats", "scales", "opacities", "colors", "backgrounds")


def look_at(eye, up=(0.0, -1.0, 0.0), dtype=torch.float64):
    """World-to-camera (OpenCV axes) for a camera at eye looking at the origin."""
    eye = torch.tensor(eye, dtype=torch.float64)
    z = -eye / eye.norm()
    x = torch.linalg.cross(z, torch.tensor(up, dtype=torch.float64))
    if x.norm() < 1e-6:
        x = torch.linalg.cross(z, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = torch.stack([x, y, z])
    view[:3, 3] = -view[:3, :3] @ eye
    return view.to(dtype)


def make_scene(batch=(), n=24, n_cams=2, width=20, height=16, d=3, seed=0, dtype=torch.float64,
               spread=0.6, per_camera_colors=False, opacity_range=(0.2, 1.0), backgrounds=True):
    """Random anisotropic Gaussians near the origin and cameras around it, with leading batch dims."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *shape: torch.rand(*shape, generator=g, dtype=torch.float64)  # noqa: E731
    means = (r(*batch, n, 3) - 0.5) * spread
    quats = torch.randn(*batch, n, 4, generator=g, dtype=torch.float64) * (0.5 + 1.5 * r(*batch, n, 1))
    scales = torch.exp(math.log(0.02) + (math.log(0.25) - math.log(0.02)) * r(*batch, n, 3))
    lo, hi = opacity_range
    opacities = lo + (hi - lo) * r(*batch, n)
    cshape = (*batch, n_cams, n, d) if per_camera_colors else (*batch, n, d)
    colors = r(*cshape) * 2 - 0.5
    views, ks = [], []
    for c in range(n_cams):
        theta = 2 * math.pi * (c + 0.3 * r(1).item()) / max(n_cams, 1)
        phi = (r(1).item() - 0.5) * 1.8
        dist = 1.6 + r(1).item()
        eye = (dist * math.cos(phi) * math.sin(theta), dist * math.sin(phi), -dist * math.cos(phi) * math.cos(theta))
        views.append(look_at(eye))
        fy = 0.5 * height / math.tan(math.radians(30 + 30 * r(1).item()) / 2)
        ks.append(torch.tensor([[fy * (0.8 + 0.4 * r(1).item()), 0, width / 2 + r(1).item() - 0.5],
                                [0, fy, height / 2 + r(1).item() - 0.5], [0, 0, 1]], dtype=torch.float64))
    viewmats = torch.stack(views).expand(*batch, n_cams, 4, 4).clone()
    Ks = torch.stack(ks).expand(*batch, n_cams, 3, 3).clone()
    scene = dict(means=means, quats=quats, scales=scales, opacities=opacities, colors=colors,
                 viewmats=viewmats, Ks=Ks, width=width, height=height)
    if backgrounds:
        scene["backgrounds"] = r(*batch, n_cams, d)
    return {k: (v.to(dtype) if torch.is_tensor(v) else v) for k, v in scene.items()}


def run_both(scene, grad_inputs=GRAD_INPUTS, seed=1, oracle_dtype=torch.float64, **kwargs):
    """Render with kernel and oracle; return both outputs and the grads of the same random loss."""
    results = []
    names = [k for k in grad_inputs if k in scene and scene[k] is not None]
    cot = None
    for impl, dtype in ((geal_splat.rasterization, None), (oracle.rasterization, oracle_dtype)):
        inputs = {k: (v.to(dtype) if dtype is not None and torch.is_tensor(v) else v) for k, v in scene.items()}
        leaves = {k: inputs[k].detach().clone().requires_grad_(True) for k in names}
        inputs.update(leaves)
        # The kernel runs with torch's default threads; the oracle's many small elementwise ops run
        # on one (on a busy machine each 2-thread OpenMP region can stall for a scheduler slice).
        threads = torch.get_num_threads()
        if impl is oracle.rasterization:
            torch.set_num_threads(1)
        try:
            extra = dict(packed=False) if impl is geal_splat.rasterization else {}  # meta as [..., C, N, ...]
            render, alphas, meta = impl(**inputs, **kwargs, **extra)
            if cot is None:  # the same cotangents for both implementations
                g = torch.Generator().manual_seed(seed)
                cot = (torch.randn(render.shape, generator=g, dtype=torch.float64),
                       torch.randn(alphas.shape, generator=g, dtype=torch.float64))
            loss = (render * cot[0].to(render.dtype)).sum() + (alphas * cot[1].to(alphas.dtype)).sum()
            grads = torch.autograd.grad(loss, [leaves[k] for k in names], allow_unused=True)
        finally:
            torch.set_num_threads(threads)
        results.append(dict(render=render.detach(), alphas=alphas.detach(), meta=meta,
                            grads={k: (None if gr is None else gr.detach()) for k, gr in zip(names, grads)}))
    return results[0], results[1]


def assert_close_scaled(actual, expected, rtol, atol_rel, what):
    """assert_close with an absolute tolerance relative to the reference's magnitude."""
    assert actual is not None, f"{what}: the kernel gave no gradient"
    assert actual.shape == expected.shape, f"{what}: shape {tuple(actual.shape)} != {tuple(expected.shape)}"
    scale = max(expected.abs().max().item(), 1e-30)
    torch.testing.assert_close(actual.to(expected.dtype), expected, rtol=rtol, atol=atol_rel * scale,
                               msg=lambda m: f"{what}: {m}")


def check(kernel, ref, rtol=1e-9, atol_rel=1e-10, grad_rtol=1e-7, grad_atol_rel=1e-8, min_coverage=0.05):
    """Compare renders, alphas and every gradient; insist the render is not empty."""
    assert (ref["alphas"] > 0.05).float().mean() >= min_coverage, "scene renders (almost) nothing"
    assert kernel["render"].shape == ref["render"].shape
    assert kernel["alphas"].shape == ref["alphas"].shape
    assert_close_scaled(kernel["render"], ref["render"], rtol, atol_rel, "render_colors")
    assert_close_scaled(kernel["alphas"], ref["alphas"], rtol, atol_rel, "render_alphas")
    for k, expected in ref["grads"].items():
        assert expected is not None and expected.abs().max() > 0, f"oracle gradient of {k} is zero"
        assert_close_scaled(kernel["grads"][k], expected, grad_rtol, grad_atol_rel, f"grad {k}")


def check_projection_meta(kernel, ref, rtol=1e-9, atol=1e-9):
    """means2d, depths, conics agree wherever the oracle keeps the Gaussian; the kernel culls no more."""
    km, rm = kernel["meta"], ref["meta"]
    valid = rm["valid"]
    kvalid = (km["radii"] > 0).all(-1)
    assert not (kvalid & ~valid).any(), "kernel keeps a Gaussian the oracle culls"
    torch.testing.assert_close(km["depths"].detach().to(rm["depths"].dtype), rm["depths"].detach(), rtol=rtol, atol=atol)
    both = kvalid & valid
    assert both.any()
    for key in ("means2d", "conics"):
        torch.testing.assert_close(km[key].detach().to(rm[key].dtype)[both], rm[key].detach()[both], rtol=rtol, atol=atol)
    torch.testing.assert_close(km["radii"][both], rm["radii"][both])


# ------------------------------------------------------------------------------------ channels


# 1-4: compile-time row mode; 5 up to kRowModeMaxChannels (14 on SSE2, 24 on AVX2, 31 on AVX-512):
# row mode with a run-time count; past it the hit-list path (whole vectors and a tail). The counts
# around each limit run on whichever path the CPU picks.
@pytest.mark.parametrize("d", [1, 3, 4, 5, 8, 14, 15, 16, 17, 24, 25, 31, 32, 64, 129, 512])
def test_channels(d):
    big = d >= 64
    scene = make_scene(d=d, n=10 if big else 24, width=12 if big else 20, height=10 if big else 16, seed=d)
    kernel, ref = run_both(scene, render_mode="RGB+ED")
    check(kernel, ref)
    check_projection_meta(kernel, ref)


@pytest.mark.parametrize("d", [6, 16, 31])
@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED"])
def test_run_time_row_mode_with_backgrounds(d, render_mode):
    # The row-mode write-out adds T * background per channel for a run-time channel count.
    scene = make_scene(d=d, n=24, width=23, height=17, seed=90 + d, backgrounds=True)
    kernel, ref = run_both(scene, render_mode=render_mode)
    check(kernel, ref)


# ------------------------------------------------------------------------------------ cameras


@pytest.mark.parametrize("n_cams", [1, 5])
def test_cameras(n_cams):
    # Random positions, fx != fy, off-centre principal points, a non-square image.
    scene = make_scene(n=24, n_cams=n_cams, width=26, height=15, seed=70 + n_cams)
    kernel, ref = run_both(scene, render_mode="RGB+ED", topk=2)
    check(kernel, ref)
    check_projection_meta(kernel, ref)
    torch.testing.assert_close(kernel["meta"]["topk_ids"], ref["meta"]["topk_ids"])


# ------------------------------------------------------------------ modes x tiles x backgrounds


@pytest.mark.parametrize("tile_size", [8, 16, 32])
@pytest.mark.parametrize("render_mode", ["RGB", "D", "ED", "RGB+D", "RGB+ED"])
@pytest.mark.parametrize("with_bg", [False, True])
def test_modes_tiles_backgrounds(tile_size, render_mode, with_bg):
    # Depth-only modes ignore backgrounds (documented in both): passing one must change nothing.
    scene = make_scene(n=20, width=37, height=21, seed=tile_size, backgrounds=with_bg)
    grads = GRAD_INPUTS if render_mode not in ("D", "ED") else tuple(k for k in GRAD_INPUTS if k not in ("colors", "backgrounds"))
    kernel, ref = run_both(scene, grad_inputs=grads, render_mode=render_mode, tile_size=tile_size)
    check(kernel, ref)
    assert kernel["render"].shape[-1] == {"RGB": 3, "D": 1, "ED": 1, "RGB+D": 4, "RGB+ED": 4}[render_mode]


# --------------------------------------------------------------------------------- empty tiles


@pytest.mark.parametrize("d", [3, 7])
@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED", "RGB+D"])
@pytest.mark.parametrize("with_bg", [False, True])
def test_empty_tiles(d, render_mode, with_bg):
    # Small Gaussians gathered near the image's centre at 48x40 with 8-pixel tiles: most tiles hold no
    # Gaussian, which the kernels write and differentiate without blending (background, alpha 0,
    # depth 0, empty top-K; only the background has a gradient there). Both channel paths (D <= 4 in
    # row mode, and the general one), with top-K in the second (which leaves row mode).
    scene = make_scene(n=18, width=48, height=40, d=d, spread=0.15, seed=40 + d, backgrounds=with_bg)
    scene["scales"] = scene["scales"] * 0.4
    topk = 0 if d == 3 else 3
    kernel, ref = run_both(scene, render_mode=render_mode, tile_size=8, topk=topk,
                           grad_inputs=GRAD_INPUTS if with_bg else GRAD_INPUTS[:-1])
    check(kernel, ref, min_coverage=0.02)
    meta = kernel["meta"]
    counts = torch.diff(torch.cat([meta["tile_offsets"].flatten(), torch.tensor([meta["flat_ids"].numel()])]))
    assert (counts == 0).float().mean() > 0.4 and (counts > 0).any(), "scene does not leave most tiles empty"
    empty = ref["alphas"][..., 0] == 0
    assert empty.float().mean() > 0.3
    expected_bg = scene["backgrounds"][:, None, None, :] if with_bg else torch.zeros(d, dtype=torch.float64)
    torch.testing.assert_close(kernel["render"][..., :d][empty], expected_bg.expand(*empty.shape, d)[empty], rtol=0, atol=0)
    if render_mode != "RGB":
        assert (kernel["render"][..., d][empty] == 0).all()
    if topk:
        assert (meta["topk_ids"][empty] == -1).all() and (meta["topk_weights"][empty] == 0).all()
        torch.testing.assert_close(meta["topk_ids"], ref["meta"]["topk_ids"])


# --------------------------------------------------------------------------------- batch dims


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
@pytest.mark.parametrize("per_camera_colors", [False, True])
def test_batch_dims(batch, per_camera_colors):
    scene = make_scene(batch=batch, n=12, n_cams=2, width=14, height=12, seed=len(batch) + 7 * per_camera_colors,
                       per_camera_colors=per_camera_colors, d=4)
    kernel, ref = run_both(scene, render_mode="RGB+D")
    check(kernel, ref)
    assert kernel["render"].shape == (*batch, 2, 12, 14, 5)


# ----------------------------------------------------------------------- overlap: T_min, 0.99


def test_heavy_overlap_termination_and_clamp(monkeypatch):
    # 60 near-opaque Gaussians stacked in front of the camera: most pixels stop at T < 1e-4 and
    # many alphas hit the 0.99 clamp.
    scene = make_scene(n=60, n_cams=2, width=24, height=20, spread=0.25, opacity_range=(0.9, 1.0), seed=11)
    scene["scales"] = scene["scales"] * 0 + torch.tensor([0.25, 0.15, 0.2], dtype=torch.float64)
    scene["opacities"][:30] = 1.0  # o·exp(−σ) > 0.99 near their centres ...
    scene["scales"][:4] = 0.7  # ... which for these wide ones covers many pixels
    kernel, ref = run_both(scene, render_mode="RGB+ED", topk=4)
    check(kernel, ref, min_coverage=0.5)
    # The scene exercises both rules: dropping either changes the oracle's answer.
    base = ref["render"]
    for name, value in (("T_MIN", 0.0), ("ALPHA_MAX", 1.0 - 1e-6)):
        with monkeypatch.context() as m:
            m.setattr(oracle, name, value)
            with torch.no_grad():
                changed = oracle.rasterization(**scene, render_mode="RGB+ED")[0]
        assert (changed - base).abs().max() > 1e-3, f"scene does not exercise {name}"
    torch.testing.assert_close(kernel["meta"]["topk_ids"], ref["meta"]["topk_ids"])
    assert_close_scaled(kernel["meta"]["topk_weights"].detach(), ref["meta"]["topk_weights"].detach(), 1e-9, 1e-10,
                        "topk_weights")


# ------------------------------------------------------------------------------------- top-K


@pytest.mark.parametrize("k", [1, 3, 8])
def test_topk_ids_and_weights(k):
    scene = make_scene(n=16, width=20, height=18, seed=20 + k)
    kernel, ref = run_both(scene, render_mode="RGB", topk=k)
    check(kernel, ref)
    kid, rid = kernel["meta"]["topk_ids"], ref["meta"]["topk_ids"]
    kw, rw = kernel["meta"]["topk_weights"].detach(), ref["meta"]["topk_weights"].detach()
    assert kid.dtype == torch.int32 and kid.shape == (2, 18, 20, k)
    assert (rid >= 0).any() and (rid == -1).any() if k == 8 else (rid >= 0).any()
    torch.testing.assert_close(kid, rid)
    assert_close_scaled(kw, rw, 1e-9, 1e-10, "topk_weights")


# --------------------------------------------------------------------- camera-space corner cases


def test_behind_camera_and_off_screen_under_fov_clamp():
    scene = make_scene(n=30, n_cams=1, width=24, height=20, seed=31, spread=0.5)
    view = scene["viewmats"][0]
    rot, tvec = view[:3, :3], view[:3, 3]
    fx, fy = scene["Ks"][0, 0, 0].item(), scene["Ks"][0, 1, 1].item()
    tan_x, tan_y = 12 / fx, 10 / fy
    cam_pts = torch.tensor([
        [0.0, 0.0, -0.5], [0.1, 0.0, 0.005],  # behind the camera, in front of it but nearer than near
        [1.6 * tan_x * 2.0, 0.0, 2.0], [-1.5 * tan_x * 1.5, 0.3, 1.5],  # right / left of the view
        [0.2, 1.45 * tan_y * 2.5, 2.5], [0.0, -2.0 * tan_y * 1.2, 1.2],  # below / above
    ], dtype=torch.float64)
    scene["means"][:6] = (cam_pts - tvec) @ rot  # camera -> world: R^T (p - t)
    scene["scales"][2:6] = torch.tensor([0.6, 0.5, 0.4], dtype=torch.float64)  # large: they reach in
    kernel, ref = run_both(scene, render_mode="RGB+D")
    check(kernel, ref)
    check_projection_meta(kernel, ref)
    assert not ref["meta"]["valid"][0, :2].any() and ref["meta"]["valid"][0, 2:6].all()
    # The off-screen ones are clamped in J and still reach the image (their 3.33σ boxes overlap it).
    assert (ref["meta"]["radii"][0, 2:6] > 0).all() and (kernel["meta"]["radii"][0, 2:6] > 0).all()


# ---------------------------------------------------------------------------------- float32


@pytest.mark.parametrize("d", [3, 64])
def test_float32_matches_float64_oracle(d):
    scene = make_scene(n=40, width=28, height=24, d=d, seed=40 + d, dtype=torch.float32)
    kernel, ref = run_both(scene, render_mode="RGB+ED", topk=2)
    assert kernel["render"].dtype == torch.float32
    check(kernel, ref, rtol=1e-4, atol_rel=2e-5, grad_rtol=1e-3, grad_atol_rel=2e-4)


# -------------------------------------------------------------------------------- covariances


def test_given_covariances():
    assert "covars" in inspect.signature(geal_splat.rasterization).parameters
    scene = make_scene(n=20, width=22, height=18, seed=50)
    covars = oracle.quat_scale_to_covariance(scene["quats"], scene["scales"])
    # A general SPD matrix, not only R S S^T R^T of the same scene: add a random SPD part.
    g = torch.Generator().manual_seed(51)
    a = torch.randn(20, 3, 3, generator=g, dtype=torch.float64) * 0.05
    scene["covars"] = covars + a @ a.transpose(-1, -2)
    scene["quats"] = scene["scales"] = None
    kernel, ref = run_both(scene, grad_inputs=("means", "covars", "opacities", "colors", "backgrounds"),
                           render_mode="RGB+ED")
    check(kernel, ref)


# ------------------------------------------------------------------------------- exact ties


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_topk_exact_tie_keeps_front_most(dtype):
    # Two Gaussians land exactly on pixel (4, 4)'s centre (σ = 0, α = o): the front one (index 1,
    # o = 0.25) weighs 0.25 and leaves T = 0.75; the back one (index 0, o = 1/3) weighs
    # fl(1/3 · 0.75) = 0.25 too. Top-K must list the front-most first.
    scene = dict(
        means=torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]], dtype=dtype),
        quats=torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]], dtype=dtype),
        scales=torch.tensor([[0.3, 0.3, 0.3], [0.15, 0.15, 0.15]], dtype=dtype),
        opacities=torch.tensor([1.0 / 3.0, 0.25], dtype=dtype),
        colors=torch.tensor([[1.0, 0, 0], [0, 1.0, 0]], dtype=dtype),
        viewmats=torch.eye(4, dtype=dtype)[None],
        Ks=torch.tensor([[[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]]], dtype=dtype),
        width=9, height=9,
    )
    for tile_size in (8, 16):
        _, _, meta = geal_splat.rasterization(**scene, topk=2, tile_size=tile_size)
        assert meta["topk_weights"][0, 4, 4].tolist() == [0.25, 0.25]
        assert meta["topk_ids"][0, 4, 4].tolist() == [1, 0]
        _, _, ref_meta = oracle.rasterization(**scene, topk=2)
        torch.testing.assert_close(meta["topk_ids"], ref_meta["topk_ids"])


def test_equal_depths_composite_in_index_order():
    # Gaussians at exactly the same depth: the order (and so the render) is by index. Swapping the
    # two must change the picture, and the kernel must follow the oracle in both orders.
    scene = make_scene(n=2, n_cams=1, width=16, height=16, seed=60, backgrounds=False)
    view = scene["viewmats"][0]
    rot, tvec = view[:3, :3], view[:3, 3]
    cam = torch.tensor([[0.05, 0.0, 2.0], [-0.05, 0.02, 2.0]], dtype=torch.float64)
    scene["means"] = (cam - tvec) @ rot
    scene["opacities"] = torch.tensor([0.9, 0.8], dtype=torch.float64)
    scene["scales"] = torch.tensor([[0.2, 0.1, 0.15], [0.12, 0.2, 0.1]], dtype=torch.float64)
    renders = []
    for perm in ([0, 1], [1, 0]):
        s = {**scene, **{k: scene[k][perm] for k in ("means", "quats", "scales", "opacities", "colors")}}
        kernel, ref = run_both(s, render_mode="RGB+D")
        check(kernel, ref)
        renders.append(ref["render"])
    assert (renders[0] - renders[1]).abs().max() > 1e-3


# ------------------------------------------------------- needles, faint Gaussians, float32 drift


@pytest.mark.parametrize("tile_size", [8, 16, 32])
def test_needles_and_faint_gaussians(tile_size):
    # 125:1 needles reach far along one axis, faint ones (o just above 1/255) barely reach at all:
    # both test that the opacity-aware tile extent is conservative in every direction.
    scene = make_scene(n=40, n_cams=2, width=40, height=33, seed=100 + tile_size)
    scene["scales"] = torch.full((40, 3), 0.004, dtype=torch.float64)
    scene["scales"][:, 0] = 0.5
    scene["opacities"][:3] = torch.tensor([0.0045, 0.006, 0.01], dtype=torch.float64)
    kernel, ref = run_both(scene, render_mode="RGB+ED", topk=3, tile_size=tile_size)
    check(kernel, ref)
    torch.testing.assert_close(kernel["meta"]["topk_ids"], ref["meta"]["topk_ids"])


def test_float32_heavy_overlap_gradients_do_not_drift():
    # SPEC §2: recovering T by dividing by (1 − α) with α up to 0.99 drifts in float32. Eighty
    # near-opaque Gaussians per pixel make any such drift visible against the float64 oracle.
    scene = make_scene(n=80, n_cams=2, width=24, height=20, spread=0.25, opacity_range=(0.9, 1.0), seed=12,
                       dtype=torch.float32)
    scene["scales"] = scene["scales"] * 0 + torch.tensor([0.25, 0.15, 0.2])
    scene["opacities"][:40] = 1.0
    scene["scales"][:4] = 0.7
    kernel, ref = run_both(scene, render_mode="RGB+ED", topk=4)
    check(kernel, ref, rtol=1e-4, atol_rel=1e-5, grad_rtol=1e-4, grad_atol_rel=2e-5, min_coverage=0.5)
