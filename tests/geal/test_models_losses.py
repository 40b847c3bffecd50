"""Focal BCE + Dice on soft targets and the consistency MSE."""
import pytest
import torch

from geal.models.losses import affordance_loss, consistency_loss, focal_bce, soft_dice


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_focal_bce_matches_its_formula():
    p = torch.tensor([[0.9, 0.2, 0.5]])
    t = torch.tensor([[1.0, 0.0, 0.3]])
    bce = -(t * p.log() + (1 - t) * (1 - p).log())
    pt = p * t + (1 - p) * (1 - t)
    at = 0.25 * t + 0.75 * (1 - t)
    assert torch.allclose(focal_bce(p, t), (at * (1 - pt) ** 2 * bce).mean())


def test_dice_perfect_and_worst():
    t = torch.tensor([[1.0, 0.0, 1.0, 0.0]])
    assert float(soft_dice(t, t)) < 1e-6
    assert float(soft_dice(1 - t, t)) > 1.5
    # all-negative sample: the negative Dice still rewards predicting zeros
    z = torch.zeros(1, 4)
    assert float(soft_dice(z, z)) < 1e-6 and float(soft_dice(torch.full((1, 4), 0.9), z)) > 0.5


def test_dice_of_an_all_zero_target_has_no_positive_term():
    # A negative question's target is all zero: its positive Dice would be 1 - 1 / (sum p + 1), near 1
    # for any map whose probabilities sum over 1, so it is left out and only the negative Dice scores it.
    z = torch.zeros(1, 2048)
    small = torch.full((1, 2048), 0.01)
    neg_only = 1 - (2 * (1 - small).sum() + 1) / ((1 - small).sum() + 2048 + 1)
    assert torch.allclose(soft_dice(small, z), neg_only)
    # in a mixed batch the positive sample is scored exactly as alone, and the batch mean keeps B
    t = (torch.rand(1, 2048) > 0.9).float()
    p = torch.rand(1, 2048)
    both = soft_dice(torch.cat([p, small]), torch.cat([t, z]))
    assert torch.allclose(both, (soft_dice(p, t) + neg_only) / 2)


def test_affordance_loss_combines_and_backpropagates():
    t = torch.rand(3, 50)
    p = torch.rand(3, 50, requires_grad=True)
    loss = affordance_loss(p, t)
    assert torch.allclose(loss, focal_bce(p, t) + 3 * soft_dice(p, t))
    loss.backward()
    assert torch.isfinite(p.grad).all()
    # saturated predictions stay finite
    assert torch.isfinite(affordance_loss(torch.tensor([[0.0, 1.0]]), torch.tensor([[1.0, 0.0]])))
    # works on 2D score maps too
    assert affordance_loss(torch.rand(2, 12, 8, 8), torch.rand(2, 12, 8, 8)).dim() == 0


def test_consistency_loss_and_mask():
    a, b = torch.zeros(2, 3, 4, 4), torch.ones(2, 3, 4, 4)
    assert float(consistency_loss(a, b)) == 1.0
    mask = torch.zeros(2, 1, 4, 4)
    mask[..., 0, 0] = 1
    b2 = b.clone()
    b2[..., 1:, :] = 10.0
    assert float(consistency_loss(a, b2, mask)) == 1.0
    # nothing to compare (no covered pixel in CAM): 0, not NaN, with or without a mask
    assert float(consistency_loss(torch.empty(0, 4), torch.empty(0, 4))) == 0.0
    assert float(consistency_loss(a, b2, torch.zeros_like(mask))) == 0.0


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="same shape"):
        affordance_loss(torch.rand(2, 5), torch.rand(2, 6))
    with pytest.raises(ValueError, match="equal shapes"):
        consistency_loss(torch.rand(2), torch.rand(3))
