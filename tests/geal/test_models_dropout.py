"""geal.models.dropout: F.dropout's semantics with integer-drawn masks, used by every GEAL dropout."""
import math

import pytest
import torch
from torch import nn

from geal.models import GEAL
from geal.models.dropout import Dropout, dropout
from tests.geal.test_models_geal import CLASSES, QUESTIONS, cloud, tiny_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_keeps_each_element_with_probability_one_minus_p_and_rescales_it(p):
    torch.manual_seed(0)
    x = torch.rand(200_000) + 0.5  # no zeros: a zero output means dropped
    y = dropout(x, p)
    kept = y != 0
    n = x.numel()
    # the kept share within 5 binomial standard deviations of 1 - p
    assert abs(kept.double().mean().item() - (1 - p)) < 5 * math.sqrt(p * (1 - p) / n)
    assert torch.allclose(y[kept], x[kept] / (1 - p), rtol=1e-6)
    # the gradient is the same mask and scale
    x.requires_grad_(True)
    torch.manual_seed(1)
    y = dropout(x, p)
    (grad,) = torch.autograd.grad(y, x, torch.ones_like(y))
    assert torch.equal(grad != 0, y != 0)
    assert torch.allclose(grad[y != 0], torch.full_like(grad[y != 0], 1 / (1 - p)))


def test_edge_probabilities_eval_mode_and_errors():
    x = torch.randn(4, 5)
    assert dropout(x, 0.3, training=False) is x and dropout(x, 0.0) is x
    assert torch.equal(dropout(x, 1.0), torch.zeros_like(x))
    for p in (-0.1, 1.5):
        with pytest.raises(ValueError, match="dropout probability p"):
            dropout(x, p)
    module = Dropout(0.25)
    assert isinstance(module, nn.Dropout) and module.p == 0.25
    module.eval()
    assert module(x) is x


def test_masks_repeat_with_the_seed_and_not_with_the_thread_count():
    x = torch.randn(64, 256)
    masks = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(7)
        masks.append(dropout(x, 0.2) != 0)
    torch.set_num_threads(1)
    assert torch.equal(masks[0], masks[1])
    assert not torch.equal(masks[0], dropout(x, 0.2) != 0)  # the next draw differs


def test_a_training_step_of_geal_draws_no_bernoulli_masks():
    from torch.profiler import ProfilerActivity, profile

    torch.manual_seed(0)
    model = GEAL(tiny_config(dropout=0.1))
    stock = [name for name, m in model.named_modules()
             if type(m) is nn.Dropout and not name.startswith(("backbone.", "text_encoder."))]
    # GEAL's own modules (the pretrained backbone and text encoder keep theirs; frozen, they do not train)
    assert stock == [], f"modules with torch's dropout: {stock}"
    model.set_stage(2)
    model.train()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        out = model(cloud(), QUESTIONS, CLASSES)
        out["score3d"].sum().backward()
    names = {event.key for event in prof.key_averages()}
    assert "aten::bernoulli_" not in names and "aten::random_" in names
