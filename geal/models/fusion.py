"""Granularity-adaptive fusion (GAFM): noisy-gated soft weights over feature levels, and the
text-conditioned alignment block that runs before (3D, per scale) or after (2D) the fusion."""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geal.models.attention import multi_head_attention
from geal.models.dropout import Dropout
from geal.models.linear import Linear


class GranularityGate(nn.Module):
    """Soft weights over m feature levels: W = softmax(GAP(concat levels) W_g + sigma * eps).

    sigma = softplus(GAP(concat levels) W_noise) + min_noise and eps ~ N(0, 1) in training only.
    W_g and W_noise start at zero, so the weights start uniform (1/m each) at inference.
    """

    def __init__(self, dim: int, num_levels: int = 3, min_noise: float = 0.01):
        super().__init__()
        self.num_levels = num_levels
        self.min_noise = min_noise
        self.gate = Linear(dim * num_levels, num_levels)
        self.noise = Linear(dim * num_levels, num_levels)
        for layer in (self.gate, self.noise):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, levels: Sequence[Tensor]) -> Tensor:
        """
        Args:
            levels: m tensors [B, M_l, D] (token/point-major; M_l may differ).

        Returns:
            Tensor  # [B, m] weights summing to 1.
        """
        if len(levels) != self.num_levels:
            raise ValueError(f"expected {self.num_levels} levels, got {len(levels)}")
        return self.from_pooled([level.mean(dim=1) for level in levels])  # GAP

    def from_pooled(self, pooled: Sequence[Tensor]) -> Tensor:
        """The weights from the levels' global average pools (for callers that pool without
        materialising the levels, e.g. geal.models.point_ops.interpolation_column_weights).

        Args:
            pooled: m tensors [B, D], the mean of each level over its tokens/points.

        Returns:
            Tensor  # [B, m] weights summing to 1.
        """
        if len(pooled) != self.num_levels:
            raise ValueError(f"expected {self.num_levels} pooled levels, got {len(pooled)}")
        pooled = torch.cat(list(pooled), dim=-1)  # [B, m*D]
        logits = self.gate(pooled)
        if self.training:
            sigma = F.softplus(self.noise(pooled)) + self.min_noise
            logits = logits + sigma * torch.randn_like(logits)
        return logits.softmax(dim=-1)


class GAFM(nn.Module):
    """fused = sum_i w_i f_i over levels that share one grid (or point set)."""

    def __init__(self, dim: int, num_levels: int = 3, min_noise: float = 0.01):
        super().__init__()
        self.gate = GranularityGate(dim, num_levels, min_noise)

    def forward(self, levels: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        """levels: m tensors [B, M, D] -> (fused [B, M, D], weights [B, m])."""
        weights = self.gate(levels)
        stacked = torch.stack(list(levels), dim=1)  # [B, m, M, D]
        return (weights[:, :, None, None] * stacked).sum(dim=1), weights


class TokenChannelMixer(nn.Module):
    """MLP-mixer block over text tokens: token mixing along the (fixed-length) token axis, then
    channel mixing; padded tokens are zeroed before and after so they carry nothing."""

    def __init__(self, num_tokens: int, dim: int, token_hidden: int, channel_hidden: int, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.token_mlp = nn.Sequential(Linear(num_tokens, token_hidden), nn.GELU(), Dropout(dropout),
                                       Linear(token_hidden, num_tokens))
        self.norm2 = nn.LayerNorm(dim)
        self.channel_mlp = nn.Sequential(Linear(dim, channel_hidden), nn.GELU(), Dropout(dropout),
                                         Linear(channel_hidden, dim))

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        """x [B, T, D], mask [B, T] bool -> [B, T, D]."""
        keep = mask.unsqueeze(-1).to(x.dtype)
        y = self.norm1(x) * keep
        x = x + self.token_mlp(y.transpose(1, 2)).transpose(1, 2) * keep
        x = x + self.channel_mlp(self.norm2(x)) * keep
        return x


class TextVisualAlignment(nn.Module):
    """Text-conditioned alignment of visual features.

    1. text queries attend to the visual features (multi-head cross-attention),
    2. a token/channel MLP mixer refines the text tokens,
    3. visual features query the refined text back (cross-attention), then an FFN (D -> ffn -> D).
    Post-norm residual blocks throughout.
    """

    def __init__(self, dim: int = 512, heads: int = 4, ffn_dim: int = 2048, num_tokens: int = 40,
                 token_hidden: int = 64, channel_hidden: int = 1024, dropout: float = 0.1):
        super().__init__()
        self.text_to_visual = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm_text = nn.LayerNorm(dim)
        self.mixer = TokenChannelMixer(num_tokens, dim, token_hidden, channel_hidden, dropout)
        self.visual_to_text = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm_visual = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(Linear(dim, ffn_dim), nn.GELU(), Dropout(dropout), Linear(ffn_dim, dim))
        self.norm_ffn = nn.LayerNorm(dim)
        self.dropout = Dropout(dropout)

    def forward(self, text: Tensor, text_mask: Tensor, visual: Tensor) -> Tensor:
        """
        Args:
            text: Tensor  # [B, T, D]
            text_mask: BoolTensor  # [B, T], True on valid tokens (at least one per row)
            visual: Tensor  # [B, M, D]

        Returns:
            Tensor  # [B, M, D] text-aligned visual features.
        """
        attended = multi_head_attention(self.text_to_visual, text, visual, visual)
        t = self.norm_text(text + self.dropout(attended)) * text_mask.unsqueeze(-1).to(text.dtype)
        t = self.mixer(t, text_mask)
        back = multi_head_attention(self.visual_to_text, visual, t, t, key_padding_mask=~text_mask)
        v = self.norm_visual(visual + self.dropout(back))
        return self.norm_ffn(v + self.dropout(self.ffn(v)))
