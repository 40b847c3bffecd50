"""geal.metrics: AUC, aIoU, SIM, MAE (SPEC §6) on hand-computed cases, against scikit-learn, and the
tables with their one-class rule."""
import json
import math

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score

from geal.metrics import IOU_THRESHOLDS, batch_metrics, evaluate, sample_metrics, to_markdown


def test_hand_computed_case():
    pred = np.array([0.9, 0.6, 0.3, 0.1])
    gt = np.array([1.0, 0.2, 0.7, 0.0])  # Gb = [1, 0, 1, 0]
    m = sample_metrics(pred, gt)
    # Positive scores 0.9, 0.3; negative 0.6, 0.1: pairs won 0.9>0.6, 0.9>0.1, 0.3>0.1 -> 3 of 4.
    assert m["auc"] == pytest.approx(0.75)
    # aIoU by hand over the 20 thresholds.
    ious = []
    for t in np.linspace(0, 1, 20):
        p = pred >= t
        g = gt >= 0.5
        ious.append((p & g).sum() / (p | g).sum())
    assert m["aiou"] == pytest.approx(np.mean(ious))
    # SIM: both sums are 1.9, so SIM = sum(min(P, G)) / 1.9 = (0.9 + 0.2 + 0.3 + 0) / 1.9.
    assert m["sim"] == pytest.approx(1.4 / 1.9, rel=1e-9)
    assert m["mae"] == pytest.approx((0.1 + 0.4 + 0.4 + 0.1) / 4)


def test_ties_count_half():
    pred = np.array([0.5, 0.5, 0.5, 0.5])
    gt = np.array([1.0, 0.0, 1.0, 0.0])
    assert sample_metrics(pred, gt)["auc"] == pytest.approx(0.5)
    pred = np.array([0.8, 0.5, 0.5, 0.1])  # positive 0.8, 0.5; negative 0.5, 0.1
    gt = np.array([1.0, 1.0, 0.0, 0.0])
    assert sample_metrics(pred, gt)["auc"] == pytest.approx((1 + 1 + 0.5 + 1) / 4)


def test_perfect_and_worst_predictions():
    gt = np.array([0.0, 0.2, 0.8, 1.0])
    perfect = sample_metrics(gt, gt)
    assert perfect["auc"] == 1.0 and perfect["mae"] == 0.0 and perfect["sim"] == pytest.approx(1.0)
    assert sample_metrics(1 - gt, gt)["auc"] == 0.0


@pytest.mark.parametrize("seed", range(12))
def test_auc_agrees_with_sklearn_on_random_cases_with_ties(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 400))
    levels = int(rng.integers(2, 12))  # few distinct scores -> many ties
    pred = rng.integers(0, levels, size=n) / (levels - 1)
    gt = rng.random(n) ** rng.uniform(0.3, 3)
    gb = gt >= 0.5
    m = sample_metrics(pred, gt)
    if gb.all() or not gb.any():
        assert m["auc"] is None
    else:
        assert m["auc"] == pytest.approx(roc_auc_score(gb, pred), abs=1e-12)


def test_batch_agrees_with_per_sample_and_sklearn():
    rng = np.random.default_rng(0)
    preds = np.round(rng.random((300, 64)), 1)  # ties
    gts = rng.random((300, 64))
    gts[:5] = 0.1  # one-class rows
    gts[5:8] = 0.9
    batch = batch_metrics(preds, gts)
    for i in range(300):
        single = sample_metrics(preds[i], gts[i])
        for name in ("aiou", "sim", "mae"):
            assert batch[name][i] == pytest.approx(single[name], abs=1e-12)
        if i < 8:
            assert single["auc"] is None and math.isnan(batch["auc"][i])
        else:
            assert batch["auc"][i] == pytest.approx(roc_auc_score(gts[i] >= 0.5, preds[i]), abs=1e-12)


def test_one_class_sample_has_no_auc_and_finite_others():
    pred = np.array([0.1, 0.2, 0.3])
    for gt in (np.zeros(3), np.ones(3), np.full(3, 0.49)):
        m = sample_metrics(pred, gt)
        assert m["auc"] is None
        assert all(math.isfinite(m[k]) for k in ("aiou", "sim", "mae"))
    # All-negative truth and an all-zero prediction: SIM is 0 (the 1e-12 keeps it finite), aIoU counts
    # every threshold where both sets are empty as 1 (only t = 0 selects all points: IoU 0 there).
    m = sample_metrics(np.zeros(4), np.zeros(4))
    assert m["sim"] == 0.0 and m["mae"] == 0.0
    assert m["aiou"] == pytest.approx(19 / 20)
    assert len(IOU_THRESHOLDS) == 20 and IOU_THRESHOLDS[0] == 0 and IOU_THRESHOLDS[-1] == 1


