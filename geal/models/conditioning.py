"""Sentence-level question conditioning (an option, GEALConfig.sentence_conditioning): one
embedding per question, used as a FiLM of the 3D (or 2D) branch's enhanced features and as an
extra kernel of the decoder.

Why it was tried: in the paper's layout the question reaches the scores only through token-level
attention (the alignment's cross-attention and the decoder's token kernels, averaged over every
token); the affordance is one or two tokens of a dozen ("Where would you *grasp* this mug?"). The
sentence embedding the text encoder was trained to produce (MiniLM: the mean of its valid token
features) separates geal-synth's affordances perfectly (nearest centroid, Question0 against
Question1..14), so it is the cleanest question signal available.

What it did: nothing measurable yet. In 6-epoch trainings of the quickstart model both layouts
stay question-blind (benchmarks/results/question_conditioning_diagnosis.md), so the option is off by
default and kept for the longer trainings that the diagnosis calls for.
"""
from __future__ import annotations

from torch import Tensor, nn

from geal.models.linear import Linear


class SentenceEmbedding(nn.Module):
    """Mean of the valid token features (the sentence-transformer pooling), projected to ``out_dim``
    and layer-normed.

    Args:
        in_dim: width of the transformer's token features (384 for MiniLM).
        out_dim: width of the model's feature space.
    """

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.proj = Linear(in_dim, out_dim)
        self.norm = nn.LayerNorm(out_dim)

    def forward(self, hidden: Tensor, mask: Tensor) -> Tensor:
        """
        Args:
            hidden: Tensor  # [B, T, H] token features (padding rows are ignored)
            mask: BoolTensor  # [B, T], True on valid tokens (at least one per row)

        Returns:
            Tensor  # [B, out_dim]
        """
        keep = mask.unsqueeze(-1).to(hidden.dtype)
        pooled = (hidden * keep).sum(1) / keep.sum(1).clamp_min(1.0)
        return self.norm(self.proj(pooled))


class FiLM(nn.Module):
    """LayerNorm(features * (1 + gamma(s)) + beta(s)), gamma and beta linear in the sentence
    embedding s.

    Zero-initialised, so a new model starts as the unconditioned one and learns how much the
    question should modulate each channel. The LayerNorm keeps the modulated features at the scale
    the decoder's dot products expect: Adam moves every weight of the 512-wide map by about the
    learning rate per step, in one direction for all points, so an unnormalised result outgrows
    the features' scale.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.to_scale_shift = Linear(dim, 2 * dim)
        nn.init.zeros_(self.to_scale_shift.weight)
        nn.init.zeros_(self.to_scale_shift.bias)
        self.norm = nn.LayerNorm(dim)

    def forward(self, features: Tensor, sentence: Tensor) -> Tensor:
        """
        Args:
            features: Tensor  # [B, M, D]
            sentence: Tensor  # [B, D]

        Returns:
            Tensor  # [B, M, D]
        """
        scale, shift = self.to_scale_shift(sentence).unsqueeze(1).chunk(2, dim=-1)
        return self.norm(features * (1.0 + scale) + shift)
