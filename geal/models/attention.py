"""Multi-head attention on an nn.MultiheadAttention's own parameters, its projections through
geal.models.linear.

nn.MultiheadAttention calls F.linear for its projections inside F.multi_head_attention_forward,
out of reach of geal.models.linear; the alignment blocks and the decoder's self-attention run
through this function instead, keeping the module (its parameters, initialisation and state-dict
keys) and its semantics.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geal.models.dropout import dropout
from geal.models.linear import linear


def multi_head_attention(attention: nn.MultiheadAttention, query: Tensor, key: Tensor, value: Tensor,
                         key_padding_mask: Optional[Tensor] = None) -> Tensor:
    """``attention(query, key, value, key_padding_mask=..., need_weights=False)[0]``.

    Args:
        attention: a batch-first nn.MultiheadAttention with a packed, biased in-projection and no
            bias_k / bias_v / add_zero_attn (how GEAL builds them).
        query: Tensor  # [B, T, D]
        key: Tensor  # [B, S, D]
        value: Tensor  # [B, S, D]
        key_padding_mask: BoolTensor  # [B, S], True on keys to ignore (every row keeps at least one),
            or None.

    Returns:
        Tensor  # [B, T, D], equal to the module's output up to float rounding; in training mode
        the attention weights get the module's dropout.
    """
    if not (attention.batch_first and attention._qkv_same_embed_dim and attention.in_proj_bias is not None
            and attention.bias_k is None and not attention.add_zero_attn):
        raise ValueError("multi_head_attention needs a batch-first nn.MultiheadAttention with a packed, biased "
                         "in-projection and no bias_k/bias_v/add_zero_attn")
    B, T, D = query.shape
    S = key.shape[1]
    H = attention.num_heads
    weight, bias = attention.in_proj_weight, attention.in_proj_bias
    if query is key and key is value:  # self-attention: one packed projection
        q, k, v = linear(query, weight, bias).chunk(3, dim=-1)
    elif key is value:
        q = linear(query, weight[:D], bias[:D])
        k, v = linear(key, weight[D:], bias[D:]).chunk(2, dim=-1)
    else:
        w_q, w_k, w_v = weight.chunk(3)
        b_q, b_k, b_v = bias.chunk(3)
        q, k, v = linear(query, w_q, b_q), linear(key, w_k, b_k), linear(value, w_v, b_v)
    q = q.reshape(B, T, H, D // H).transpose(1, 2)  # [B, H, T, dh]
    k = k.reshape(B, S, H, D // H).transpose(1, 2)
    v = v.reshape(B, S, H, D // H).transpose(1, 2)
    mask = None
    if key_padding_mask is not None:
        if key_padding_mask.shape != (B, S):
            raise ValueError(f"key_padding_mask must be [{B}, {S}], got {tuple(key_padding_mask.shape)}")
        if key_padding_mask.dtype != torch.bool:
            raise ValueError(f"key_padding_mask must be a bool tensor, got {key_padding_mask.dtype}")
        mask = ~key_padding_mask[:, None, None, :]  # True where a key takes part
    if attention.training and attention.dropout > 0:
        # SDPA's own math for training with dropout (it has no fused CPU kernel for it), with
        # geal.models.dropout's masks instead of its bernoulli_
        scores = q @ k.transpose(-2, -1) * (D // H) ** -0.5
        if mask is not None:
            scores = scores.masked_fill(~mask, float("-inf"))
        out = dropout(scores.softmax(dim=-1), attention.dropout) @ v
    else:
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    out = out.transpose(1, 2).reshape(B, T, D)
    return linear(out, attention.out_proj.weight, attention.out_proj.bias)