def test_evaluate_tables_and_one_class_rule():
    preds = [np.array([0.9, 0.1, 0.8, 0.2]), np.array([0.2, 0.9, 0.1, 0.3]), np.array([0.5, 0.4, 0.3]),
             torch.tensor([0.3, 0.3])]
    gts = [np.array([1.0, 0.0, 1.0, 0.0]), np.array([1.0, 0.0, 1.0, 0.0]), np.zeros(3), torch.tensor([1.0, 0.0])]
    result = evaluate(preds, gts, ["mug", "mug", "bed", "bed"], ["grasp", "pour", "grasp", "sit"], return_samples=True)
    singles = [sample_metrics(p, g) for p, g in zip(preds, gts)]
    overall = result["overall"]
    assert overall["count"] == 4 and overall["auc_count"] == 3 and overall["one_class"] == 1
    # AUC averages the 3 defined samples; the others average all 4.
    assert overall["auc"] == pytest.approx(np.mean([singles[i]["auc"] for i in (0, 1, 3)]))
    for name in ("aiou", "sim", "mae"):
        assert overall[name] == pytest.approx(np.mean([s[name] for s in singles]))
    assert result["per_class"]["mug"]["auc"] == pytest.approx((1.0 + 0.0) / 2)
    assert result["per_class"]["bed"]["auc"] == pytest.approx(0.5)  # only the two-point sample has one
    assert result["per_affordance"]["grasp"]["auc"] == pytest.approx(1.0)
    assert result["per_affordance"]["grasp"]["one_class"] == 1
    assert result["samples"]["auc"][2] is None
    assert list(result["per_class"]) == ["bed", "mug"]
    text = json.dumps(result, allow_nan=False)  # JSON-serialisable, no NaN anywhere
    assert "NaN" not in text


def test_evaluate_group_without_any_auc_is_none_not_nan():
    result = evaluate([np.array([0.2, 0.7])], [np.array([0.0, 0.1])], ["vase"], ["pour"])
    assert result["overall"]["auc"] is None and result["per_class"]["vase"]["auc"] is None
    json.dumps(result, allow_nan=False)
    md = to_markdown(result)
    assert "| vase | 1 | — |" in md


def test_evaluate_many_samples_of_mixed_lengths_matches_loop():
    rng = np.random.default_rng(1)
    preds, gts = [], []
    for i in range(200):
        n = [2048, 1536, 2098][i % 3]
        preds.append(rng.random(n).astype(np.float32))
        gts.append((rng.random(n) > 0.7).astype(np.float32))
    result = evaluate(preds, gts, ["a"] * 200, ["x", "y"] * 100, return_samples=True)
    aucs = [roc_auc_score(g >= 0.5, p) for p, g in zip(preds, gts)]
    assert result["overall"]["auc"] == pytest.approx(np.mean(aucs), abs=1e-10)
    np.testing.assert_allclose(result["samples"]["auc"], aucs, atol=1e-10)


def test_to_markdown_has_the_three_tables():
    result = evaluate([np.array([0.9, 0.1])], [np.array([1.0, 0.0])], ["mug"], ["grasp"])
    md = to_markdown(result, title="clean")
    assert md.startswith("## clean")
    for heading in ("**Overall**", "**Per object class**", "**Per affordance**"):
        assert heading in md
    assert "| all | 1 | 100.0 |" in md and "| mug |" in md and "| grasp |" in md


@pytest.mark.parametrize(
    "pred, gt, message",
    [
        (np.array([0.1, np.nan]), np.array([0.0, 1.0]), "NaN"),
        (np.array([-2.0, 3.0]), np.array([0.0, 1.0]), r"\[0, 1\]"),
        (np.array([0.1, 0.2]), np.array([0.0, 1.0, 1.0]), "same length"),
        (np.array([]), np.array([]), "empty"),
        (np.zeros((2, 2)), np.zeros((2, 2)), "1-D"),
    ],
)
def test_bad_input(pred, gt, message):
    with pytest.raises(ValueError, match=message):
        sample_metrics(pred, gt)


def test_evaluate_bad_input():
    with pytest.raises(ValueError, match="object_classes has 1 entries"):
        evaluate([np.zeros(2), np.zeros(2)], [np.zeros(2), np.zeros(2)], ["a"], ["x", "y"])
    with pytest.raises(ValueError, match="at least one sample"):
        evaluate([], [], [], [])
