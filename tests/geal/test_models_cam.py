"""CAM: 3D features splatted with geal.render vs up-sampled 2D features, covered pixels only."""
import pytest
import torch

from geal.models.cam import CAM, ImageUpsampler, PointProjection


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cloud(B=2, N=150, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(B, N, 3, generator=g)
    return p / p.norm(dim=-1, keepdim=True).amax(1, keepdim=True)


def test_projections_shapes_and_non_collapsing_norm():
    proj = PointProjection(32, (16, 8)).train()
    out = proj(torch.randn(2, 100, 32))
    assert out.shape == (2, 100, 8)
    # non-affine BatchNorm at the end: unit variance per channel, cannot shrink to a constant
    assert torch.allclose(out.transpose(0, 2).reshape(8, -1).std(1), torch.ones(8), atol=0.05)
    up = ImageUpsampler(32, (16, 8, 8), image_size=112)
    assert up(torch.randn(3, 32, 14, 14)).shape == (3, 8, 112, 112)
    assert up(torch.randn(3, 32, 8, 8)).shape == (3, 8, 112, 112)  # DINOv2 grid: resized


def test_cam_loss_gradients_on_both_sides():
    torch.manual_seed(0)
    cam = CAM(point_dim=32, image_dim=24, dims=(16, 8), up_channels=(16, 8, 8), image_size=112)
    pts = _cloud()
    feats = torch.randn(2, 150, 32, requires_grad=True)
    grid = torch.randn(24, 24, 14, 14, requires_grad=True)
    loss = cam(pts, feats, grid)
    assert loss.dim() == 0 and torch.isfinite(loss) and loss.item() > 0
    loss.backward()
    assert feats.grad is not None and float(feats.grad.abs().sum()) > 0
    assert grid.grad is not None and float(grid.grad.abs().sum()) > 0
    assert all(p.grad is not None for p in cam.parameters() if p.requires_grad)


def test_cam_ignores_background_pixels():
    torch.manual_seed(0)
    cam = CAM(point_dim=8, image_dim=8, dims=(8, 4), up_channels=(4, 4, 4), image_size=112).eval()
    pts = _cloud()
    feats = torch.randn(2, 150, 8)
    grid = torch.randn(24, 8, 14, 14)
    base = cam(pts, feats, grid)
    from geal.render import render_point_values
    coverage = render_point_values(pts, torch.ones(2, 150, 1))[:, :, 0]  # [B, 12, H, W]
    background = coverage <= 0.5
    assert background.any() and (~background).any()
    # changing what the up-sampler produces only on background pixels leaves the loss unchanged
    orig = cam.upsampler.forward

    def shifted(g):
        out = orig(g)
        return out + 50.0 * background.reshape(24, 1, 112, 112).to(out.dtype)
    cam.upsampler.forward = shifted
    assert torch.allclose(cam(pts, feats, grid), base, rtol=1e-5)


def test_cam_loss_is_the_mean_over_covered_pixels_of_the_normalised_splat():
    torch.manual_seed(0)
    cam = CAM(point_dim=8, image_dim=8, dims=(8, 4), up_channels=(4, 4, 4), image_size=112).eval()
    pts, feats, grid = _cloud(), torch.randn(2, 150, 8), torch.randn(24, 8, 14, 14)
    from geal.render import render_point_values
    projected = cam.point_projection(feats)
    rendered = render_point_values(pts, torch.cat([projected, torch.ones(2, 150, 1)], -1))  # [B, 12, C+1, H, W]
    coverage = rendered[:, :, -1:]
    covered = (coverage > 0.5).expand(-1, -1, 4, -1, -1)
    splat = rendered[:, :, :-1] / coverage.clamp_min(0.5)
    target = cam.upsampler(grid).reshape(2, 12, 4, 112, 112)
    want = ((splat - target) ** 2)[covered].mean()
    assert torch.allclose(cam(pts, feats, grid), want, rtol=1e-5)



def test_point_projection_is_its_conv1d_stack_values_and_gradients():
    torch.manual_seed(0)
    proj = PointProjection(12, (10, 6)).double().train()
    x = torch.randn(3, 40, 12, dtype=torch.double, requires_grad=True)
    want = proj.net(x.transpose(1, 2)).transpose(1, 2)  # the 1x1 convolutions over [B, C, N]
    got = proj(x)
    assert torch.allclose(got, want, atol=1e-12)
    cotangent = torch.randn(want.shape, dtype=torch.double)
    params = [p for p in proj.parameters()]
    for a, b in zip(torch.autograd.grad(got, [x] + params, cotangent), torch.autograd.grad(want, [x] + params, cotangent)):
        assert torch.allclose(a, b, atol=1e-10)
