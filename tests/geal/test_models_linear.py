"""geal.models.linear (oneDNN matmuls), geal.models.attention and the decoder's kernel scores,
each against the PyTorch op it replaces: values and gradients with random cotangents."""
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from geal.models import linear as linear_module
from geal.models.attention import multi_head_attention
from geal.models.decoder import kernel_scores
from geal.models.linear import (Linear, _BatchedMatmulFunction, _LinearFunction, bmm_nt, gemm_backend, linear,
                                 set_gemm_backend)

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ONEDNN = linear_module._onednn_available()
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(params=["onednn", "aten"])
def backend(request):
    if request.param == "onednn" and not ONEDNN:
        pytest.skip("this CPU / PyTorch build has no oneDNN (geal.models.linear uses aten there)")
    previous = set_gemm_backend(request.param)
    yield request.param
    set_gemm_backend(previous)


def _grads(out, inputs, cotangent):
    return torch.autograd.grad(out, [t for t in inputs if t is not None and t.requires_grad], cotangent)


@pytest.mark.parametrize("x_shape,out_features,bias", [((64, 48), 40, True), ((3, 50, 24), 72, False),
                                                        ((2, 4, 33, 16), 128, True)])
def test_linear_equals_F_linear_values_and_gradients(backend, x_shape, out_features, bias):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(x_shape, generator=g, requires_grad=True)
    weight = torch.randn(out_features, x_shape[-1], generator=g, requires_grad=True)
    b = torch.randn(out_features, generator=g, requires_grad=True) if bias else None
    want = F.linear(x, weight, b)
    got = linear(x, weight, b)
    assert got.shape == want.shape
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-5)
    cotangent = torch.randn(want.shape, generator=g)
    for a, w in zip(_grads(got, (x, weight, b), cotangent), _grads(want, (x, weight, b), cotangent)):
        assert torch.allclose(a, w, rtol=1e-5, atol=1e-4)


def test_linear_takes_weight_slices_and_transposed_inputs(backend):
    # PointNet++'s first layers use a column slice of a weight; the backward passes transposed views.
    g = torch.Generator().manual_seed(1)
    full = torch.randn(96, 67, generator=g, requires_grad=True)
    x = torch.randn(40, 200, generator=g).t().requires_grad_()  # [200, 40], column-major
    weight = full[:, 3:43]  # [96, 40], rows 67 apart
    want = F.linear(x, weight)
    got = linear(x, weight)
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-5)
    cotangent = torch.randn(want.shape, generator=g)
    for a, w in zip(_grads(got, (x, full), cotangent), _grads(want, (x, full), cotangent)):
        assert torch.allclose(a, w, rtol=1e-5, atol=1e-4)


def test_linear_backward_formulas_pass_gradcheck_in_float64():
    g = torch.Generator().manual_seed(2)
    x = torch.randn(2, 5, 7, generator=g, dtype=torch.double, requires_grad=True)
    weight = torch.randn(4, 7, generator=g, dtype=torch.double, requires_grad=True)
    bias = torch.randn(4, generator=g, dtype=torch.double, requires_grad=True)
    assert torch.autograd.gradcheck(_LinearFunction.apply, (x, weight, bias))
    assert torch.autograd.gradcheck(lambda a, w: _LinearFunction.apply(a, w, None), (x, weight))


@pytest.mark.skipif(not ONEDNN, reason="this CPU / PyTorch build has no oneDNN")
def test_linear_runs_on_onednn_for_float32_only():
    from torch.profiler import ProfilerActivity, profile

    def ops(fn) -> set:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            fn()
        return {e.key for e in prof.key_averages()}

    x, weight = torch.randn(256, 64, requires_grad=True), torch.randn(64, 64, requires_grad=True)
    previous = set_gemm_backend("onednn")
    try:
        assert "mkldnn::_linear_pointwise" in ops(lambda: linear(x, weight).sum().backward())
        assert "mkldnn::_linear_pointwise" not in ops(lambda: linear(x.double(), weight.double()))
        set_gemm_backend("aten")
        assert "mkldnn::_linear_pointwise" not in ops(lambda: linear(x, weight).sum().backward())
    finally:
        set_gemm_backend(previous)


def test_linear_repeats_bit_for_bit(backend):
    g = torch.Generator().manual_seed(3)
    x, weight, bias = torch.randn(500, 96, generator=g), torch.randn(80, 96, generator=g), torch.randn(80, generator=g)
    assert torch.equal(linear(x, weight, bias), linear(x.clone(), weight.clone(), bias.clone()))


