"""Linear layers whose float32 CPU matmuls run on oneDNN instead of the BLAS that aten calls.

PyTorch's x86 wheels run float32 ``aten::mm`` / ``addmm`` on MKL. On AMD CPUs MKL takes its AVX2
path (it keeps AVX-512 for Intel parts), so on an AVX-512 AMD EPYC (Zen 5) the model's matmuls ran at
77-90 GFLOP/s per core, while the oneDNN that ships inside the same wheel ran the same shapes at
136-202 (2026-12-24, ``benchmarks/bench_gemm_backends.py``, benchmarks/results/gemm_backends.md). GEAL's training step is mostly
matmuls, so this module routes them through oneDNN (``torch.ops.mkldnn._linear_pointwise``, the op
PyTorch's own CPU inference path uses) with an autograd rule of its own.

- ``linear(x, weight, bias)`` is ``F.linear`` with the same semantics; ``Linear`` is ``nn.Linear``
  (same parameters, initialisation and state-dict keys) calling it.
- oneDNN is the default on AMD x86-64 CPUs, aten (MKL) on others: on Intel CPUs MKL takes its best
  path, and oneDNN there is unmeasured. ``GEAL_GEMM=onednn|aten`` chooses for a process,
  ``set_gemm_backend`` in-process (tests, benchmarks). With oneDNN chosen, float32 CPU products go
  to it unless they are tiny; everything else (float64, other devices, ARM) goes to aten.
- Results equal F.linear's up to float rounding (a different summation order); with the same inputs
  and thread count they repeat bit for bit.
"""
from __future__ import annotations

import os
import platform

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

GEMM_BACKENDS = ("onednn", "aten")
# Below these sizes oneDNN's per-call overhead (and its slow tiny-K kernels) cost more than MKL.
_MIN_INNER = 8
_MIN_WORK = 1 << 16  # M * N * K multiply-adds


def _onednn_available() -> bool:
    return (platform.machine().lower() in ("x86_64", "amd64") and torch.backends.mkldnn.is_available()
            and hasattr(torch.ops.mkldnn, "_linear_pointwise"))


def cpu_vendor() -> str:
    """The CPU's vendor string ("AuthenticAMD", "GenuineIntel", ...) from /proc/cpuinfo, else ""."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("vendor_id"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def _default_backend() -> str:
    """GEAL_GEMM if set; else oneDNN on AMD CPUs (where MKL takes its AVX2 path) and aten elsewhere:
    on Intel CPUs MKL runs its own best path, and oneDNN there is unmeasured."""
    chosen = os.environ.get("GEAL_GEMM", "").strip().lower()
    if chosen and chosen not in GEMM_BACKENDS:
        raise ValueError(f"GEAL_GEMM must be one of {GEMM_BACKENDS}, got {chosen!r}")
    if chosen == "aten" or not _onednn_available():
        return "aten"
    if chosen == "onednn" or cpu_vendor() == "AuthenticAMD":
        return "onednn"
    return "aten"


_backend = _default_backend()


def gemm_backend() -> str:
    """The backend of `linear`'s float32 CPU matmuls now: "onednn" or "aten"."""
    return _backend


def set_gemm_backend(name: str) -> str:
    """Choose `linear`'s backend for this process; returns the previous one.

    Args:
        name: "onednn" or "aten". "onednn" raises ValueError where this PyTorch or CPU has none.
    """
    global _backend
    if name not in GEMM_BACKENDS:
        raise ValueError(f"gemm backend must be one of {GEMM_BACKENDS}, got {name!r}")
    if name == "onednn" and not _onednn_available():
        raise ValueError("gemm backend 'onednn' needs an x86-64 CPU and a PyTorch built with oneDNN")
    previous, _backend = _backend, name
    return previous


def _use_onednn(M: int, K: int, N: int, *tensors: Tensor | None) -> bool:
    """Whether an [M, K] x [K, N] product of these tensors goes to oneDNN."""
    return (_backend == "onednn" and K >= _MIN_INNER and M * N * K >= _MIN_WORK
            and all(t is None or (t.dtype == torch.float32 and t.device.type == "cpu"
                                  and t.layout == torch.strided) for t in tensors))


def _dense(m: Tensor) -> Tensor:
    """m itself if row- or column-major, else a row-major copy."""
    return m if m.is_contiguous() or m.t().is_contiguous() else m.contiguous()


def matmul_nt(a: Tensor, b: Tensor, bias: Tensor | None = None) -> Tensor:
    """``a @ b.T (+ bias)`` for 2-D ``a`` [M, K] and ``b`` [N, K] (any strides): [M, N]."""
    # Transposed operands are copied row-major by the op; measured in GEAL's step, letting MKL read
    # them in place instead (when the copies are large against the product) gained nothing.
    if _use_onednn(a.shape[0], a.shape[1], b.shape[0], a, b, bias):
        # A column slice of a weight (PointNet++'s first layers) as it is fell to a reference
        # kernel ~100x slower: row-major copies of such operands.
        a, b = _dense(a), _dense(b)
        if bias is not None and not bias.is_contiguous():
            bias = bias.contiguous()
        return torch.ops.mkldnn._linear_pointwise(a, b, bias, "none", [], "")
    return F.linear(a, b, bias)


