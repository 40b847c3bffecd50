"""GAFM (noisy gate, uniform start), text-visual alignment and the dynamic-kernel decoder."""
import pytest
import torch

from torch import nn

from geal.models.decoder import DynamicKernelDecoder, KernelDecoderLayer, attend_memory
from geal.models.dropout import dropout
from geal.models.fusion import GAFM, GranularityGate, TextVisualAlignment


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _levels(B=2, M=10, D=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(B, M, D, generator=g) for _ in range(3)]


def test_gafm_starts_uniform_and_fuses_as_the_mean():
    gafm = GAFM(16).eval()
    levels = _levels()
    fused, w = gafm(levels)
    assert torch.allclose(w, torch.full((2, 3), 1 / 3))
    assert torch.allclose(fused, sum(levels) / 3, atol=1e-6)


def test_gafm_noise_only_in_training_with_spec_sigma():
    gate = GranularityGate(16, 3, min_noise=0.01)
    levels = _levels()
    gate.eval()
    assert torch.equal(gate(levels), gate(levels))
    gate.train()
    torch.manual_seed(0)
    w1 = gate(levels)
    w2 = gate(levels)
    assert not torch.allclose(w1, w2)
    assert torch.allclose(w1.sum(-1), torch.ones(2))
    # sigma = softplus(0) + 0.01 at init: the logit noise has that std
    torch.manual_seed(1)
    with torch.no_grad():
        many = [gate(levels).log() for _ in range(200)]
    logits = torch.stack(many)  # log-softmax = logits - logsumexp; differences remove the constant
    diffs = (logits[..., 0] - logits[..., 1]).flatten()
    sigma = torch.nn.functional.softplus(torch.zeros(())) + 0.01
    assert abs(float(diffs.std()) - float(sigma) * 2 ** 0.5) < 0.12


def test_gafm_gradients_reach_the_gate():
    gafm = GAFM(16).train()
    levels = [l.requires_grad_(True) for l in _levels()]
    fused, w = gafm(levels)
    (fused * torch.arange(16.0)).sum().backward()
    assert gafm.gate.gate.weight.grad is not None and float(gafm.gate.gate.weight.grad.abs().sum()) > 0
    assert all(l.grad is not None for l in levels)


def test_alignment_shapes_mask_and_text_conditioning():
    torch.manual_seed(0)
    align = TextVisualAlignment(dim=32, heads=4, ffn_dim=64, num_tokens=6, token_hidden=8,
                                channel_hidden=16, dropout=0.0).eval()
    text = torch.randn(2, 6, 32)
    mask = torch.tensor([[1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1]], dtype=torch.bool)
    visual = torch.randn(2, 20, 32, requires_grad=True)
    out = align(text, mask, visual)
    assert out.shape == (2, 20, 32)
    # padded tokens carry nothing: changing them leaves the output unchanged
    text2 = text.clone()
    text2[0, 3:] = 100.0
    assert torch.allclose(align(text2, mask, visual)[0], out[0], atol=1e-5)
    # different text, different visual features
    assert not torch.allclose(align(torch.randn(2, 6, 32), mask, visual), out)
    out.sum().backward()
    assert visual.grad is not None and all(p.grad is not None for p in align.parameters())


