"""Transformer decoder whose decoded text tokens act as dynamic kernels over visual features."""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from geal.models.attention import multi_head_attention
from geal.models.dropout import Dropout, dropout
from geal.models.linear import Linear, bmm_nt, linear


def attend_memory(attention: nn.MultiheadAttention, queries: Tensor, memory: Tensor) -> Tensor:
    """``attention(queries, memory, memory)[0]`` for few queries over a large memory, without
    projecting the memory.

    Multi-head attention projects every memory row to a key and a value (2 N D^2 multiply-adds);
    with T queries and H heads, far fewer than N, the same result comes from moving the key
    projection onto the queries and the value projection after the weighted sum:

        q_h . (W_k,h m + b_k,h) = (W_k,h^T q_h) . m + const     (the constant cancels in the softmax)
        sum_n a_n (W_v,h m_n + b_v,h) = W_v,h (sum_n a_n m_n) + b_v,h sum_n a_n

    which costs 2 H T N D. (sum_n a_n is 1, except where dropout zeroed or rescaled weights.)

    Args:
        attention: a batch-first nn.MultiheadAttention with a packed in-projection.
        queries: Tensor  # [B, T, D]
        memory: Tensor  # [B, N, D]

    Returns:
        Tensor  # [B, T, D], equal to the module's output up to float rounding (no masks).
    """
    if not (attention.batch_first and attention._qkv_same_embed_dim and attention.in_proj_bias is not None):
        raise ValueError("attend_memory needs a batch-first nn.MultiheadAttention with a packed, biased in-projection")
    B, T, D = queries.shape
    H = attention.num_heads
    dh = D // H
    w_q, w_k, w_v = attention.in_proj_weight.chunk(3)
    b_q, _, b_v = attention.in_proj_bias.chunk(3)
    q = linear(queries, w_q, b_q).reshape(B, T, H, dh) * dh ** -0.5
    q_mem = torch.einsum("bthe,hed->bhtd", q, w_k.reshape(H, dh, D))  # queries in memory space
    # memory @ q^T rather than q @ memory^T: the gradient for memory then comes out [B, N, D] like
    # memory's others (a transposed one made autograd's sum of them a strided copy of 8 x 2048 x 512);
    # the scores are made [B, H*T, N] contiguous again for the softmax and dropout (same mask layout)
    scores = bmm_nt(memory, q_mem.reshape(B, H * T, D)).transpose(1, 2).contiguous()
    weights = torch.softmax(scores, dim=-1)  # [B, H*T, N]
    if attention.training and attention.dropout > 0:
        weights = dropout(weights, attention.dropout)
    pooled = bmm_nt(weights, memory.transpose(1, 2)).reshape(B, H, T, D)  # attention-weighted memory per head
    values = torch.einsum("bhtd,hed->bthe", pooled, w_v.reshape(H, dh, D))
    values = values + b_v.reshape(H, dh) * weights.sum(-1).reshape(B, H, T).transpose(1, 2)[..., None]
    return linear(values.reshape(B, T, D), attention.out_proj.weight, attention.out_proj.bias)


class _KernelScores(torch.autograd.Function):
    """scores[b, m] = visual[b, m] . kernel[b], with a backward that reads visual once.

    Autograd's rule for ``bmm(visual, kernel[:, :, None])`` computes the kernel's gradient as
    ``visual^T @ grad``, a transposed matrix-vector product that MKL ran at ~1 GFLOP/s (13 ms for
    8 x 2048 x 512 on 2 cores); ``grad^T @ visual`` in row-vector form takes 0.6 ms. The visual
    gradient is the outer product grad kernel^T, written once.
    """

    @staticmethod
    def forward(ctx, visual: Tensor, kernel: Tensor) -> Tensor:
        ctx.save_for_backward(visual, kernel)
        # bmm_nt: on oneDNN one matrix-vector product per sample, 1.9 ms for 8 x 2048 x 512 on one
        # thread against MKL's bmm with one column, 7.6 ms (aten where oneDNN is off: the same bmm).
        return bmm_nt(visual, kernel[:, None, :])[..., 0]

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        visual, kernel = ctx.saved_tensors
        grad_visual = grad_kernel = None
        if ctx.needs_input_grad[0]:
            grad_visual = grad[:, :, None] * kernel[:, None, :]
        if ctx.needs_input_grad[1]:
            grad_kernel = torch.bmm(grad[:, None, :].to(visual.dtype), visual)[:, 0]
        return grad_visual, grad_kernel


def kernel_scores(visual: Tensor, kernel: Tensor) -> Tensor:
    """Each sample's visual features dotted with its kernel.

    Args:
        visual: Tensor  # [B, M, D]
        kernel: Tensor  # [B, D]

    Returns:
        Tensor  # [B, M], equal to ``torch.bmm(visual, kernel[:, :, None])[..., 0]``.
    """
    if visual.dim() != 3 or kernel.shape != (visual.shape[0], visual.shape[2]):
        raise ValueError(f"kernel_scores needs visual [B, M, D] and kernel [B, D], got {tuple(visual.shape)} "
                         f"and {tuple(kernel.shape)}")
    return _KernelScores.apply(visual, kernel)