def test_Linear_is_an_nn_Linear_with_the_same_parameters():
    torch.manual_seed(0)
    stock = nn.Linear(12, 5)
    torch.manual_seed(0)
    ours = Linear(12, 5)
    assert isinstance(ours, nn.Linear)
    assert ours.state_dict().keys() == stock.state_dict().keys()
    assert all(torch.equal(ours.state_dict()[k], stock.state_dict()[k]) for k in stock.state_dict())
    x = torch.randn(3, 12)
    assert torch.allclose(ours(x), stock(x), atol=1e-6)


def test_bad_shapes_and_backend_names_are_clear_errors():
    with pytest.raises(RuntimeError):
        linear(torch.randn(4, 6), torch.randn(3, 5))
    with pytest.raises(ValueError, match="gemm backend must be one of"):
        set_gemm_backend("mkl")
    env = dict(os.environ, GEAL_GEMM="blas", PYTHONPATH=REPO)
    out = subprocess.run([sys.executable, "-c", "import geal.models.linear"], env=env, capture_output=True, text=True)
    assert out.returncode != 0 and "GEAL_GEMM must be one of" in out.stderr
    env["GEAL_GEMM"] = "aten"
    out = subprocess.run([sys.executable, "-c", "from geal.models.linear import gemm_backend; print(gemm_backend())"],
                         env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "aten", out.stderr
    assert gemm_backend() in ("onednn", "aten")


def _attention(dropout=0.0, seed=0):
    torch.manual_seed(seed)
    module = nn.MultiheadAttention(32, 4, dropout=dropout, batch_first=True)
    nn.init.normal_(module.in_proj_bias)
    nn.init.normal_(module.out_proj.bias)
    return module


@pytest.mark.parametrize("kind", ["self", "shared_kv", "separate_kv", "padded"])
def test_multi_head_attention_equals_the_module_values_and_gradients(backend, kind):
    module = _attention().train()  # dropout 0: training mode, deterministic
    g = torch.Generator().manual_seed(4)
    query = torch.randn(3, 9, 32, generator=g, requires_grad=True)
    memory = torch.randn(3, 20, 32, generator=g, requires_grad=True)
    other = torch.randn(3, 20, 32, generator=g, requires_grad=True)
    mask = None
    if kind == "self":
        args = (query, query, query)
    elif kind == "separate_kv":
        args = (query, memory, other)
    else:
        args = (query, memory, memory)
    if kind == "padded":
        mask = torch.zeros(3, 20, dtype=torch.bool)
        mask[0, 5:] = True
        mask[2, 1:] = True
    want = module(*args, key_padding_mask=mask, need_weights=False)[0]
    got = multi_head_attention(module, *args, key_padding_mask=mask)
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-5)
    cotangent = torch.randn(want.shape, generator=g)
    inputs = [query, memory, other] + list(module.parameters())
    for a, w in zip(torch.autograd.grad(got, inputs, cotangent, allow_unused=True, materialize_grads=True),
                    torch.autograd.grad(want, inputs, cotangent, allow_unused=True, materialize_grads=True)):
        assert torch.allclose(a, w, rtol=1e-4, atol=1e-4)


def test_multi_head_attention_drops_attention_weights_in_training_only():
    module = _attention(dropout=0.5)
    query, memory = torch.randn(2, 6, 32), torch.randn(2, 30, 32)
    module.eval()
    want = module(query, memory, memory, need_weights=False)[0]
    assert torch.allclose(multi_head_attention(module, query, memory, memory), want, rtol=1e-5, atol=1e-5)
    module.train()
    first = multi_head_attention(module, query, memory, memory)
    second = multi_head_attention(module, query, memory, memory)
    assert not torch.allclose(first, second)  # fresh dropout masks