def test_decoder_dynamic_kernels_formula():
    torch.manual_seed(0)
    dec = DynamicKernelDecoder(dim=16, heads=4, ffn_dim=32, num_layers=1, dropout=0.0).eval()
    text = torch.randn(2, 5, 16)
    mask = torch.tensor([[1, 1, 0, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    visual = torch.randn(2, 7, 16)
    logits = dec(text, mask, visual)
    assert logits.shape == (2, 7)
    kernels = dec.decoder(text, visual, tgt_key_padding_mask=~mask)
    expect0 = (visual[0] @ kernels[0, :2].t()).mean(-1) / 4.0  # mean over the 2 valid tokens / sqrt(16)
    assert torch.allclose(logits[0], expect0, atol=1e-5)


@pytest.mark.parametrize("heads,tokens", [(1, 6), (4, 6), (4, 12)])
def test_kernel_decoder_layer_equals_the_stock_layer_values_and_gradients(heads, tokens, monkeypatch):
    import geal.models.decoder as decoder_module

    calls = []
    real = decoder_module.attend_memory
    monkeypatch.setattr(decoder_module, "attend_memory", lambda *a: calls.append(1) or real(*a))
    torch.manual_seed(0)
    stock = nn.TransformerDecoderLayer(32, heads, 48, 0.1, batch_first=True).double().eval()
    ours = KernelDecoderLayer(32, heads, 48, 0.1, batch_first=True).double().eval()
    ours.load_state_dict(stock.state_dict())  # same parameters, same keys
    g = torch.Generator().manual_seed(1)
    text = torch.randn(3, tokens, 32, generator=g, dtype=torch.double, requires_grad=True)
    memory = torch.randn(3, 70, 32, generator=g, dtype=torch.double, requires_grad=True)
    padding = torch.zeros(3, tokens, dtype=torch.bool)
    padding[1, 4:] = True
    want = stock(text, memory, tgt_key_padding_mask=padding)
    got = ours(text, memory, tgt_key_padding_mask=padding)
    assert torch.allclose(got, want, atol=1e-12)
    # the memory-side attention where heads x tokens < width (24 < 32), torch's own otherwise (48)
    assert bool(calls) == (heads * tokens < 32)
    cotangent = torch.randn(want.shape, generator=g, dtype=torch.double)
    inputs = [text, memory] + list(stock.parameters())
    want_grads = torch.autograd.grad(want, inputs, cotangent)
    got_grads = torch.autograd.grad(got, [text, memory] + list(ours.parameters()), cotangent)
    for a, b in zip(got_grads, want_grads):
        assert torch.allclose(a, b, atol=1e-10)


def test_attend_memory_keeps_the_value_bias_under_dropout():
    # With dropout the weights of a query no longer sum to 1; the value bias must follow them (the
    # reference draws the same masks: geal.models.dropout, same seed).
    torch.manual_seed(0)
    attention = nn.MultiheadAttention(16, 2, dropout=0.5, batch_first=True).double().train()
    nn.init.normal_(attention.in_proj_bias)
    queries, memory = torch.randn(2, 3, 16, dtype=torch.double), torch.randn(2, 40, 16, dtype=torch.double)
    torch.manual_seed(5)
    got = attend_memory(attention, queries, memory)
    torch.manual_seed(5)
    H, dh = 2, 8
    w_q, w_k, w_v = attention.in_proj_weight.chunk(3)
    b_q, b_k, b_v = attention.in_proj_bias.chunk(3)
    q = (queries @ w_q.T + b_q).reshape(2, 3, H, dh).transpose(1, 2)
    k = (memory @ w_k.T + b_k).reshape(2, 40, H, dh).transpose(1, 2)
    v = (memory @ w_v.T + b_v).reshape(2, 40, H, dh).transpose(1, 2)
    weights = dropout(torch.softmax(q @ k.transpose(-1, -2) / dh ** 0.5, -1), 0.5)
    want = attention.out_proj((weights @ v).transpose(1, 2).reshape(2, 3, 16))
    assert torch.allclose(got, want, atol=1e-10)


def test_decoder_scores_ignore_trailing_padding_slots():
    torch.manual_seed(0)
    decoder = DynamicKernelDecoder(16, 4, 32, 1, 0.0).eval()
    text, visual = torch.randn(2, 5, 16), torch.randn(2, 30, 16)
    mask = torch.tensor([[True, True, True, False, False], [True, True, False, False, False]])
    padded_text = torch.cat([text, torch.randn(2, 4, 16)], dim=1)
    padded_mask = torch.cat([mask, torch.zeros(2, 4, dtype=torch.bool)], dim=1)
    assert torch.allclose(decoder(text, mask, visual), decoder(padded_text, padded_mask, visual), atol=1e-6)
