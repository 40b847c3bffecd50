"""Losses of GEAL (SPEC §4): focal BCE + soft Dice on soft targets, and the consistency MSE."""
from __future__ import annotations

from torch import Tensor


def _check_pair(pred: Tensor, target: Tensor) -> None:
    if pred.shape != target.shape:
        raise ValueError(f"pred and target must have the same shape, got {tuple(pred.shape)} and {tuple(target.shape)}")
    if pred.dim() < 1 or pred.shape[0] == 0:
        raise ValueError("pred must have a non-empty batch dimension")


def focal_bce(pred: Tensor, target: Tensor, gamma: float = 2.0, alpha: float = 0.25, eps: float = 1e-6) -> Tensor:
    """Focal binary cross-entropy on probabilities and soft targets, averaged over every element.

    loss = -alpha_t (1 - p_t)^gamma [t log p + (1 - t) log(1 - p)],
    p_t = p t + (1 - p)(1 - t), alpha_t = alpha t + (1 - alpha)(1 - t).
    """
    _check_pair(pred, target)
    p = pred.clamp(eps, 1.0 - eps)
    t = target.to(p.dtype)
    bce = -(t * p.log() + (1.0 - t) * (1.0 - p).log())
    p_t = p * t + (1.0 - p) * (1.0 - t)
    alpha_t = alpha * t + (1.0 - alpha) * (1.0 - t)
    return (alpha_t * (1.0 - p_t).pow(gamma) * bce).mean()


def soft_dice(pred: Tensor, target: Tensor, smooth: float = 1.0) -> Tensor:
    """Soft Dice loss of the positive and the negative class, per sample (dim 0), averaged.

    Returns dice_pos + dice_neg with dice = 1 - (2 sum(p t) + s) / (sum p + sum t + s); the
    negative term (on 1-p, 1-t) keeps all-negative samples informative. A sample whose target is
    all zero (a negative question, geal.data.negatives) gets no positive term: it would be
    1 - s / (sum p + s), which is near 1 unless the probabilities summed over the whole cloud stay
    under s, and in training it drove every probability to 0 (validation aIoU 1%). Samples with
    any positive target are scored exactly as before.
    """
    _check_pair(pred, target)
    p = pred.flatten(1)
    t = target.to(p.dtype).flatten(1)

    def dice(a: Tensor, b: Tensor) -> Tensor:
        return 1.0 - (2.0 * (a * b).sum(1) + smooth) / (a.sum(1) + b.sum(1) + smooth)

    # x 1 is exact, so the samples with a positive target keep their bits (and their gradients)
    positive = dice(p, t) * (t.amax(1) > 0).to(p.dtype)
    return (positive + dice(1.0 - p, 1.0 - t)).mean()


def affordance_loss(pred_prob: Tensor, target: Tensor, dice_weight: float = 3.0) -> Tensor:
    """Per-branch loss: focal BCE (gamma 2, alpha 0.25) + 3 x (positive + negative soft Dice).

    Args:
        pred_prob: Tensor  # [B, ...] probabilities in [0, 1] (score3d [B, N] or score2d [B, V, H, W])
        target: Tensor  # same shape, soft ground truth in [0, 1]

    Returns:
        scalar Tensor.
    """
    _check_pair(pred_prob, target)
    return focal_bce(pred_prob, target) + dice_weight * soft_dice(pred_prob, target)


def consistency_loss(a: Tensor, b: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean squared error between two feature tensors, optionally over masked positions only.

    Args:
        a, b: Tensor  # same shape [..., C, H, W] or any
        mask: optional Tensor broadcastable to a (1 where the positions count).

    Returns:
        scalar; 0 (not NaN) when no position counts: empty inputs, or a mask of zeros.
    """
    if a.shape != b.shape:
        raise ValueError(f"consistency_loss needs equal shapes, got {tuple(a.shape)} and {tuple(b.shape)}")
    sq = (a - b) ** 2
    if mask is None:
        return sq.sum() / max(sq.numel(), 1)
    m = mask.to(sq.dtype).expand_as(sq)
    return (sq * m).sum() / m.sum().clamp_min(1.0)
