"""geal.feature_cache: per-cloud entries on disk, served back bit-exactly, computed once."""
import os

import pytest
import torch

from geal.feature_cache import FeatureCache, dataset_identity


class CountingBackbone:
    """A real (tiny) conv net standing in for the frozen 2D backbone; counts the clouds it sees."""

    def __init__(self):
        torch.manual_seed(0)
        self.conv = torch.nn.Conv1d(3, 4, 1)
        self.calls = 0
        self.clouds = 0

    def __call__(self, points):  # [B, N, 3] -> ([B*2, 4, N], {"pooled": [B, 4]})
        self.calls += 1
        self.clouds += points.shape[0]
        feats = self.conv(points.transpose(1, 2))
        return [torch.cat([feats, 2 * feats], dim=0).reshape(points.shape[0] * 2, 4, -1)], {"pooled": feats.mean(-1)}


def test_second_pass_is_served_from_disk_exactly(tmp_path):
    points = torch.rand(3, 10, 3)
    backbone = CountingBackbone()
    cache = FeatureCache(str(tmp_path), "mobilenet-v1", "data0")
    first = cache.get(points, backbone)
    assert backbone.clouds == 3 and cache.misses == 3
    assert len(os.listdir(cache.folder)) == 3

    # A new cache object (a later epoch / run) reads the entries from disk; the backbone is not called.
    again = FeatureCache(str(tmp_path), "mobilenet-v1", "data0", memory_bytes=0)
    second = again.get(points[[2, 0]], backbone)
    assert backbone.calls == 1 and again.hits == 2 and again.misses == 0
    assert torch.equal(second[1]["pooled"], first[1]["pooled"][[2, 0]])
    assert second[0][0].shape == (4, 4, 10)


def test_only_missing_clouds_are_computed_and_keys_separate_configurations(tmp_path):
    backbone = CountingBackbone()
    cache = FeatureCache(str(tmp_path), "key-a", "data0")
    points = torch.rand(4, 10, 3)
    cache.get(points[:2], backbone)
    cache.get(points, backbone)
    assert backbone.clouds == 4  # 2, then only the 2 new ones
    other = FeatureCache(str(tmp_path), "key-b", "data0")
    other.get(points[:1], backbone)
    assert backbone.clouds == 5  # another backbone/rendering key never reuses key-a's entries


def test_values_enter_the_key(tmp_path):
    cache = FeatureCache(str(tmp_path), "target", "data0")
    points = torch.rand(2, 10, 3)
    render = lambda p, v: p * v[..., None]  # noqa: E731 — depends on both inputs
    a = cache.get(points, render, values=torch.ones(2, 10))
    b = cache.get(points, render, values=torch.zeros(2, 10))
    assert cache.misses == 4 and torch.equal(a, points) and torch.equal(b, torch.zeros_like(points))


def test_corrupt_entry_is_recomputed_and_bad_points_rejected(tmp_path):
    backbone = CountingBackbone()
    cache = FeatureCache(str(tmp_path), "k", "d", memory_bytes=0)
    points = torch.rand(1, 10, 3)
    cache.get(points, backbone)
    (entry,) = os.listdir(cache.folder)
    with open(os.path.join(cache.folder, entry), "wb") as handle:
        handle.write(b"truncated")
    cache.get(points, backbone)
    assert backbone.clouds == 2
    with pytest.raises(ValueError, match=r"points: expected a Tensor \[B, N, 3\]"):
        cache.get(torch.rand(10, 3), backbone)


def test_dataset_identity_changes_with_the_files(tmp_path):
    (tmp_path / "anno_train.pkl").write_bytes(b"x")
    first = dataset_identity(str(tmp_path), "train", "seen")
    assert first == dataset_identity(str(tmp_path), "train", "seen")
    assert first != dataset_identity(str(tmp_path), "train", "unseen")
    (tmp_path / "anno_train.pkl").write_bytes(b"xy")
    assert first != dataset_identity(str(tmp_path), "train", "seen")


def test_a_cloud_repeated_in_a_batch_is_computed_once(tmp_path):
    backbone = CountingBackbone()
    cache = FeatureCache(str(tmp_path), "k", "d")
    cloud = torch.rand(10, 3)
    features = cache.get(torch.stack([cloud, cloud, cloud]), backbone)
    assert backbone.clouds == 1 and cache.misses == 1 and cache.hits == 2
    assert torch.equal(features[1]["pooled"][0], features[1]["pooled"][2])
