"""geal.models.geometry_cache: PointNet++'s per-cloud sampling and grouping, memoised."""
import pytest
import torch

from geal.models import GEAL, GEALConfig
from geal.models.geometry_cache import GeometryCache
from geal.models.pointnet2 import CloudGeometry, PointNet2MSG

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _leaves(g: CloudGeometry) -> list:
    out = []
    g.map(lambda t: out.append(t) or t)
    return out


def _clouds(count: int, seed: int = 0, n: int = 256) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(count, n, 3, generator=g) * 2 - 1


def test_a_hit_is_the_computed_geometry_bit_for_bit():
    net = PointNet2MSG(GEALConfig.small(256))
    cache = GeometryCache()
    clouds = _clouds(3)
    first = cache.get(clouds, net.geometry)
    again = cache.get(clouds[[2, 0]], net.geometry)  # hits, in another order and batch
    assert (cache.misses, cache.hits, len(cache)) == (3, 2, 3)
    alone = [net.geometry(clouds[i:i + 1]) for i in (2, 0)]
    for got, want in zip(_leaves(again), _leaves(CloudGeometry.cat(alone))):
        assert got.dtype == want.dtype and torch.equal(got, want)
    for got, want in zip(_leaves(first), _leaves(net.geometry(clouds))):  # the batched computation
        assert got.dtype == want.dtype and torch.equal(got, want)


def test_pointnet_with_a_cached_geometry_equals_pointnet_without():
    torch.manual_seed(0)
    net = PointNet2MSG(GEALConfig.small(256)).eval()
    clouds = _clouds(2, seed=1)
    want = net(clouds)
    got = net(clouds, GeometryCache().get(clouds, net.geometry))
    assert torch.equal(got["point_features"], want["point_features"])
    with pytest.raises(ValueError, match="geometry is of clouds"):
        net(clouds[:1], got["geometry"])


def test_the_model_reuses_geometry_across_steps_with_the_same_scores():
    torch.manual_seed(0)
    model = GEAL(GEALConfig.small(256, use_2d=False, use_cam=False)).eval()
    clouds = _clouds(2, seed=2).repeat(2, 1, 1)  # 4 samples, 2 distinct clouds
    questions = ["Where would you grasp this mug?", "Where would you pour from this mug?"] * 2
    with torch.no_grad():
        first = model(clouds, questions, ["mug"] * 4)["score3d"]
        assert (model.geometry_cache.misses, model.geometry_cache.hits) == (2, 0)
        second = model(clouds, questions, ["mug"] * 4)["score3d"]
    assert model.geometry_cache.hits == 2
    assert torch.equal(first, second)


def test_oldest_clouds_are_dropped_beyond_max_clouds():
    net = PointNet2MSG(GEALConfig.small(256))
    cache = GeometryCache(max_clouds=2)
    clouds = _clouds(3, seed=3)
    cache.get(clouds, net.geometry)
    assert len(cache) == 2
    cache.get(clouds[:1], net.geometry)  # the first cloud was dropped: computed again
    assert (cache.misses, cache.hits) == (4, 0)
    cache.get(clouds[2:], net.geometry)
    assert cache.hits == 1
    with pytest.raises(ValueError, match="max_clouds must be >= 1"):
        GeometryCache(0)