def test_multi_head_attention_rejects_what_it_does_not_implement():
    module = _attention()
    q = torch.randn(2, 4, 32)
    with pytest.raises(ValueError, match="key_padding_mask must be a bool tensor"):
        multi_head_attention(module, q, q, q, key_padding_mask=torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"key_padding_mask must be \[2, 4\]"):
        multi_head_attention(module, q, q, q, key_padding_mask=torch.zeros(2, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="batch-first"):
        multi_head_attention(nn.MultiheadAttention(32, 4), q, q, q)


def test_kernel_scores_equal_bmm_values_and_gradients():
    g = torch.Generator().manual_seed(5)
    visual = torch.randn(3, 50, 24, generator=g, dtype=torch.double, requires_grad=True)
    kernel = torch.randn(3, 24, generator=g, dtype=torch.double, requires_grad=True)
    want = torch.bmm(visual, kernel[:, :, None])[..., 0]
    got = kernel_scores(visual, kernel)
    assert torch.allclose(got, want, atol=1e-12)
    cotangent = torch.randn(want.shape, generator=g, dtype=torch.double)
    for a, w in zip(torch.autograd.grad(got, (visual, kernel), cotangent),
                    torch.autograd.grad(want, (visual, kernel), cotangent)):
        assert torch.allclose(a, w, atol=1e-12)
    assert torch.autograd.gradcheck(kernel_scores, (visual[:, :6], kernel))
    with pytest.raises(ValueError, match="kernel_scores needs"):
        kernel_scores(visual, kernel[:, :5])


def test_kernel_scores_float32_on_each_backend(backend):
    # large enough for oneDNN's matrix-vector products (the float64 test above stays on aten)
    g = torch.Generator().manual_seed(6)
    visual = torch.randn(3, 300, 256, generator=g, requires_grad=True)
    kernel = torch.randn(3, 256, generator=g, requires_grad=True)
    got = kernel_scores(visual, kernel)
    want = torch.bmm(visual.double(), kernel.double()[:, :, None])[..., 0]
    assert got.dtype == torch.float32 and torch.allclose(got.double(), want, rtol=1e-5, atol=1e-4)
    cotangent = torch.randn(got.shape, generator=g)
    grads = torch.autograd.grad(got, (visual, kernel), cotangent)
    wants = torch.autograd.grad(want, (visual, kernel), cotangent.double())
    for a, w in zip(grads, wants):
        assert torch.allclose(a.double(), w.double(), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("transposed_a", [False, True])
@pytest.mark.parametrize("transposed_b", [False, True])
def test_bmm_nt_equals_bmm_values_and_gradients(backend, transposed_a, transposed_b):
    g = torch.Generator().manual_seed(6)
    a_rows = torch.randn(3, 40, 70, generator=g) if transposed_a else torch.randn(3, 70, 40, generator=g)
    b_rows = torch.randn(3, 40, 52, generator=g) if transposed_b else torch.randn(3, 52, 40, generator=g)
    a_rows.requires_grad_()
    b_rows.requires_grad_()
    a = a_rows.transpose(1, 2) if transposed_a else a_rows  # [3, 70, 40] either way
    b = b_rows.transpose(1, 2) if transposed_b else b_rows  # [3, 52, 40] either way
    want = torch.bmm(a, b.transpose(1, 2))
    got = bmm_nt(a, b)
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-5)
    cotangent = torch.randn(want.shape, generator=g)
    for x, w in zip(torch.autograd.grad(got, (a_rows, b_rows), cotangent, retain_graph=True),
                    torch.autograd.grad(want, (a_rows, b_rows), cotangent)):
        assert torch.allclose(x, w, rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="bmm_nt needs"):
        bmm_nt(a, b[:, :, :5])
    if backend == "aten":
        return  # torch's own bmm and its backward, with torch's layouts
    # each gradient in its input's layout (a transposed view's comes out transposed, so that autograd
    # adds it to the row-major tensor's other gradients without a strided pass)
    grad_a, grad_b = torch.autograd.grad(got, (a, b), cotangent)
    assert grad_a.transpose(1, 2).is_contiguous() if transposed_a else grad_a.is_contiguous()
    assert grad_b.transpose(1, 2).is_contiguous() if transposed_b else grad_b.is_contiguous()


@pytest.mark.parametrize("transposed", [False, True])
def test_bmm_nt_backward_formulas_pass_gradcheck_in_float64(transposed):
    g = torch.Generator().manual_seed(7)
    a = torch.randn(2, 4, 6, generator=g, dtype=torch.double, requires_grad=True)
    b = torch.randn(2, 5, 6, generator=g, dtype=torch.double, requires_grad=True)
    if transposed:  # the transposed-layout formulas of the backward
        a = torch.randn(2, 6, 4, generator=g, dtype=torch.double, requires_grad=True)
        b = torch.randn(2, 6, 5, generator=g, dtype=torch.double, requires_grad=True)
        assert torch.autograd.gradcheck(lambda x, y: _BatchedMatmulFunction.apply(x.transpose(1, 2), y.transpose(1, 2)),
                                        (a, b))
    else:
        assert torch.autograd.gradcheck(_BatchedMatmulFunction.apply, (a, b))


def test_default_backend_is_onednn_on_amd_cpus_only():
    env = {k: v for k, v in os.environ.items() if k != "GEAL_GEMM"}
    env["PYTHONPATH"] = REPO
    code = "from geal.models.linear import cpu_vendor, gemm_backend; print(gemm_backend(), cpu_vendor())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    backend, _, vendor = out.stdout.strip().partition(" ")
    assert backend == ("onednn" if ONEDNN and vendor == "AuthenticAMD" else "aten"), out.stderr
    env["GEAL_GEMM"] = "onednn"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.split()[0] == ("onednn" if ONEDNN else "aten"), out.stderr
