"""Transformer decoder whose decoded text tokens act as dynamic kernels over visual features."""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor, nn


class DynamicKernelDecoder(nn.Module):
    """Text tokens (queries) decode over the enhanced visual features (memory); each decoded token
    h_t is a kernel, and the score of a visual element f is sigmoid(mean_t over valid tokens of h_t.f).

    The dot product is divided by sqrt(D) so that unit-variance features start near logit 0 rather
    than saturating the sigmoid (a fixed rescaling; the decoder can learn any scale).
    """

    def __init__(self, dim: int = 512, heads: int = 4, ffn_dim: int = 2048, num_layers: int = 1,
                 dropout: float = 0.1, sentence_kernel: bool = False):
        super().__init__()
        layer = nn.TransformerDecoderLayer(dim, heads, ffn_dim, dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers)
        self.scale = 1.0 / math.sqrt(dim)
        # A kernel straight from the question's sentence embedding, added to the tokens' mean
        # kernel (geal.models.conditioning explains why the token kernels alone average it away).
        # Zero-initialised, so it starts with no say; the sum of the two kernels is layer-normed,
        # so its norm stays that of one decoded token whatever Adam does to the sentence map
        # (a randomly initialised, unnormalised one saturated the sigmoid within a few dozen steps).
        self.sentence_kernel = self.kernel_norm = None
        if sentence_kernel:
            self.sentence_kernel = nn.Linear(dim, dim)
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
        kernels = self.decoder(text, visual, tgt_key_padding_mask=~text_mask)  # [B, T, D]
        # mean over valid tokens of (h_t . f) == (mean of valid h_t) . f: one kernel per sample
        valid = text_mask.unsqueeze(-1).to(kernels.dtype)
        kernel = (kernels * valid).sum(1) / valid.sum(1).clamp_min(1.0)  # [B, D]
        if self.sentence_kernel is not None:
            if sentence is None:
                raise ValueError("this decoder has a sentence kernel: pass sentence [B, D]")
            kernel = self.kernel_norm(kernel + self.sentence_kernel(sentence))
        return torch.einsum("bd,bmd->bm", kernel, visual) * self.scale