class _LinearFunction(torch.autograd.Function):
    """y = x W^T + b with every matmul of the forward and backward through `matmul_nt`."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        rows = x.reshape(-1, x.shape[-1])
        ctx.save_for_backward(rows, weight)
        ctx.x_shape = x.shape
        ctx.has_bias = bias is not None
        return matmul_nt(rows, weight, bias).reshape(*x.shape[:-1], weight.shape[0])

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        rows, weight = ctx.saved_tensors
        grad_rows = grad.reshape(-1, grad.shape[-1])
        grad_x = grad_weight = grad_bias = None
        if ctx.needs_input_grad[0]:
            grad_x = matmul_nt(grad_rows, weight.t()).reshape(ctx.x_shape)  # dY W
        if ctx.needs_input_grad[1]:
            grad_weight = matmul_nt(grad_rows.t(), rows.t())  # dY^T X
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_bias = grad_rows.sum(0)
        return grad_x, grad_weight, grad_bias


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.linear(x, weight, bias)``, its float32 CPU matmuls on oneDNN (module docstring).

    Args:
        x: Tensor  # [..., K]
        weight: Tensor  # [N, K]
        bias: Tensor  # [N] or None

    Returns:
        Tensor  # [..., N]
    """
    if (x.dim() < 1 or weight.dim() != 2 or x.shape[-1] != weight.shape[1] or x.numel() == 0
            or not _use_onednn(x.numel() // x.shape[-1], x.shape[-1], weight.shape[0], x, weight, bias)):
        return F.linear(x, weight, bias)  # aten, with its own shape errors
    if not torch.is_grad_enabled() or not any(t is not None and t.requires_grad for t in (x, weight, bias)):
        rows = x.reshape(-1, x.shape[-1])
        return matmul_nt(rows, weight, bias).reshape(*x.shape[:-1], weight.shape[0])
    return _LinearFunction.apply(x, weight, bias)


class _BatchedMatmulFunction(torch.autograd.Function):
    """out[i] = a[i] b[i]^T per batch element, every product (backward too) through `matmul_nt`."""

    @staticmethod
    def forward(ctx, a: Tensor, b: Tensor) -> Tensor:
        ctx.save_for_backward(a, b)
        return _bmm_nt(a, b)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        a, b = ctx.saved_tensors
        grad_a = grad_b = None
        # Each gradient comes out in its input's layout: for an input that is a transposed view
        # (attend_memory's memory.transpose(1, 2)), the transposed product, transposed back. Autograd
        # adds it to the tensor's other gradients, and a [B, N, D] sum with a transposed operand was a
        # strided pass: 10 ms for 8 x 2048 x 512 on one thread, against 1.4 ms for two row-major ones.
        if ctx.needs_input_grad[0]:  # dO B
            grad_a = (_bmm_nt(b.transpose(1, 2), grad).transpose(1, 2) if _is_transposed(a)
                      else _bmm_nt(grad, b.transpose(1, 2)))
        if ctx.needs_input_grad[1]:  # dO^T A
            grad_b = (_bmm_nt(a.transpose(1, 2), grad.transpose(1, 2)).transpose(1, 2) if _is_transposed(b)
                      else _bmm_nt(grad.transpose(1, 2), a.transpose(1, 2)))
        return grad_a, grad_b


def _is_transposed(m: Tensor) -> bool:
    """Whether batched matrices m [B, R, C] are a transposed view of row-major ones."""
    return not m.is_contiguous() and m.transpose(1, 2).is_contiguous()


def _bmm_nt(a: Tensor, b: Tensor) -> Tensor:
    return torch.stack([matmul_nt(a[i], b[i]) for i in range(a.shape[0])])


def bmm_nt(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b.transpose(1, 2)`` for a [B, M, K] and b [B, N, K] (any strides), its float32 CPU
    products on oneDNN like `linear`'s (one call per batch element: for the few large elements of
    an attention over a cloud's points, not for many small ones).

    Returns:
        Tensor  # [B, M, N]
    """
    if a.dim() != 3 or b.dim() != 3 or a.shape[0] != b.shape[0] or a.shape[2] != b.shape[2]:
        raise ValueError(f"bmm_nt needs a [B, M, K] and b [B, N, K], got {tuple(a.shape)} and {tuple(b.shape)}")
    B, M, K = a.shape
    if B == 0 or not _use_onednn(M, K, b.shape[1], a, b):
        return a @ b.transpose(1, 2)
    if not torch.is_grad_enabled() or not (a.requires_grad or b.requires_grad):
        return _bmm_nt(a, b)
    return _BatchedMatmulFunction.apply(a, b)


class Linear(nn.Linear):
    """nn.Linear (same parameters, initialisation and state-dict keys) computed by `linear`."""

    def forward(self, x: Tensor) -> Tensor:
        return linear(x, self.weight, self.bias)
