"""The four affordance metrics of SPEC §6 — AUC, aIoU, SIM, MAE — per sample and as tables.

Per sample, with P the predicted scores, G the soft ground truth and Gb = G >= 0.5:

- AUC: area under the ROC curve of P against Gb, ties counted half. This is the Mann-Whitney
  statistic (mean rank of the positives), which equals ``sklearn.metrics.roc_auc_score(Gb, P)``
  whenever Gb has both classes. A sample whose Gb is all-negative or all-positive has no AUC
  (``None``).
- aIoU: mean over the 20 thresholds t in linspace(0, 1, 20) of |(P >= t) ∧ Gb| / |(P >= t) ∨ Gb|.
  A threshold where both sets are empty (nothing predicted, nothing true) counts as IoU 1 — the
  prediction agrees perfectly with the truth there — instead of 0/0.
- SIM: Σ min(P / (ΣP + 1e-12), G / (ΣG + 1e-12)).
- MAE: mean |P − G|.

Aggregation (``evaluate``): every table entry is the mean over its samples. One-class samples
(Gb all-negative or all-positive) are left out of the AUC mean only and still count in aIoU, SIM
and MAE; each entry reports ``count`` (samples), ``auc_count`` (samples with an AUC) and
``one_class`` (samples without one). An entry whose samples are all one-class has ``auc = None``.
No entry is ever NaN. Results are plain Python floats/ints/None/str, so ``json.dumps`` takes them.

Everything is vectorised with numpy over samples of equal length (clouds of one length are
stacked; corrupted sets with varying lengths are grouped by length).
"""
from __future__ import annotations

from collections import defaultdict
from typing import Dict, Optional, Sequence

import numpy as np
from scipy.stats import rankdata

METRICS = ("auc", "aiou", "sim", "mae")
IOU_THRESHOLDS = np.linspace(0.0, 1.0, 20)
POSITIVE_THRESHOLD = 0.5  # Gb = G >= 0.5
SIM_EPS = 1e-12
RANGE_TOLERANCE = 1e-4  # scores may leave [0, 1] by float rounding only
ONE_CLASS_POLICY = (
    "Samples whose binarised ground truth (G >= 0.5) is all-negative or all-positive have no AUC: "
    "they are left out of the AUC mean only (see auc_count / one_class) and counted in aIoU, SIM and MAE. "
    "aIoU counts a threshold where prediction and truth are both empty as IoU 1."
)
_CHUNK = 128  # samples per aIoU chunk: [128, 20, N] booleans stay a few MB