class KernelDecoderLayer(nn.TransformerDecoderLayer):
    """nn.TransformerDecoderLayer (same parameters and state-dict keys) whose cross-attention over
    the memory runs as `attend_memory`: the decoder's queries are the ~40 text tokens, its memory
    the 2048 points of a cloud, where projecting the memory dominated a training step. Every
    projection goes through geal.models.linear (the self-attention and the other cross-attention
    through geal.models.attention). Its dropouts are geal.models.dropout's."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        for name in ("dropout", "dropout1", "dropout2", "dropout3"):
            setattr(self, name, Dropout(getattr(self, name).p))

    def _sa_block(self, x: Tensor, attn_mask, key_padding_mask, is_causal: bool = False) -> Tensor:
        if attn_mask is not None or is_causal:
            return super()._sa_block(x, attn_mask, key_padding_mask, is_causal)
        return self.dropout1(multi_head_attention(self.self_attn, x, x, x, key_padding_mask))

    def _ff_block(self, x: Tensor) -> Tensor:
        hidden = self.dropout(self.activation(linear(x, self.linear1.weight, self.linear1.bias)))
        return self.dropout3(linear(hidden, self.linear2.weight, self.linear2.bias))

    def _mha_block(self, x: Tensor, mem: Tensor, attn_mask, key_padding_mask, is_causal: bool = False) -> Tensor:
        # attend_memory costs 2 H T N D + 2 T D^2 against 2 N D^2 + 2 T N D: it wins while the
        # H*T query rows are fewer than D (the 3D decoder at the paper's width; not a narrow one
        # decoding 40 tokens, nor the 2D decoder's 49-token grids).
        cheaper = self.multihead_attn.num_heads * x.shape[1] < x.shape[2] and mem.shape[1] > x.shape[1]
        if attn_mask is not None or is_causal:
            return super()._mha_block(x, mem, attn_mask, key_padding_mask, is_causal)
        if key_padding_mask is not None or not cheaper:
            return self.dropout2(multi_head_attention(self.multihead_attn, x, mem, mem, key_padding_mask))
        return self.dropout2(attend_memory(self.multihead_attn, x, mem))


class DynamicKernelDecoder(nn.Module):
    """Text tokens (queries) decode over the enhanced visual features (memory); each decoded token
    h_t is a kernel, and the score of a visual element f is sigmoid(mean_t over valid tokens of h_t.f).

    The dot product is divided by sqrt(D) so that unit-variance features start near logit 0 rather
    than saturating the sigmoid (a fixed rescaling; the decoder can learn any scale).
    """

    def __init__(self, dim: int = 512, heads: int = 4, ffn_dim: int = 2048, num_layers: int = 1,
                 dropout: float = 0.1, sentence_kernel: bool = False):
        super().__init__()
        layer = KernelDecoderLayer(dim, heads, ffn_dim, dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers)
        self.scale = 1.0 / math.sqrt(dim)
        # A kernel straight from the question's sentence embedding, added to the tokens' mean
        # kernel (geal.models.conditioning explains why the token kernels alone average it away).
        # Zero-initialised, so it starts with no say; the sum of the two kernels is layer-normed,
        # so its norm stays that of one decoded token whatever Adam does to the sentence map
        # (a randomly initialised, unnormalised one saturated the sigmoid within a few dozen steps).
        self.sentence_kernel = self.kernel_norm = None
        if sentence_kernel:
            self.sentence_kernel = Linear(dim, dim)
            nn.init.zeros_(self.sentence_kernel.weight)
            nn.init.zeros_(self.sentence_kernel.bias)
            self.kernel_norm = nn.LayerNorm(dim)

    def forward(self, text: Tensor, text_mask: Tensor, visual: Tensor, sentence: Optional[Tensor] = None) -> Tensor:
        """
        Args:
            text: Tensor  # [B, T, D] query tokens
            text_mask: BoolTensor  # [B, T], True on valid tokens
            visual: Tensor  # [B, M, D]
            sentence: Tensor  # [B, D] the question's sentence embedding; required when the decoder
                was built with sentence_kernel=True, ignored otherwise.

        Returns:
            Tensor  # [B, M] logits; apply sigmoid for probabilities.
        """
        # Trailing token slots that are padding in every row change no valid token's output (they
        # are masked as keys, and each query is decoded on its own): drop them before decoding.
        valid_slots = text_mask.any(0).nonzero()
        length = int(valid_slots.max()) + 1 if valid_slots.numel() else text_mask.shape[1]
        text, text_mask = text[:, :length], text_mask[:, :length]
        kernels = self.decoder(text, visual, tgt_key_padding_mask=~text_mask)  # [B, T, D]
        # mean over valid tokens of (h_t . f) == (mean of valid h_t) . f: one kernel per sample
        valid = text_mask.unsqueeze(-1).to(kernels.dtype)
        kernel = (kernels * valid).sum(1) / valid.sum(1).clamp_min(1.0)  # [B, D]
        if self.sentence_kernel is not None:
            if sentence is None:
                raise ValueError("this decoder has a sentence kernel: pass sentence [B, D]")
            kernel = self.kernel_norm(kernel + self.sentence_kernel(sentence))
        # visual @ kernel (the gradient for visual comes out in visual's [B, M, D] layout and adds to
        # its other gradients without a strided copy), with kernel_scores' cheaper backward
        return kernel_scores(visual, kernel) * self.scale
