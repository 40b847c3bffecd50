"""geal.render: GEAL's rendering configuration (SPEC §3) on the real geal_splat rasterizer."""
import math

import matplotlib
import numpy as np
import pytest
import torch

from geal import render


def sphere_cloud(n=400, seed=0, radius=1.0, center=(0.0, 0.0, 0.0)):
    """Points spread evenly on a sphere (Fibonacci lattice), with a tiny seeded wobble."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = math.pi * (1 + 5 ** 0.5) * k
    pts = np.stack([np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)], axis=1)
    pts += np.random.default_rng(seed).normal(scale=0.003, size=pts.shape)
    return torch.tensor(pts * radius + np.asarray(center), dtype=torch.float32)


# ---------------------------------------------------------------------------------------------
# Normalisation, Gaussians, cameras (no rasterizer needed).


def test_normalize_points_centres_and_scales_each_cloud():
    pts = torch.stack([sphere_cloud(100) * 7 + 3, sphere_cloud(100, seed=1) * 0.1 - 2])
    out = render.normalize_points(pts)
    assert out.shape == pts.shape
    torch.testing.assert_close(out.mean(dim=1), torch.zeros(2, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(out.norm(dim=2).amax(dim=1), torch.full((2,), 0.5))


def test_points_to_gaussians_follows_the_sigma_rule():
    pts = torch.randn(2, 150, 3, generator=torch.Generator().manual_seed(0))
    g = render.points_to_gaussians(pts)
    means = render.normalize_points(pts)
    torch.testing.assert_close(g["means"], means)
    # Brute force: mean squared distance to the 3 nearest other points, to the power 0.55.
    for b in range(2):
        d2 = ((means[b, :, None] - means[b, None]) ** 2).sum(-1)
        d2.fill_diagonal_(float("inf"))
        expected = d2.sort(dim=1).values[:, :3].mean(1) ** 0.55
        torch.testing.assert_close(g["scales"][b], expected[:, None].expand(150, 3), rtol=1e-4, atol=1e-6)
    assert torch.equal(g["quats"], torch.tensor([1.0, 0, 0, 0]).expand(2, 150, 4))
    assert torch.equal(g["opacities"], torch.full((2, 150), 0.8))


def test_neighbour_sigma_chunks_agree(monkeypatch):
    pts = render.normalize_points(torch.randn(1, 300, 3, generator=torch.Generator().manual_seed(1)))
    whole = render._neighbour_sigma(pts)  # the computation itself, not the per-cloud cache
    monkeypatch.setattr(render, "_KNN_CHUNK_ELEMENTS", 300 * 7)  # 7 query points per chunk
    torch.testing.assert_close(render._neighbour_sigma(pts), whole)


def test_neighbour_sigma_cache_returns_what_it_would_compute(monkeypatch):
    cache = render._SigmaCache(max_clouds=3)
    monkeypatch.setattr(render, "_SIGMAS", cache)
    g = torch.Generator().manual_seed(2)
    clouds = render.normalize_points(torch.randn(4, 80, 3, generator=g))
    computed = []
    direct = render._neighbour_sigma

    def compute(points):
        computed.append(points.shape[0])
        return direct(points)

    monkeypatch.setattr(render, "_neighbour_sigma", compute)
    first = render.neighbour_sigma(clouds[:2])
    mixed = render.neighbour_sigma(clouds[[1, 2, 1]])  # one cached cloud, one new, the cached again
    assert computed == [2, 1]
    assert torch.equal(mixed[0], first[1]) and torch.equal(mixed[2], first[1])
    torch.testing.assert_close(mixed[1], direct(clouds[2:3])[0])
    render.neighbour_sigma(clouds[3:4])  # a fourth cloud evicts the least recently used (cloud 0)
    assert len(cache.entries) == 3 and cache.key(clouds[0]) not in cache.entries
    moved = clouds[:1].clone()
    moved[0, 0, 0] += 1e-6  # one coordinate differs: a different cloud, computed afresh
    render.neighbour_sigma(moved)
    assert computed == [2, 1, 1, 1]
    twice = clouds[:1] * 0.9  # a new cloud held twice by one batch is computed once
    both = render.neighbour_sigma(torch.cat([twice, twice]))
    assert computed == [2, 1, 1, 1, 1] and torch.equal(both[0], both[1])


def test_camera_rig():
    rig = render.camera_rig()
    assert rig.viewmats.shape == (12, 4, 4) and rig.Ks.shape == (12, 3, 3)
    assert rig.width == rig.height == 112
    assert rig.view_names == ["rear", "left rear", "left side", "left front", "front", "right front",
                              "right side", "right rear", "bottom", "lower diagonal", "upper diagonal", "top"]
    assert rig.Ks[0, 0, 0].item() == pytest.approx(122.6, abs=0.05)
    assert rig.Ks[0, 0, 0].item() == pytest.approx(56 / math.tan(math.radians(49.1 / 2)), rel=1e-6)
    torch.testing.assert_close(rig.centers.norm(dim=1), torch.full((12,), 1.6))
    for v in range(12):
        r, t = rig.viewmats[v, :3, :3].double(), rig.viewmats[v, :3, 3].double()
        torch.testing.assert_close(r @ r.T, torch.eye(3, dtype=torch.float64), atol=1e-6, rtol=0)
        assert torch.det(r).item() == pytest.approx(1.0, abs=1e-6)
        # The camera centre maps to the camera origin, the world origin lies 1.6 ahead on the optical axis.
        torch.testing.assert_close(r @ rig.centers[v].double() + t, torch.zeros(3, dtype=torch.float64), atol=1e-6, rtol=0)
        torch.testing.assert_close(t, torch.tensor([0, 0, 1.6], dtype=torch.float64), atol=1e-6, rtol=0)
        # Image "down" (camera +y) points down the world's y axis whenever the view allows.
        assert r[1] @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64) <= 1e-6
    named = dict(zip(rig.view_names, rig.centers))
    # y is up and +z is the front: check the names against the axes.
    assert named["top"][1] > 1.59 and named["bottom"][1] < -1.59
    assert named["front"].tolist() == pytest.approx([0, 0, 1.6], abs=1e-6)
    assert named["rear"].tolist() == pytest.approx([0, 0, -1.6], abs=1e-6)
    assert named["right side"].tolist() == pytest.approx([1.6, 0, 0], abs=1e-6)
    assert named["left side"].tolist() == pytest.approx([-1.6, 0, 0], abs=1e-6)
    assert named["upper diagonal"][1] > 0 > named["lower diagonal"][1]


def test_bad_points_raise():
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        render.normalize_points(torch.zeros(10, 3))
    with pytest.raises(ValueError, match="NaN"):
        render.points_to_gaussians(torch.full((1, 5, 3), float("nan")))
    with pytest.raises(ValueError, match="N >= 2"):
        render.points_to_gaussians(torch.zeros(1, 1, 3))


# ---------------------------------------------------------------------------------------------
# Renders (geal_splat.rasterization).


def test_known_cloud_lands_in_the_centre_on_black():
    cloud = sphere_cloud(2048, radius=3.0, center=(5.0, -2.0, 1.0))[None]  # normalisation recentres it
    images = render.render_point_values(cloud, torch.ones(1, 2048, 1))
    assert images.shape == (1, 12, 1, 112, 112)
    assert images.min() >= 0 and images.max() <= 1 + 1e-6
    ys, xs = torch.meshgrid(torch.arange(112) + 0.5, torch.arange(112) + 0.5, indexing="ij")
    for v in range(12):
        img = images[0, v, 0]
        mass = img.sum()
        assert mass > 100
        cy, cx = (img * ys).sum() / mass, (img * xs).sum() / mass
        assert abs(cx - 56) < 1.0 and abs(cy - 56) < 1.0
        # Black background around the object; the object (radius 0.5 at distance 1.6) fills a disc
        # of radius 122.6 * tan(asin(0.5 / 1.6)) = 40 px, widened by the Gaussians' own extent.
        assert img[:5].abs().max() == 0 and img[-5:].abs().max() == 0
        assert img[:, :5].abs().max() == 0 and img[:, -5:].abs().max() == 0
        assert img[56, 56] > 0.95
        covered = (img > 0.5).float().sum()
        assert math.pi * 38 ** 2 < covered < math.pi * 46 ** 2


def test_views_see_the_axes_they_are_named_after():
    pts = sphere_cloud(600)[None]
    # One channel per half-space: +y, +z, +x.
    values = torch.stack([(pts[0, :, 1] > 0), (pts[0, :, 2] > 0), (pts[0, :, 0] > 0)], dim=1).float()[None]
    images = render.render_point_values(pts, values)[0]  # [12, 3, H, W]
    names = render.VIEW_NAMES
    centre = images[:, :, 50:62, 50:62].mean(dim=(2, 3))  # [12, 3]
    assert centre[names.index("top"), 0] > 0.9 and centre[names.index("bottom"), 0] < 0.1
    assert centre[names.index("front"), 1] > 0.9 and centre[names.index("rear"), 1] < 0.1
    assert centre[names.index("right side"), 2] > 0.9 and centre[names.index("left side"), 2] < 0.1
    # Image orientation (no mirroring): in the front view +x is on the right, +y at the top.
    front = images[names.index("front")]
    assert front[2, 40:72, 70:90].mean() > 0.9 and front[2, 40:72, 22:42].mean() < 0.1
    assert front[0, 22:42, 40:72].mean() > 0.9 and front[0, 70:90, 40:72].mean() < 0.1


def test_depth_images_viridis_and_background():
    pts = torch.stack([sphere_cloud(400), sphere_cloud(400, seed=1) * torch.tensor([1.0, 0.3, 0.6])])
    images = render.render_depth_images(pts)
    assert images.shape == (2, 12, 3, 112, 112) and torch.isfinite(images).all()
    mean = torch.tensor(render.IMAGENET_MEAN)[:, None]
    std = torch.tensor(render.IMAGENET_STD)[:, None]
    rgb = images.permute(0, 1, 3, 4, 2).reshape(-1, 3).T * std + mean  # [3, P] back in [0, 1]
    background = (-mean / std)[:, 0]
    corner = images[:, :, :, 0, 0]
    torch.testing.assert_close(corner, background.expand_as(corner))  # black before normalisation
    # Fully covered pixels are viridis colours, and both ends of the per-object depth range occur.
    depth, alpha = render.render_depth(pts)
    full = (alpha > 0.999).reshape(-1)
    table = torch.tensor(matplotlib.colormaps["viridis"].colors, dtype=torch.float32)
    dist = torch.cdist(rgb.T[full], table).min(dim=1).values
    assert dist.max() < 0.02
    for b in range(2):
        # Over the covered pixels (alpha >= 0.5) the un-premultiplied colour spans viridis end to end.
        colors = images[b].permute(0, 2, 3, 1).reshape(-1, 3) * std[:, 0] + mean[:, 0]
        covered_b = (alpha[b] >= render.COVERAGE_THRESHOLD).reshape(-1)
        straight = colors[covered_b] / alpha[b].reshape(-1, 1)[covered_b]
        assert (straight - table[0]).norm(dim=1).min() < 0.01
        assert (straight - table[-1]).norm(dim=1).min() < 0.01
    # Nearer pixels get lower (purple) values: the front view's centre is the nearest point there.
    front = render.VIEW_NAMES.index("front")
    assert depth[0, front, 56, 56] < depth[0, front, 56, 20] or alpha[0, front, 56, 20] < 0.5


def test_batch_in_one_call_equals_separate_renders():
    a, b = sphere_cloud(300), sphere_cloud(300, seed=2) * torch.tensor([1.0, 0.5, 0.8])
    vals = torch.rand(2, 300, 2, generator=torch.Generator().manual_seed(0))
    both = render.render_point_values(torch.stack([a, b]), vals)
    torch.testing.assert_close(both[0], render.render_point_values(a[None], vals[:1])[0], atol=1e-5, rtol=0)
    torch.testing.assert_close(both[1], render.render_point_values(b[None], vals[1:])[0], atol=1e-5, rtol=0)


def test_render_point_values_is_linear_and_differentiable():
    pts = sphere_cloud(300)[None]
    gen = torch.Generator().manual_seed(3)
    v1, v2 = torch.rand(1, 300, 4, generator=gen), torch.rand(1, 300, 4, generator=gen)
    values = v1.clone().requires_grad_(True)
    out = render.render_point_values(pts, values)
    assert out.shape == (1, 12, 4, 112, 112)
    weight = torch.rand(out.shape, generator=gen)
    (out * weight).sum().backward()
    assert values.grad is not None and torch.isfinite(values.grad).all() and values.grad.abs().sum() > 0
    combo = render.render_point_values(pts, 0.3 * v1 + 0.7 * v2)
    torch.testing.assert_close(combo, 0.3 * out.detach() + 0.7 * render.render_point_values(pts, v2), atol=1e-5, rtol=0)
    # The gradient of a linear map is its transpose: <grad, v2> = <render(v2), weight>.
    lhs = (values.grad * v2).sum()
    rhs = (render.render_point_values(pts, v2) * weight).sum()
    assert lhs.item() == pytest.approx(rhs.item(), rel=1e-4)


def test_map_to_points_inverts_render_on_visible_points():
    pts = sphere_cloud(2048)[None]  # PIAD's point count: splats of about 1.5 px
    smooth = (render.normalize_points(pts) + 0.5)  # [1, N, 3] in [0, 1], smooth over the surface
    images = render.render_point_values(pts, smooth)
    mapped, weight = render.map_to_points(pts, images, return_weights=True)
    assert mapped.shape == (1, 2048, 3) and weight.shape == (1, 2048)
    visible = weight[0] > 0
    assert visible.float().mean() > 0.95  # a sphere shows nearly every point in some view
    # Not exact: a pixel blends its neighbours' values and is dimmed where coverage < 1 (black
    # background), which biases the mapped values slightly low.
    error = (mapped[0, visible] - smooth[0, visible]).abs()
    assert error.mean() < 0.025 and error.max() < 0.15
    # Gradients reach the images.
    imgs = images.detach().requires_grad_(True)
    render.map_to_points(pts, imgs)[0, :, 0].sum().backward()
    assert imgs.grad.abs().sum() > 0


def test_map_to_points_gives_zero_to_unseen_points():
    shell = sphere_cloud(2048)
    # A tight clump inside the closed shell (small splats, since their neighbours are each other):
    # it is never a pixel's strongest contributor, so with topk=1 no pixel maps to it.
    hidden = torch.tensor([[0.0, 0.0, 0.0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    pts = torch.cat([shell, hidden])[None]
    images = torch.ones(1, 12, 1, 112, 112)
    mapped, weight = render.map_to_points(pts, images, topk=1, return_weights=True)
    assert (weight[0, -4:] == 0).all() and (mapped[0, -4:, 0] == 0).all()
    seen = weight[0] > 0
    torch.testing.assert_close(mapped[0, seen, 0], torch.ones(int(seen.sum())))


def test_bad_values_and_images_raise():
    pts = sphere_cloud(50)[None]
    with pytest.raises(ValueError, match="values must be a Tensor"):
        render.render_point_values(pts, torch.zeros(1, 49, 1))
    with pytest.raises(ValueError, match="images must be a Tensor"):
        render.map_to_points(pts, torch.zeros(1, 12, 1, 64, 64))


def test_precomputed_gaussians_give_the_same_renders():
    pts = sphere_cloud(300)[None]
    g = render.points_to_gaussians(pts)
    vals = torch.rand(1, 300, 1, generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(render.render_point_values(pts, vals, gaussians=g), render.render_point_values(pts, vals))
    torch.testing.assert_close(render.render_depth_images(pts, gaussians=g), render.render_depth_images(pts))
    with pytest.raises(ValueError, match="gaussians were made for"):
        render.render_point_values(sphere_cloud(200)[None], torch.zeros(1, 200, 1), gaussians=g)