def batch_metrics(preds: np.ndarray, gts: np.ndarray) -> Dict[str, np.ndarray]:
    """The four metrics for a stack of samples of equal length.

    Args:
        preds: float array [S, N], predicted scores in [0, 1].
        gts: float array [S, N], soft ground truth in [0, 1].

    Returns:
        dict of float64 arrays [S]: "auc" (NaN where the sample is one-class — use
        ``sample_metrics``/``evaluate`` for None), "aiou", "sim", "mae".
    """
    p = np.asarray(preds, dtype=np.float64)
    g = np.asarray(gts, dtype=np.float64)
    if p.ndim != 2 or p.shape != g.shape:
        raise ValueError(f"preds and gts must both have shape [S, N], got {p.shape} and {g.shape}")
    _check_scores(p, "preds")
    _check_scores(g, "gts")
    n = p.shape[1]
    positive = g >= POSITIVE_THRESHOLD

    # AUC = (sum of the positives' ranks - npos (npos + 1) / 2) / (npos nneg); average ranks for ties.
    ranks = rankdata(p, method="average", axis=1)
    npos = positive.sum(axis=1).astype(np.float64)
    nneg = n - npos
    defined = (npos > 0) & (nneg > 0)
    rank_sum = np.where(positive, ranks, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        auc = np.where(defined, (rank_sum - npos * (npos + 1) / 2) / (npos * nneg), np.nan)

    aiou = np.empty(p.shape[0])
    for start in range(0, p.shape[0], _CHUNK):
        chunk = slice(start, start + _CHUNK)
        predicted = p[chunk, None, :] >= IOU_THRESHOLDS[None, :, None]  # [s, 20, N]
        truth = positive[chunk, None, :]
        intersection = (predicted & truth).sum(axis=2)
        union = (predicted | truth).sum(axis=2)
        iou = np.where(union > 0, intersection / np.maximum(union, 1), 1.0)
        aiou[chunk] = iou.mean(axis=1)

    p_norm = p / (p.sum(axis=1, keepdims=True) + SIM_EPS)
    g_norm = g / (g.sum(axis=1, keepdims=True) + SIM_EPS)
    sim = np.minimum(p_norm, g_norm).sum(axis=1)
    mae = np.abs(p - g).mean(axis=1)
    return {"auc": auc, "aiou": aiou, "sim": sim, "mae": mae}


def sample_metrics(pred, gt) -> Dict[str, Optional[float]]:
    """AUC, aIoU, SIM and MAE of one sample.

    Args:
        pred: array or Tensor [N], predicted scores in [0, 1].
        gt: array or Tensor [N], soft ground truth in [0, 1].

    Returns:
        {"auc": float or None (one-class ground truth), "aiou": float, "sim": float, "mae": float}.
    """
    p, g = _as_vector(pred, "pred"), _as_vector(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"pred and gt must have the same length, got {p.shape[0]} and {g.shape[0]}")
    values = batch_metrics(p[None], g[None])
    result = {name: float(values[name][0]) for name in METRICS}
    if np.isnan(result["auc"]):
        result["auc"] = None
    return result


def evaluate(
    preds: Sequence,
    gts: Sequence,
    object_classes: Sequence[str],
    affordances: Sequence[str],
    return_samples: bool = False,
) -> dict:
    """Mean metrics overall, per object class and per affordance.

    Args:
        preds: S predictions, each [N_i] (a list of arrays/Tensors, or one array [S, N]).
        gts: S soft ground truths, matching ``preds`` in lengths.
        object_classes: S object-class names.
        affordances: S affordance names.
        return_samples: also return the per-sample metrics under "samples".

    Returns:
        dict with "overall" (one entry), "per_class" and "per_affordance" (name -> entry, sorted by
        name), "num_samples", "one_class_policy" (the rule above, in words) and optionally "samples"
        (metric -> list of S values, None for undefined AUC). Each entry is
        {"auc", "aiou", "sim", "mae", "count", "auc_count", "one_class"}.
    """
    preds = [_as_vector(p, f"preds[{i}]") for i, p in enumerate(preds)]
    gts = [_as_vector(g, f"gts[{i}]") for i, g in enumerate(gts)]
    count = len(preds)
    if count == 0:
        raise ValueError("evaluate needs at least one sample, got preds of length 0")
    for name, seq in (("gts", gts), ("object_classes", object_classes), ("affordances", affordances)):
        if len(seq) != count:
            raise ValueError(f"{name} has {len(seq)} entries but preds has {count}: they must match")
    for i, (p, g) in enumerate(zip(preds, gts)):
        if p.shape != g.shape:
            raise ValueError(f"sample {i}: pred has {p.shape[0]} points but gt has {g.shape[0]}")

    # Vectorise over samples of equal length.
    values = {name: np.empty(count) for name in METRICS}
    by_length = defaultdict(list)
    for i, p in enumerate(preds):
        by_length[p.shape[0]].append(i)
    for indices in by_length.values():
        stacked = batch_metrics(np.stack([preds[i] for i in indices]), np.stack([gts[i] for i in indices]))
        for name in METRICS:
            values[name][indices] = stacked[name]

    classes = np.asarray([str(c) for c in object_classes])
    affs = np.asarray([str(a) for a in affordances])
    result = {
        "num_samples": count,
        "one_class_policy": ONE_CLASS_POLICY,
        "overall": _aggregate(values, np.ones(count, dtype=bool)),
        "per_class": {c: _aggregate(values, classes == c) for c in sorted(set(classes.tolist()))},
        "per_affordance": {a: _aggregate(values, affs == a) for a in sorted(set(affs.tolist()))},
    }
    if return_samples:
        result["samples"] = {
            name: [None if np.isnan(v) else float(v) for v in values[name]] for name in METRICS
        }
    return result


def to_markdown(result: dict, title: Optional[str] = None) -> str:
    """Markdown tables (overall, per class, per affordance) of an ``evaluate`` result.

    AUC and aIoU are printed in percent, SIM and MAE as fractions (the papers' convention); an AUC
    that is undefined for every sample of an entry prints as "—".

    Args:
        result: the dict returned by ``evaluate``.
        title: optional heading placed above the tables.

    Returns:
        str: the tables, with the one-class rule as a footnote.
    """
    lines = []
    if title:
        lines += [f"## {title}", ""]
    header = "| {} | samples | AUC % | aIoU % | SIM | MAE | no AUC |"
    rule = "|---|---:|---:|---:|---:|---:|---:|"
    sections = [("Overall", {"all": result["overall"]}), ("Per object class", result["per_class"]),
                ("Per affordance", result["per_affordance"])]
    for heading, table in sections:
        lines += [f"**{heading}**", "", header.format("group" if heading == "Overall" else heading.split()[-1]), rule]
        for name, entry in table.items():
            auc = "—" if entry["auc"] is None else f"{100 * entry['auc']:.1f}"
            lines.append(
                f"| {name} | {entry['count']} | {auc} | {100 * entry['aiou']:.1f} | {entry['sim']:.3f} | "
                f"{entry['mae']:.3f} | {entry['one_class']} |"
            )
        lines.append("")
    lines.append(f"_{result.get('one_class_policy', ONE_CLASS_POLICY)}_")
    return "\n".join(lines) + "\n"


def _aggregate(values: Dict[str, np.ndarray], mask: np.ndarray) -> dict:
    auc = values["auc"][mask]
    has_auc = ~np.isnan(auc)
    entry = {"auc": float(auc[has_auc].mean()) if has_auc.any() else None}
    for name in ("aiou", "sim", "mae"):
        entry[name] = float(values[name][mask].mean())
    entry["count"] = int(mask.sum())
    entry["auc_count"] = int(has_auc.sum())
    entry["one_class"] = int(mask.sum() - has_auc.sum())
    return entry


def _as_vector(x, name: str) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of per-point scores [N], got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty: a sample needs at least one point")
    return arr


def _check_scores(x: np.ndarray, name: str):
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or Inf")
    lo, hi = float(x.min()), float(x.max())
    if lo < -RANGE_TOLERANCE or hi > 1 + RANGE_TOLERANCE:
        raise ValueError(
            f"{name} must be scores in [0, 1] (probabilities, not logits), got values in [{lo:.4g}, {hi:.4g}]"
        )


# --------------------------------------------------------------------------------------------------
# confidence intervals


def bootstrap_ci(values: Sequence, level: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """Mean and percentile-bootstrap confidence interval over samples.

    Args:
        values: per-sample figures; None entries (a one-class sample's AUC) are left out.
        level: coverage of the interval.
        resamples: bootstrap resamples.
        seed: seed of the resampling (the interval is reproducible).

    Returns:
        {"mean", "low", "high", "count"}; all None when no value is defined.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    data = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if data.size == 0:
        return {"mean": None, "low": None, "high": None, "count": 0}
    rng = np.random.default_rng(seed)
    means = data[rng.integers(0, data.size, size=(resamples, data.size))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return {"mean": float(data.mean()), "low": float(low), "high": float(high), "count": int(data.size)}


def seed_ci(values: Sequence[float], level: float = 0.95) -> dict:
    """Mean and Student-t confidence interval over independent runs (seeds).

    Returns:
        {"mean", "low", "high", "count"}; with one run the interval is that run's value (no spread
        can be estimated, and the count says so).
    """
    from scipy.stats import t as student_t

    data = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if data.size == 0:
        return {"mean": None, "low": None, "high": None, "count": 0}
    mean = float(data.mean())
    if data.size == 1:
        return {"mean": mean, "low": mean, "high": mean, "count": 1}
    half = float(student_t.ppf(0.5 + level / 2.0, data.size - 1) * data.std(ddof=1) / np.sqrt(data.size))
    return {"mean": mean, "low": mean - half, "high": mean + half, "count": int(data.size)}
