"""Transformer decoder whose decoded text tokens act as dynamic kernels over visual features."""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class DynamicKernelDecoder(nn.Module):
    """Text tokens (queries) decode over the enhanced visual features (memory); each decoded token
    h_t is a kernel, and the score of a visual element f is sigmoid(mean_t over valid tokens of h_t.f).

    The dot product is divided by sqrt(D) so that unit-variance features start near logit 0 rather
    than saturating the sigmoid (a fixed rescaling; the decoder can learn any scale).
    """

    def __init__(self, dim: int = 512, heads: int = 4, ffn_dim: int = 2048, num_layers: int = 1,
                 dropout: float = 0.1):
        super().__init__()
        layer = nn.TransformerDecoderLayer(dim, heads, ffn_dim, dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers)
        self.scale = 1.0 / math.sqrt(dim)

    def forward(self, text: Tensor, text_mask: Tensor, visual: Tensor) -> Tensor:
        """
        Args:
            text: Tensor  # [B, T, D] query tokens
            text_mask: BoolTensor  # [B, T], True on valid tokens
            visual: Tensor  # [B, M, D]

        Returns:
            Tensor  # [B, M] logits; apply sigmoid for probabilities.
        """
        kernels = self.decoder(text, visual, tgt_key_padding_mask=~text_mask)  # [B, T, D]
        per_token = torch.einsum("btd,bmd->bmt", kernels, visual) * self.scale  # [B, M, T]
        valid = text_mask.unsqueeze(1).to(per_token.dtype)
        return (per_token * valid).sum(-1) / valid.sum(-1).clamp_min(1.0)
