"""The GEAL model: config round trip, both branches, CAM, stages, caching contract, training steps."""
import pytest
import torch

from geal.models import GEAL, GEALConfig, losses
from geal.models.geal import PROMPT_2D

pytestmark = pytest.mark.usefixtures("one_torch_thread")


N = 128


def tiny_config(**overrides):
    base = dict(feature_dim=32, attention_heads=4, decoder_heads=4, ffn_dim=64, decoder_ffn_dim=64,
                mixer_token_hidden=8, mixer_channel_hidden=32, fp3_mlp=(64, 64), fp2_mlp=(64, 64),
                fp1_mlp=(64, 64), cam_dims=(16, 8), cam_up_channels=(8, 8, 8), dropout=0.0, grid2d=7)
    base.update(overrides)
    return GEALConfig.small(N, **base)


def cloud(B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(B, N, 3, generator=g)
    return p / p.norm(dim=-1, keepdim=True).amax(1, keepdim=True)


QUESTIONS = ["Where would you grasp this mug?", "Which part can support a person sitting?"]
CLASSES = ["mug", "chair"]


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return GEAL(tiny_config())


def test_config_round_trip_and_validation():
    c = tiny_config()
    d = c.to_dict()
    assert isinstance(d["sa1_mlps"], list) and GEALConfig.from_dict(d) == c
    with pytest.raises(ValueError, match="unknown GEALConfig keys"):
        GEALConfig.from_dict({"sa1_npoints": 3})
    with pytest.raises(ValueError, match="use_cam"):
        GEALConfig(use_2d=False, use_cam=True)
    with pytest.raises(ValueError, match="sa1_npoint"):
        GEALConfig(num_points=100)
    default = GEALConfig()
    assert (default.num_points, default.feature_dim, default.text_max_tokens, default.image_size) == (2048, 512, 40, 112)
    assert (default.text_encoder, default.backbone, default.use_2d, default.use_cam, default.use_gafm) == \
        ("minilm", "mobilenet_v2", True, True, True)


def test_all_branches_shapes_ranges_and_uniform_gafm(model):
    model.eval()
    pts = cloud()
    with torch.no_grad():
        out = model(pts, QUESTIONS, CLASSES, branches=("2d", "3d"))
    assert out["score3d"].shape == (2, N) and out["score2d"].shape == (2, 12, 112, 112)
    for key in ("score3d", "score2d"):
        assert ((out[key] >= 0) & (out[key] <= 1)).all()
    assert out["cam_loss"].dim() == 0 and torch.isfinite(out["cam_loss"])
    assert torch.allclose(out["gafm3d"], torch.full((2, 3), 1 / 3))
    assert torch.allclose(out["gafm2d"], torch.full((24, 3), 1 / 3))
    only3d = model(pts, QUESTIONS, CLASSES)
    assert set(only3d) == {"score3d", "gafm3d"}
    assert torch.allclose(only3d["score3d"], out["score3d"], atol=1e-6)
    # the question matters
    other = model(pts, ["Where can this be opened?"] * 2, CLASSES)["score3d"]
    assert not torch.allclose(other, out["score3d"])


def test_cached_backbone_features_give_the_same_output(model):
    model.eval()
    pts = cloud(seed=1)
    feats = model.backbone_features(pts)
    assert [tuple(f.shape) for f in feats] == [(24, 32, 14, 14), (24, 96, 7, 7), (24, 1280, 4, 4)]
    with torch.no_grad():
        a = model(pts, QUESTIONS, CLASSES, branches=("2d",))["score2d"]
        b = model(pts, QUESTIONS, CLASSES, branches=("2d",), backbone_features=feats)["score2d"]
    assert torch.allclose(a, b, atol=1e-6)
    key = model.cache_key()
    assert isinstance(key, str) and len(key) >= 16 and key == GEAL(tiny_config(feature_dim=64)).cache_key()
    with pytest.raises(ValueError, match="backbone_features"):
        model(pts, QUESTIONS, CLASSES, branches=("2d",), backbone_features=feats[:2])


def test_prompts_follow_spec(model):
    from geal.render import camera_rig
    prompts = model.view_prompts(["Q?"], ["mug"])
    views = camera_rig().view_names
    assert len(prompts) == 12
    assert prompts[0] == PROMPT_2D.format(object="mug", view=views[0], question="Q?")
    assert prompts[4] == "This is a depth map of a mug viewed from the front. Q?"


def _trainable_names(model):
    return {n for n, p in model.named_parameters() if p.requires_grad}


def test_set_stage_freezes_what_it_should(model):
    params1 = model.set_stage(1)
    names = _trainable_names(model)
    assert {id(p) for p in params1} == {id(p) for p in model.parameters() if p.requires_grad}
    assert any(n.startswith("decoder2d.") for n in names) and any(n.startswith("align2d.") for n in names)
    assert not any(n.startswith(("pointnet.", "decoder3d.", "align3d.", "cam.", "backbone.")) for n in names)
    assert not any(n.startswith("text_encoder.") for n in names)  # text_finetune=False
    model.train()
    assert model.decoder2d.training and not model.backbone.training and not model.pointnet.training

    model.set_stage(2)
    names = _trainable_names(model)
    assert any(n.startswith("pointnet.") for n in names) and any(n.startswith("cam.upsampler.") for n in names)
    assert any(n.startswith("cam.point_projection.") for n in names)
    assert not any(n.startswith(("decoder2d.", "align2d.", "level_proj2d.", "gafm2d.", "backbone.")) for n in names)
    model.train()
    assert model.pointnet.training and model.cam.training
    assert not model.decoder2d.training and not model.gafm2d.training and not model.backbone.training
    with pytest.raises(ValueError, match="stage"):
        model.set_stage(3)


def test_stage_gradients_reach_the_trained_modules(model):
    pts = cloud()
    model.set_stage(2)
    model.train()
    model.zero_grad(set_to_none=True)
    out = model(pts, QUESTIONS, CLASSES, branches=("3d", "cam"))
    assert "score2d" not in out
    (losses.affordance_loss(out["score3d"], torch.rand(2, N)) + 0.1 * out["cam_loss"]).backward()
    for name in ("pointnet", "decoder3d", "align3d", "gafm3d", "text_proj3d", "cam"):
        grads = [p.grad for p in getattr(model, name).parameters() if p.requires_grad]
        assert grads and all(g is not None for g in grads), name
    assert all(p.grad is None for p in model.decoder2d.parameters())
    assert float(model.cam.upsampler.net[0].weight.grad.abs().sum()) > 0

    model.set_stage(1)
    model.train()
    model.zero_grad(set_to_none=True)
    out = model(pts, QUESTIONS, CLASSES, branches=("2d",))
    losses.affordance_loss(out["score2d"], torch.rand_like(out["score2d"])).backward()
    for name in ("decoder2d", "align2d", "level_proj2d", "text_proj2d"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None for g in grads), name
    assert all(p.grad is None for p in model.backbone.parameters())


def test_checkpoint_holds_the_cam_upsampler(model):
    keys = model.state_dict().keys()
    assert any(k.startswith("cam.upsampler.") for k in keys)
    assert any(k.startswith("cam.point_projection.") for k in keys)
    clone = GEAL(tiny_config())
    clone.load_state_dict(model.state_dict(), strict=True)


def test_a_few_steps_reduce_the_loss():
    torch.manual_seed(0)
    m = GEAL(tiny_config(use_2d=False, use_cam=False))
    params = m.set_stage(2)
    m.train()
    opt = torch.optim.Adam(params, lr=3e-3)
    pts = cloud()
    target = (pts[..., 1] > 0).float()  # upper half affords
    history = []
    for _ in range(15):
        opt.zero_grad()
        loss = losses.affordance_loss(m(pts, QUESTIONS, CLASSES)["score3d"], target)
        loss.backward()
        opt.step()
        history.append(loss.item())
    # training-mode losses (BatchNorm running statistics need far more steps than this to settle)
    assert min(history[-3:]) < 0.7 * history[0], history


def test_sentence_conditioning_starts_neutral_and_learns_to_split_questions():
    """The FiLM and the sentence kernel start at zero (the model starts as the token-only one), and a
    few steps on one cloud with two questions and two opposite targets teach the model to give the
    two questions different maps (the token-only model, trained the same way, as a reference)."""
    from geal.models.decoder import DynamicKernelDecoder

    pts = cloud(B=1).expand(2, -1, -1).contiguous()
    questions = ["Where would you grasp this mug?", "Where can this mug hold things?"]
    target = torch.stack([(pts[0, :, 1] > 0.3).float(), (pts[0, :, 1] < -0.3).float()])
    gaps = {}
    for conditioned in (True, False):
        torch.manual_seed(0)
        m = GEAL(tiny_config(use_2d=False, use_cam=False, sentence_conditioning=conditioned))
        assert (m.sentence3d is not None) == conditioned and (m.film3d is not None) == conditioned
        if conditioned:
            assert float(m.decoder3d.sentence_kernel.weight.abs().sum()) == 0.0
            assert float(m.film3d.to_scale_shift.weight.abs().sum()) == 0.0
        opt = torch.optim.Adam(m.set_stage(2), lr=1e-3)
        m.train()
        for _ in range(25):
            opt.zero_grad()
            losses.affordance_loss(m(pts, questions, ["mug", "mug"])["score3d"], target).backward()
            if conditioned:  # the sentence path is trained in stage 2
                for module in (m.sentence3d, m.film3d, m.decoder3d.sentence_kernel):
                    assert all(p.grad is not None for p in module.parameters())
            opt.step()
        m.eval()
        with torch.no_grad():
            score = m(pts, questions, ["mug", "mug"])["score3d"]
        gaps[conditioned] = float((score[0] - score[1]).abs().mean())
    assert gaps[True] > 0.5, gaps
    decoder = DynamicKernelDecoder(32, 4, 64, 1, 0.0, sentence_kernel=True)
    with pytest.raises(ValueError, match="sentence"):
        decoder(torch.randn(1, 3, 32), torch.ones(1, 3, dtype=torch.bool), torch.randn(1, 5, 32))


def test_a_cloud_asked_several_questions_is_encoded_once_with_the_same_scores():
    torch.manual_seed(0)
    m = GEAL(tiny_config(use_2d=False, use_cam=False)).eval()
    pts = cloud(B=2)
    batch = torch.stack([pts[0], pts[1], pts[0]])  # cloud 0 asked two questions
    questions = [QUESTIONS[0], QUESTIONS[1], QUESTIONS[1]]
    calls = []
    hook = m.pointnet.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    with torch.no_grad():
        together = m(batch, questions, ["mug"] * 3)["score3d"]
        apart = torch.cat([m(batch[i:i + 1], questions[i:i + 1], ["mug"])["score3d"] for i in range(3)])
    hook.remove()
    assert calls[0] == 2  # two distinct clouds in the batch of three
    assert torch.allclose(together, apart, atol=1e-5)


def test_the_3d_branch_equals_its_textbook_form():
    """score3d against the branch written out plainly: every level interpolated to every point,
    GAFM over the interpolated levels, torch's own TransformerDecoderLayer (geal computes the same
    with one fused lookup and a memory-side attention)."""
    from torch import nn

    from geal.models.point_ops import three_nn_interpolate

    torch.manual_seed(0)
    m = GEAL(tiny_config(use_2d=False, use_cam=False)).eval()
    pts = cloud(B=3)
    pts[2] = pts[0]  # a grouped batch: cloud 0 asked twice
    questions = [QUESTIONS[0], QUESTIONS[1], QUESTIONS[1]]
    with torch.no_grad():
        got = m(pts, questions, ["mug"] * 3)["score3d"]
        hidden, mask = m.text_encoder.encode_hidden(questions)
        text = m.text_proj3d(hidden, mask)
        pn = m.pointnet(pts)
        levels = [three_nn_interpolate(pts, xyz, align(text, mask, proj(feat)))
                  for (xyz, feat), proj, align in zip(pn["levels"], m.level_proj3d, m.align3d)]
        fused, _ = m.gafm3d(levels)
        enhanced = m.norm3d(m.point_proj3d(pn["point_features"]) + fused)
        layer = nn.TransformerDecoderLayer(32, 4, 64, 0.0, batch_first=True).eval()
        layer.load_state_dict(m.decoder3d.decoder.layers[0].state_dict())
        kernels = layer(text, enhanced, tgt_key_padding_mask=~mask)
        valid = mask[..., None].float()
        kernel = (kernels * valid).sum(1) / valid.sum(1)
        want = torch.sigmoid(torch.einsum("bd,bnd->bn", kernel, enhanced) * m.decoder3d.scale)
    assert torch.allclose(got, want, atol=1e-6)


def test_cam_runs_once_per_distinct_cloud_with_the_same_loss_in_eval():
    torch.manual_seed(0)
    m = GEAL(tiny_config()).eval()
    pts = cloud(B=2)
    batch = torch.stack([pts[0], pts[1], pts[0], pts[0]])
    questions = [QUESTIONS[0], QUESTIONS[1], QUESTIONS[1], QUESTIONS[0]]
    seen = []
    hook = m.cam.register_forward_hook(lambda module, args, out: seen.append(args[0].shape[0]))
    with torch.no_grad():
        out = m(batch, questions, ["mug"] * 4, branches=("3d", "cam"))
        # CAM reads no question: on the two distinct clouds, each once, it is the same loss
        distinct = m(pts, questions[:2], ["mug"] * 2, branches=("3d", "cam"))
    hook.remove()
    assert seen == [2, 2]
    assert torch.allclose(out["cam_loss"], distinct["cam_loss"], rtol=1e-5)


def test_no_backward_of_a_grouped_batch_accumulates_through_an_index_put():
    """Stage 2's loss on a grouped batch (clouds asked several questions) holds no advanced-indexing
    gather with a repeated index. Its backward is an accumulating index_put, which ATen runs on CPU
    with atomic adds from every thread: the gradient's bits then follow the scheduler and two equal
    training runs drift apart (benchmarks/results/training_repeatability.md). Boolean masks and
    repeat-free indices write each element once and are allowed."""
    torch.manual_seed(0)
    m = GEAL(tiny_config())
    m.set_stage(2)
    m.train()
    pts = cloud(B=2)
    batch = torch.stack([pts[0], pts[0], pts[1], pts[1], pts[1], pts[0]])  # cloud 1 across the middle
    questions = [QUESTIONS[0], QUESTIONS[1]] * 3
    out = m(batch, questions, ["mug"] * 6, branches=("3d", "cam"))
    loss = out["score3d"].mean() + out["cam_loss"]
    nodes, stack, seen = [], [loss.grad_fn], set()
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        nodes.append(node)
        stack.extend(next_node for next_node, _ in node.next_functions)
    gathers = [n for n in nodes if type(n).__name__ == "IndexBackward0"]
    for node in gathers:
        indices = [i for i in node._saved_indices if i is not None]
        if all(i.dtype == torch.bool for i in indices):
            continue
        flat = torch.stack(torch.broadcast_tensors(*indices)).reshape(len(indices), -1)
        assert torch.unique(flat, dim=1).shape[1] == flat.shape[1], \
            f"{node.name()} gathers with a repeated index: its backward adds in scheduler order"
    assert any(type(n).__name__ == "IndexSelectBackward0" for n in nodes)  # the gather back to samples


def test_ablations_build_what_they_say():
    m = GEAL(tiny_config(use_2d=False, use_cam=False, use_gafm=False))
    assert m.backbone is None and m.cam is None and m.gafm3d is None
    out = m(cloud(), QUESTIONS, CLASSES)
    assert set(out) == {"score3d"}
    with pytest.raises(ValueError, match="use_2d"):
        m(cloud(), QUESTIONS, CLASSES, branches=("2d",))
    with pytest.raises(ValueError, match="use_2d"):
        m.set_stage(1)


def test_bad_inputs_are_clear_errors(model):
    pts = cloud()
    bad = pts.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        model(bad, QUESTIONS, CLASSES)
    with pytest.raises(ValueError, match="questions"):
        model(pts, QUESTIONS[:1], CLASSES)
    with pytest.raises(ValueError, match="empty"):
        model(pts, ["", "x"], CLASSES)
    with pytest.raises(ValueError, match="branches"):
        model(pts, QUESTIONS, CLASSES, branches=("4d",))
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        model(pts[..., :2], QUESTIONS, CLASSES)
    with pytest.raises(ValueError, match="sa1_npoint"):
        model(pts[:, :8], QUESTIONS, CLASSES)
