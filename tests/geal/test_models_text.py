"""Text encoder: MiniLM from the wheel, offline; token features, masks, projection."""
import os

import pytest
import torch

from geal.models.text import TextEncoder, TextProjection, resolve_text_encoder_path


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def frozen():
    return TextEncoder("minilm", finetune=False)


def test_loads_offline_from_the_wheel(monkeypatch, frozen):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    path = resolve_text_encoder_path("minilm")
    assert os.path.isfile(os.path.join(path, "config.json"))
    assert frozen.hidden_dim == 384


def test_padded_to_40_tokens_with_mask_and_distinct_embeddings(frozen):
    hidden, mask = frozen.encode_hidden(["where can I grasp this mug?", "which part supports a person sitting?"])
    assert hidden.shape == (2, 40, 384) and mask.shape == (2, 40) and mask.dtype == torch.bool
    assert mask[:, 0].all() and not mask[:, -1].any()
    assert (hidden[~mask] == 0).all()
    pooled = [(hidden[i][mask[i]]).mean(0) for i in range(2)]
    cos = torch.nn.functional.cosine_similarity(pooled[0], pooled[1], dim=0)
    assert cos < 0.99  # different questions, different embeddings
    again, _ = frozen.encode_hidden(["where can I grasp this mug?"])
    assert torch.equal(again[0], hidden[0])  # cached and deterministic


def test_long_text_is_truncated_to_40(frozen):
    hidden, mask = frozen.encode_hidden([" ".join(["word"] * 100)])
    assert hidden.shape == (1, 40, 384) and mask.all()


def test_batch_padding_does_not_change_valid_tokens():
    enc = TextEncoder("minilm", finetune=True).eval()
    alone, m1 = enc.encode_hidden(["grasp"])
    mixed, m2 = enc.encode_hidden(["grasp", "a much longer question about where to sit on the chair"])
    n = int(m1[0].sum())
    assert torch.allclose(alone[0, :n], mixed[0, :n], atol=1e-5)


def test_finetune_gives_gradients_to_the_transformer():
    enc = TextEncoder("minilm", finetune=True)
    proj = TextProjection(enc.hidden_dim, 512)
    hidden, mask = enc.encode_hidden(["open the door", "pour the water"])
    out = proj(hidden, mask)
    assert out.shape == (2, 40, 512)
    assert (out[~mask] == 0).all()
    out.pow(2).mean().backward()
    grads = [p.grad for p in enc.transformer.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)


def test_bad_inputs(frozen, tmp_path):
    with pytest.raises(ValueError, match="non-empty"):
        frozen.encode_hidden(["ok", "  "])
    with pytest.raises(ValueError, match="list of strings"):
        frozen.encode_hidden("not a list")
    with pytest.raises(FileNotFoundError, match="config.json"):
        resolve_text_encoder_path(str(tmp_path / "missing"))


def test_frozen_features_do_not_depend_on_the_batch_they_were_first_computed_in(frozen):
    # A resumed training process fills its cache in another order than the uninterrupted one did:
    # a question must get the same bits whether it was first met alone or next to longer strings.
    question = "Where would you grasp this mug?"
    neighbours = ["Which part of the chair would a person sit on when they are tired?", "pour", question,
                  "Show me the screen of the laptop, the one that displays the pictures."]
    frozen._cache.clear()
    in_batch, in_mask = frozen.encode_hidden(neighbours)
    frozen._cache.clear()
    alone, alone_mask = frozen.encode_hidden([question])
    assert torch.equal(in_mask[2], alone_mask[0])
    assert torch.equal(in_batch[2], alone[0])
    # and the batched transformer itself does round differently, so the rule above is what holds it
    hidden, mask = frozen._run_transformer(neighbours)
    n = int(mask[2].sum())
    assert not torch.equal(hidden[2, :n], alone[0, :n])


def test_frozen_features_do_not_depend_on_neighbours_position_or_count(frozen):
    # The frozen cache fills in fixed-shape batches of strings of one token length: a string's rows
    # must be the same bits whoever its neighbours are, wherever it sits, and however many strings
    # of its length came along (a resumed run fills its cache with other sets than the first run).
    from geal.models.geal import PROMPT_2D
    from geal.render import VIEW_NAMES
    questions = ["Where would you grasp this mug?", "Where can I sit?", "Which part of the knife cuts bread?",
                 "Grasp the mug.", "Where is the handle?", "Which part can be pressed?"]
    texts = questions + [PROMPT_2D.format(object="mug", view=view, question=q)
                         for q in questions[:3] for view in VIEW_NAMES]
    lengths = [len(frozen.tokenizer(t)["input_ids"]) for t in texts]
    assert max(lengths.count(n) for n in set(lengths)) > TextEncoder.BATCH_ROWS // 4
    alone = {t: frozen.string_features(t) for t in texts}
    for subset in (texts, texts[::-1], texts[1::2], texts[::3] + texts[1::3]):
        batched = frozen.unpadded_features(subset)
        assert set(batched) == set(subset)
        for t in subset:
            assert torch.equal(batched[t], alone[t]), t
