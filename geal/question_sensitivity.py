"""Does a model read its question? Two figures on the objects that carry several affordances.

For every test object with two or more affordances, the model is asked each of the object's own
questions (Question0 of each pair) on the same cloud:

- ``median_correlation``: the Pearson correlation between the score maps of two different questions
  on one object, median over all such pairs of questions. A model that ignores its question gives one
  map per object (correlation 1); a model that reads it gives different maps for different parts.
- ``own_auc`` against ``other_auc``: the AUC of the map asked with an affordance's own question
  against that affordance's mask, and the mean AUC against the same mask of the maps asked with the
  object's *other* questions. A question-blind model scores the same either way; the gap
  ``own_minus_other`` is how much the question is worth.

Any predictor works: a GEAL model, or a question-blind baseline of :mod:`geal.baselines` (whose gap is
0 by construction, a check of the figure itself).
"""
from __future__ import annotations

from collections import defaultdict
from typing import Callable

import numpy as np
import torch

from geal.metrics import sample_metrics

# predictor(points [B, N, 3], questions, object_classes, affordances) -> scores [B, N] in [0, 1]
Predictor = Callable[[torch.Tensor, list, list, list], torch.Tensor]


def objects_with_several_affordances(dataset) -> dict:
    """shape_id -> list of dataset indices, for the objects of ``dataset`` asked about >= 2 affordances."""
    by_shape = defaultdict(list)
    for index, (shape_id, _cls, _aff, _mask) in enumerate(dataset.entries):
        by_shape[shape_id].append(index)
    return {shape: indices for shape, indices in by_shape.items() if len(indices) >= 2}


def question_sensitivity(predictor: Predictor, dataset, max_objects: int = 0) -> dict:
    """The question-conditioning figures of ``predictor`` on ``dataset`` (see the module doc).

    Args:
        predictor: callable (points [B, N, 3], questions, object_classes, affordances) -> [B, N].
        dataset: an :class:`geal.data.AffordanceDataset` opened with training=False (Question0).
        max_objects: score only the first N qualifying objects (0 = all).

    Returns:
        dict with "objects", "question_pairs", "median_correlation", "min_correlation",
        "own_auc", "other_auc", "own_minus_other" (AUC as fractions), "auc_pairs" (own/other pairs
        with a defined AUC) and "per_affordance" {affordance: {"own_auc", "other_auc", "count"}}.

    Raises:
        ValueError: no object of the dataset carries two or more affordances.
    """
    groups = objects_with_several_affordances(dataset)
    if not groups:
        raise ValueError("question_sensitivity needs objects with two or more affordances; the dataset has none")
    shapes = sorted(groups)
    if max_objects > 0:
        shapes = shapes[:max_objects]
    correlations, own, other = [], [], []
    per_affordance = defaultdict(lambda: {"own": [], "other": []})
    for shape in shapes:
        samples = [dataset[i] for i in groups[shape]]
        points = torch.stack([s["points"] for s in samples])
        with torch.inference_mode():
            scores = predictor(points, [s["question"] for s in samples], [s["object_class"] for s in samples],
                               [s["affordance"] for s in samples])
        scores = scores.detach().float().cpu().numpy().astype(np.float64)
        k = len(samples)
        for a in range(k):
            for b in range(a + 1, k):
                correlations.append(_pearson(scores[a], scores[b]))
        for a in range(k):
            mask = samples[a]["mask"].numpy()
            own_auc = sample_metrics(scores[a], mask)["auc"]
            if own_auc is None:
                continue
            others = [sample_metrics(scores[b], mask)["auc"] for b in range(k) if b != a]
            other_auc = float(np.mean(others))
            own.append(own_auc)
            other.append(other_auc)
            per_affordance[samples[a]["affordance"]]["own"].append(own_auc)
            per_affordance[samples[a]["affordance"]]["other"].append(other_auc)
    correlations = np.asarray(correlations)
    return {
        "objects": len(shapes),
        "question_pairs": int(correlations.size),
        "median_correlation": float(np.median(correlations)),
        "min_correlation": float(correlations.min()),
        "auc_pairs": len(own),
        "own_auc": float(np.mean(own)) if own else None,
        "other_auc": float(np.mean(other)) if other else None,
        "own_minus_other": float(np.mean(own) - np.mean(other)) if own else None,
        "per_affordance": {aff: {"own_auc": float(np.mean(v["own"])), "other_auc": float(np.mean(v["other"])),
                                 "count": len(v["own"])} for aff, v in sorted(per_affordance.items())},
    }


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation; two maps of which one is constant count as correlation 1 when both are
    constant (the same map) and 0 otherwise (one varies, the other carries no pattern to share)."""
    sa, sb = a.std(), b.std()
    if sa < 1e-12 or sb < 1e-12:
        return 1.0 if (sa < 1e-12 and sb < 1e-12) else 0.0
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def model_predictor(model, mode: str = "3d") -> Predictor:
    """A :data:`Predictor` of a GEAL model (eval mode, the 3D branch unless ``mode="2d"``)."""
    from geal.evaluate import predict_batch

    model.eval()

    def predict(points, questions, object_classes, _affordances):
        return predict_batch(model, points, questions, object_classes, mode)

    return predict


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def mask_predictor(dataset) -> Predictor:
    """A :data:`Predictor` that answers every question with the object's own mask for its affordance.

    The ceiling of both figures on ``dataset``: its own-question AUC is 100%, its correlation between
    questions is how much the object's masks themselves overlap, and its other-question AUC how well
    one affordance's mask finds another's part. A model's figures mean most beside these.

    Args:
        dataset: the dataset that question_sensitivity will score (its samples' clouds identify the
            objects: a cloud is matched to its object by its exact values).
    """
    masks, owner = {}, {}
    for i in range(len(dataset)):
        sample = dataset[i]
        key = sample["points"].numpy().tobytes()
        if owner.setdefault(key, sample["shape_id"]) != sample["shape_id"]:
            owner[key] = None  # two objects share one cloud: their masks cannot be told apart
        masks[(sample["shape_id"], sample["affordance"])] = sample["mask"].float()

    def predict(points, _questions, _object_classes, affordances):
        out = []
        for cloud, affordance in zip(points, affordances):
            shape = owner.get(cloud.numpy().tobytes())
            if shape is None or (shape, affordance) not in masks:
                raise ValueError(f"mask_predictor: no mask of {affordance!r} for this cloud in the dataset it was built on")
            out.append(masks[(shape, affordance)])
        return torch.stack(out)

    return predict


def sensitivity_markdown(results: dict, title: str = "Question conditioning") -> str:
    """A markdown table of ``question_sensitivity`` results, one row per name of ``results``; the title
    gives the objects and pairs they were scored on (the first result's: every row uses the same)."""
    first = next(iter(results.values()))
    lines = [f"**{title}** ({first['objects']} objects, {first['question_pairs']} question pairs, "
             f"{first['auc_pairs']} own/other AUC pairs)", "",
             "| predictor | median corr. between questions | min corr. | own-question AUC % | other-question AUC % | gap |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['median_correlation']:.3f} | {r['min_correlation']:.3f} | {_pct(r['own_auc'])} | "
                     f"{_pct(r['other_auc'])} | {_pct(r['own_minus_other'])} |")
    return "\n".join(lines) + "\n"
