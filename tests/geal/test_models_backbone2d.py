"""2D backbones: MobileNetV2 with the wheel's ImageNet weights (strict), DINOv2 code path."""
import pytest
import torch

from geal.models.backbone2d import Backbone2D, MobileNetV2, load_mobilenet_v2, mobilenet_v2_weights_path


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_wheel_weights_load_strictly_and_match_every_key():
    state = torch.load(mobilenet_v2_weights_path(), map_location="cpu", weights_only=True)
    model = MobileNetV2()
    assert set(model.state_dict()) == set(state)
    model.load_state_dict(state, strict=True)
    assert torch.equal(model.features[18][1].running_mean, state["features.18.1.running_mean"])


def test_classifies_deterministically_with_imagenet_weights():
    model = load_mobilenet_v2().eval()
    g = torch.Generator().manual_seed(0)
    # a smooth synthetic image (ImageNet-normalised range), not noise
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, 112), torch.linspace(-1, 1, 112), indexing="ij")
    img = torch.stack([xx, yy, xx * yy]).unsqueeze(0) * 1.5
    with torch.no_grad():
        a, b = model(img), model(img.clone())
        noise = model(torch.randn(1, 3, 112, 112, generator=g))
    assert a.shape == (1, 1000) and torch.isfinite(a).all()
    assert torch.equal(a, b)
    assert int(a.argmax()) != int(noise.argmax()) or not torch.allclose(a, noise)
    # trained weights give a confident, peaked distribution; random init would not
    assert float(a.softmax(-1).max()) > 5.0 / 1000
    assert float(model.classifier[1].weight.detach().std()) > 0.01


def test_levels_are_the_last_three_resolutions_and_frozen():
    bb = Backbone2D("mobilenet_v2")
    bb.train()  # must stay in eval mode
    assert not bb.training and not any(p.requires_grad for p in bb.parameters())
    levels = bb(torch.randn(2, 3, 112, 112))
    assert [tuple(l.shape) for l in levels] == [(2, 32, 14, 14), (2, 96, 7, 7), (2, 1280, 4, 4)]
    assert bb.identity.startswith("mobilenet_v2:") and len(bb.identity) > 40


def test_dinov2_from_a_local_folder(tmp_path):
    from transformers import Dinov2Config, Dinov2Model
    cfg = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                       patch_size=14, image_size=112)
    Dinov2Model(cfg).save_pretrained(tmp_path / "dino")
    bb = Backbone2D(f"dinov2:{tmp_path / 'dino'}")
    levels = bb(torch.randn(2, 3, 112, 112))
    assert bb.level_channels == (32, 32, 32)
    assert [tuple(l.shape) for l in levels] == [(2, 32, 8, 8)] * 3
    assert not torch.allclose(levels[0], levels[2])  # different blocks


def test_dinov2_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="DINOv2 weights not found"):
        Backbone2D(f"dinov2:{tmp_path / 'nope'}")
    with pytest.raises(ValueError, match="backbone must be"):
        Backbone2D("resnet")
