"""PointNet++ MSG: SPEC §4 configuration, shapes, gradients, and the first-layer-before-grouping identity."""
import pytest
import torch

from geal.models.config import GEALConfig
from geal.models.point_ops import ball_query, gather_points, three_nn_interpolate
from geal.models.pointnet2 import FeaturePropagation, PointNet2MSG, SetAbstractionMSG


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_default_configuration_is_spec():
    c = GEALConfig()
    assert (c.sa1_npoint, c.sa1_radii, c.sa1_nsample) == (512, (0.1, 0.2, 0.4), (32, 64, 128))
    assert c.sa1_mlps == ((32, 32, 64), (64, 64, 128), (64, 96, 128))
    assert (c.sa2_npoint, c.sa2_radii, c.sa2_nsample) == (128, (0.4, 0.8), (64, 128))
    assert c.sa2_mlps == ((128, 128, 256), (128, 196, 256))
    assert (c.sa3_npoint, c.sa3_radii, c.sa3_nsample) == (64, (0.2, 0.4), (16, 32))
    net = PointNet2MSG(c)
    assert net.level_dims == (320, 512, 512) and net.out_dim == 512


def test_shapes_and_gradients_default_dims():
    torch.manual_seed(0)
    net = PointNet2MSG(GEALConfig())
    pts = (torch.rand(1, 520, 3) * 2 - 1).requires_grad_(True)
    out = net(pts)
    assert out["point_features"].shape == (1, 520, 512)
    assert [tuple(f.shape) for _, f in out["levels"]] == [(1, 512, 320), (1, 128, 512), (1, 64, 512)]
    out["point_features"].square().mean().backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0


def test_first_layer_trick_equals_grouping_first():
    torch.manual_seed(0)
    sa = SetAbstractionMSG(8, (0.5,), (6,), 4, ((5, 7),)).eval()
    xyz, feats = torch.rand(2, 30, 3), torch.randn(2, 30, 4)
    new_xyz, out = sa(xyz, feats)
    idx = ball_query(xyz, new_xyz, 0.5, 6)
    grouped = torch.cat([gather_points(xyz, idx) - new_xyz.unsqueeze(2), gather_points(feats, idx)], -1)
    expect = sa.mlps[0](grouped).amax(dim=2)
    assert torch.allclose(out, expect, atol=1e-5)


def test_feature_propagation_projects_before_interpolating_as_if_after():
    # FP's first layer runs at the coarse points, then interpolates: the same as interpolating the
    # coarse features, concatenating the skip features and applying the MLP (values and gradients).
    torch.manual_seed(0)
    fp = FeaturePropagation(6 + 4, (12, 8)).train()
    g = torch.Generator().manual_seed(1)
    fine, coarse = torch.rand(2, 40, 3, generator=g), torch.rand(2, 9, 3, generator=g)
    skip = torch.randn(2, 40, 4, generator=g, requires_grad=True)
    coarse_feats = torch.randn(2, 9, 6, generator=g, requires_grad=True)
    got = fp(fine, coarse, skip, coarse_feats)
    want = fp.mlp(torch.cat([three_nn_interpolate(fine, coarse, coarse_feats), skip], dim=-1))
    assert torch.allclose(got, want, atol=1e-5)
    cotangent = torch.randn(want.shape, generator=g)
    inputs = [skip, coarse_feats] + list(fp.parameters())
    for a, w in zip(torch.autograd.grad(got, inputs, cotangent), torch.autograd.grad(want, inputs, cotangent)):
        assert torch.allclose(a, w, atol=1e-5)
    no_skip = FeaturePropagation(6, (5,)).eval()
    assert torch.allclose(no_skip(fine, coarse, None, coarse_feats),
                          no_skip.mlp(three_nn_interpolate(fine, coarse, coarse_feats)), atol=1e-5)


def test_too_few_points_is_a_clear_error():
    net = PointNet2MSG(GEALConfig.small(128))
    try:
        net(torch.rand(1, 8, 3))
    except ValueError as exc:
        assert "sa1_npoint" in str(exc)
    else:
        raise AssertionError("expected ValueError")
