"""Self-tests of the dense oracle geal_splat._torch_impl against an explicit per-pixel Python loop.

The loop below restates SPEC §2 one Gaussian and one pixel at a time in plain Python/numpy (scipy's
Rotation for the quaternion, written scalar-last, so the quaternion convention is checked by an
independent implementation). The oracle is vectorised (cumprod, masks, chunks, checkpointing); the
tests make sure vectorising changed nothing, then gradcheck the oracle in float64.
"""
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from geal_splat import _torch_impl as ref


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, -1.0, 0.0)):
    """World-to-camera matrix (OpenCV axes: x right, y down, z forward) looking from eye to target."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-8:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
    view = np.eye(4)
    view[:3, :3] = rot
    view[:3, 3] = -rot @ eye
    return view


def intrinsics(width, height, fov_y_deg=50.0):
    fy = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2)
    return np.array([[fy * 1.1, 0, width / 2 + 0.3], [0, fy, height / 2 - 0.2], [0, 0, 1.0]])


def make_scene(n=10, seed=0, dtype=torch.float64, n_cams=2, width=9, height=7, dense=True):
    """A tiny scene where Gaussians overlap strongly (termination, clamp and skip all happen)."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * 0.4
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = 0.05 + 0.25 * torch.rand(n, 3, generator=g, dtype=dtype)
    opac = 0.5 + 0.5 * torch.rand(n, generator=g, dtype=dtype)
    if dense:
        opac[: n // 2] = 1.0  # 0.99 clamp
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    eyes = [(0.2, -0.3, -2.0), (2.0, 0.5, 0.3), (0.0, 1.8, 0.4)][:n_cams]
    viewmats = torch.tensor(np.stack([look_at(e) for e in eyes]), dtype=dtype)
    Ks = torch.tensor(np.stack([intrinsics(width, height)] * n_cams), dtype=dtype)
    bg = torch.rand(n_cams, 3, generator=g, dtype=dtype)
    return dict(means=means, quats=quats, scales=scales, opacities=opac, colors=colors,
                viewmats=viewmats, Ks=Ks, width=width, height=height, backgrounds=bg)


def loop_reference(s, near=0.01, far=1e10, eps2d=0.3, topk=3):
    """SPEC §2, one camera, one Gaussian, one pixel at a time. Returns per-camera numpy arrays."""
    means, quats, scales = (s[k].detach().numpy() for k in ("means", "quats", "scales"))
    opac, colors, bgs = (s[k].detach().numpy() for k in ("opacities", "colors", "backgrounds"))
    W, H = s["width"], s["height"]
    stats = dict(terminated=0, clamped=0, skipped=0)
    results = []
    for view, K, bg in zip(s["viewmats"].numpy(), s["Ks"].numpy(), bgs):
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        proj = []
        for i in range(len(means)):
            w, x, y, z = quats[i]
            R = Rotation.from_quat([x, y, z, w]).as_matrix()  # scipy normalises the quaternion
            S = np.diag(scales[i])
            cov3 = R @ S @ S.T @ R.T
            t = view[:3, :3] @ means[i] + view[:3, 3]
            if t[2] < near or t[2] > far:
                continue
            # gsplat's clamp: [-(cx/fx + 0.3 tan), (W - cx)/fx + 0.3 tan], tan = W / (2 fx).
            tanx, tany = W / (2 * fx), H / (2 * fy)
            ux = min(max(t[0] / t[2], -(cx / fx + 0.3 * tanx)), (W - cx) / fx + 0.3 * tanx)
            uy = min(max(t[1] / t[2], -(cy / fy + 0.3 * tany)), (H - cy) / fy + 0.3 * tany)
            J = np.array([[fx / t[2], 0, -fx * ux / t[2]], [0, fy / t[2], -fy * uy / t[2]]])
            cov2 = J @ view[:3, :3] @ cov3 @ view[:3, :3].T @ J.T + eps2d * np.eye(2)
            if np.linalg.det(cov2) <= 0:
                continue
            proj.append((t[2], i, np.array([fx * t[0] / t[2] + cx, fy * t[1] / t[2] + cy]), np.linalg.inv(cov2)))
        proj.sort(key=lambda p: (p[0], p[1]))
        img = np.zeros((H, W, 4))
        alpha_img = np.zeros((H, W))
        ids = -np.ones((H, W, topk), dtype=np.int64)
        wts = np.zeros((H, W, topk))
        for row in range(H):
            for col in range(W):
                px = np.array([col + 0.5, row + 0.5])
                T, acc, contrib = 1.0, np.zeros(4), []
                for tz, i, m2, conic in proj:
                    d = m2 - px
                    sigma = 0.5 * d @ conic @ d
                    a_raw = opac[i] * math.exp(-sigma)
                    alpha = min(0.99, a_raw)
                    if alpha < 1 / 255:
                        stats["skipped"] += 1
                        continue
                    if T * (1 - alpha) < 1e-4:
                        stats["terminated"] += 1
                        break
                    stats["clamped"] += a_raw > 0.99
                    acc += np.append(colors[i], tz) * alpha * T
                    contrib.append((alpha * T, len(contrib), i))
                    T *= 1 - alpha
                img[row, col] = acc + T * np.append(bg, 0.0)
                alpha_img[row, col] = 1 - T
                contrib.sort(key=lambda c: (-c[0], c[1]))  # largest first, ties: front-most
                for k, (wt, _, i) in enumerate(contrib[:topk]):
                    ids[row, col, k], wts[row, col, k] = i, wt
        results.append((img, alpha_img, ids, wts))
    return results, stats


def test_matches_per_pixel_loop():
    s = make_scene(n=12, n_cams=3)
    expect, stats = loop_reference(s)
    # The scene must exercise every rule being checked, or the comparison proves little.
    assert stats["terminated"] > 0 and stats["clamped"] > 0 and stats["skipped"] > 0, stats
    rgbd, alphas, meta = ref.rasterization(**s, render_mode="RGB+D", topk=3)
    rgbed, _, _ = ref.rasterization(**s, render_mode="RGB+ED")
    for cam, (img, alpha_img, ids, wts) in enumerate(expect):
        np.testing.assert_allclose(rgbd[cam].numpy(), img, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(alphas[cam, ..., 0].numpy(), alpha_img, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(meta["topk_ids"][cam].numpy(), ids)
        np.testing.assert_allclose(meta["topk_weights"][cam].numpy(), wts, rtol=1e-10, atol=1e-14)
        ed = img[..., 3] / np.maximum(alpha_img, 1e-10)
        np.testing.assert_allclose(rgbed[cam, ..., 3].numpy(), ed, rtol=1e-10, atol=1e-12)
    assert (alphas > 0.5).any() and (meta["topk_ids"] >= 0).any()
    assert meta["topk_ids"].dtype == torch.int32


def test_depth_only_modes_and_no_background():
    s = make_scene(n=6, seed=3)
    expect, _ = loop_reference(s)
    bgs = s.pop("backgrounds").numpy()
    depth, alphas, _ = ref.rasterization(**s, render_mode="D")
    ed, _, _ = ref.rasterization(**s, render_mode="ED")
    rgb, _, _ = ref.rasterization(**s, render_mode="RGB")
    assert depth.shape[-1] == 1 and rgb.shape[-1] == 3
    for cam, (img, alpha_img, _, _) in enumerate(expect):
        np.testing.assert_allclose(depth[cam, ..., 0].numpy(), img[..., 3], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ed[cam, ..., 0].numpy(), img[..., 3] / np.maximum(alpha_img, 1e-10), rtol=1e-10)
        # Without a background, colour = loop colour minus the loop's T_final·background.
        np.testing.assert_allclose(rgb[cam].numpy(), img[..., :3] - (1 - alpha_img)[..., None] * bgs[cam],
                                   rtol=1e-9, atol=1e-12)


def test_culling_and_fov_clamp():
    s = make_scene(n=4, seed=1, n_cams=1)
    # Gaussian 0 behind the camera, 1 beyond the far plane, 2 far off-screen (J clamp active).
    view = s["viewmats"][0]
    rot, tvec = view[:3, :3], view[:3, 3]
    cam_to_world = lambda p: rot.T @ (torch.tensor(p, dtype=torch.float64) - tvec)  # noqa: E731
    s["means"] = torch.stack([cam_to_world([0.0, 0.0, -1.0]), cam_to_world([0.0, 0.0, 50.0]),
                              cam_to_world([3.0, 0.1, 1.0]), cam_to_world([0.0, 0.0, 2.0])])
    out, alphas, meta = ref.rasterization(**s, far_plane=20.0, topk=2)
    expect, _ = loop_reference(s, far=20.0, topk=2)
    np.testing.assert_allclose(out[0].numpy(), expect[0][0][..., :3], rtol=1e-10, atol=1e-12)
    assert meta["radii"].shape == (1, 4, 2) and meta["radii"].dtype == torch.int32
    # 2 is off screen: gsplat's rule culls it (its 3.33σ box misses the image), radii 0 as well.
    assert (meta["radii"][0, :3] == 0).all() and (meta["radii"][0, 3] > 0).all()
    assert not meta["valid"][0, :3].any() and meta["valid"][0, 3]
    assert set(meta["topk_ids"].unique().tolist()) <= {-1, 3}


def test_batch_dims_equal_separate_calls():
    scenes = [[make_scene(n=5, seed=10 * i + j) for j in range(3)] for i in range(2)]
    stacked = {k: torch.stack([torch.stack([sc[k] for sc in row]) for row in scenes])
               for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "backgrounds")}
    out, alphas, meta = ref.rasterization(**stacked, width=9, height=7, render_mode="RGB+ED", topk=2)
    assert out.shape == (2, 3, 2, 7, 9, 4) and meta["topk_ids"].shape == (2, 3, 2, 7, 9, 2)
    for i in range(2):
        for j in range(3):
            o, a, m = ref.rasterization(**scenes[i][j], render_mode="RGB+ED", topk=2)
            torch.testing.assert_close(out[i, j], o, rtol=1e-12, atol=1e-12)
            torch.testing.assert_close(meta["topk_ids"][i, j], m["topk_ids"])


def test_covariances_and_per_camera_colors():
    s = make_scene(n=6, seed=4)
    covars = ref.quat_scale_to_covariance(s["quats"], s["scales"])
    a, _, _ = ref.rasterization(**s)
    b, _, _ = ref.rasterization(**{**s, "quats": None, "scales": None}, covars=covars)
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    # Per-camera colours: camera c sees colours c; equal to rendering camera c alone with them.
    per_cam = torch.rand(2, 6, 5, dtype=torch.float64)
    s5 = {**s, "colors": per_cam, "backgrounds": torch.rand(2, 5, dtype=torch.float64)}
    out, _, _ = ref.rasterization(**s5)
    for cam in range(2):
        single = {**s5, "colors": per_cam[cam], "viewmats": s["viewmats"][cam:cam + 1],
                  "Ks": s["Ks"][cam:cam + 1], "backgrounds": s5["backgrounds"][cam:cam + 1]}
        torch.testing.assert_close(out[cam], ref.rasterization(**single)[0][0], rtol=1e-12, atol=1e-12)


def test_chunked_checkpointed_path_matches(monkeypatch):
    s = make_scene(n=8, seed=5)
    inputs = {k: s[k].clone().requires_grad_(True) for k in ("means", "quats", "scales", "opacities", "colors", "backgrounds")}
    cot = torch.randn(2, 7, 9, 4, dtype=torch.float64)

    def run():
        out, alphas, _ = ref.rasterization(**{**s, **inputs}, render_mode="RGB+ED")
        loss = (out * cot).sum() + alphas.sum()
        return [out.detach()] + list(torch.autograd.grad(loss, list(inputs.values())))

    whole = run()
    monkeypatch.setattr(ref, "_CHUNK_ELEMENTS", 16)  # 2 pixels per chunk -> many checkpointed chunks
    chunked = run()
    for x, y in zip(whole, chunked):
        torch.testing.assert_close(x, y, rtol=1e-10, atol=1e-12)


def test_gradcheck_float64():
    s = make_scene(n=5, seed=6, width=6, height=5)
    s["opacities"] = 0.4 + 0.5 * torch.rand(5, dtype=torch.float64)  # stay off the 0.99 clamp's kink
    names = ("means", "quats", "scales", "opacities", "colors", "backgrounds")

    def f(*xs):
        out, alphas, _ = ref.rasterization(**{**s, **dict(zip(names, xs))}, render_mode="RGB+ED")
        return out, alphas

    xs = tuple(s[k].clone().requires_grad_(True) for k in names)
    out, alphas = f(*xs)
    assert (alphas > 0.1).sum() > 10 and out[..., :3].abs().sum() > 0  # not an empty image
    assert torch.autograd.gradcheck(f, xs, eps=1e-6, atol=1e-6, rtol=1e-5, fast_mode=True)


def test_topk_ordering_and_padding():
    s = make_scene(n=3, seed=7)
    _, _, meta = ref.rasterization(**s, topk=5)  # K larger than N: padded with -1 / 0
    ids, w = meta["topk_ids"], meta["topk_weights"]
    assert (ids[..., 3:] == -1).all() and (w[..., 3:] == 0).all()
    assert (w[..., :-1] >= w[..., 1:]).all()
    assert ((ids == -1) == (w == 0)).all()
    assert (ids >= 0).any()


def test_bad_render_mode_is_a_clear_error():
    s = make_scene(n=3)
    with pytest.raises(ValueError, match="render_mode"):
        ref.rasterization(**s, render_mode="RGBD")
    with pytest.raises(ValueError, match="opacities"):
        ref.rasterization(**{**s, "opacities": s["opacities"][:2]})


def tie_scene(dtype=torch.float64):
    """Two Gaussians projecting exactly onto pixel (4, 4)'s centre with equal weights αT there.

    Identity camera, cx = cy = 4.5: a mean (0, 0, z) lands on (4.5, 4.5) exactly, σ = 0, α = o.
    Gaussian 1 is in front (o = 0.25, weight 0.25, T -> 0.75); Gaussian 0 behind has o = 1/3,
    weight fl(1/3 · 0.75) = 0.25 exactly (float32 and float64). Top-K must list 1 (front) first.
    """
    return dict(
        means=torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]], dtype=dtype),
        quats=torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]], dtype=dtype),
        scales=torch.tensor([[0.3, 0.3, 0.3], [0.15, 0.15, 0.15]], dtype=dtype),
        opacities=torch.tensor([1.0 / 3.0, 0.25], dtype=dtype),
        colors=torch.tensor([[1.0, 0, 0], [0, 1.0, 0]], dtype=dtype),
        viewmats=torch.eye(4, dtype=dtype)[None],
        Ks=torch.tensor([[[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]]], dtype=dtype),
        width=9, height=9,
    )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_topk_exact_tie_keeps_front_most(dtype):
    _, _, meta = ref.rasterization(**tie_scene(dtype), topk=2)
    assert meta["topk_weights"][0, 4, 4].tolist() == [0.25, 0.25]
    assert meta["topk_ids"][0, 4, 4].tolist() == [1, 0]
