"""Paper-style evaluation of a GEAL model: clean tables (overall, per class, per affordance), the
corruption suite (per type averaged over the five levels), and the ablation rows of Table 5.

Inference follows SPEC §4: the question is Question0 (the datasets give it when ``training=False``),
and the 3D branch alone produces the scores. The model is used exactly as it was trained — its
configuration comes from the checkpoint, multi-level fusion (GAFM) included; nothing here switches a
part of the model off (the public reference's evaluation config silently disabled the fusion).

The "2D only" ablation row runs the 2D branch on the 12 depth renders and maps its per-pixel scores
back to the points with the rasterizer's top-K contributor weights (``geal.render.map_to_points``),
the weighted sum the reference wrote but never called.

Results are plain dicts (JSON-ready); ``*_markdown`` functions format them, ``write_results`` writes
both forms atomically.
"""
from __future__ import annotations

import json
import math
import os
from typing import Iterable, Iterator, Optional

import numpy as np
import torch

from geal import metrics as geal_metrics
from geal.atomic import atomic_write

MODES = ("3d", "2d")  # which branch produces the per-point scores
METRIC_NAMES = ("auc", "aiou", "sim", "mae")

# Table 5 rows: key -> (label, branch used at evaluation, model flags the checkpoint must have).
ABLATION_ROWS = {
    "2d": ("2D only (mapped back to points)", "2d", {"use_2d": True}),
    "3d": ("3D only", "3d", {"use_2d": False}),
    "2d3d_cam": ("2D + 3D + CAM", "3d", {"use_2d": True, "use_cam": True, "use_gafm": False}),
    "full": ("full (with GAFM)", "3d", {"use_2d": True, "use_cam": True, "use_gafm": True}),
}


# --------------------------------------------------------------------------------------------------
# prediction over a dataset


def iterate_batches(dataset, batch_size: int, max_samples: int = 0) -> Iterator[list]:
    """Yields lists of consecutive samples that share a point count (corrupted sets may vary).

    Args:
        dataset: indexable dataset of sample dicts (geal.data contract).
        batch_size: most samples per batch.
        max_samples: stop after this many samples (0 = all).
    """
    if batch_size < 1:
        raise ValueError(f"--batch-size: expected an integer >= 1, got {batch_size}")
    total = len(dataset) if max_samples <= 0 else min(len(dataset), max_samples)
    group = []
    for index in range(total):
        sample = dataset[index]
        if group and (len(group) == batch_size or sample["points"].shape[0] != group[0]["points"].shape[0]):
            yield group
            group = []
        group.append(sample)
    if group:
        yield group


@torch.inference_mode()
def predict_batch(model, points: torch.Tensor, questions: list, object_classes: list, mode: str = "3d") -> torch.Tensor:
    """Per-point affordance scores of a batch.

    Args:
        model: a GEAL model (put in eval mode by the caller).
        points: [B, N, 3] clouds in the unit sphere.
        questions: B questions.
        object_classes: B class names (used by the 2D branch's prompt only).
        mode: "3d" (the 3D branch, the model's inference path) or "2d" (2D branch mapped to points).

    Returns:
        [B, N] scores in [0, 1].
    """
    if mode == "3d":
        scores = model(points, list(questions), list(object_classes), branches=("3d",))["score3d"]
    elif mode == "2d":
        from geal.render import map_to_points

        score2d = model(points, list(questions), list(object_classes), branches=("2d",))["score2d"]  # [B,12,H,W]
        scores = map_to_points(points, score2d.unsqueeze(2))[..., 0]  # [B, N]
    else:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    scores = scores.float()
    if not torch.isfinite(scores).all():
        raise RuntimeError("the model produced NaN or infinite scores; the checkpoint is likely corrupt")
    # map_to_points is a convex-ish weighted sum; clamp only float rounding.
    return scores.clamp_(0.0, 1.0)


def evaluate_model(model, dataset, batch_size: int = 8, mode: str = "3d", max_samples: int = 0,
                   progress: bool = True, desc: str = "eval", return_samples: bool = False) -> dict:
    """Scores every sample of ``dataset`` and returns the paper's tables.

    Args:
        model: a GEAL model (geal.models.GEAL); switched to eval mode here.
        dataset: dataset of sample dicts (geal.data contract), opened with training=False so the
            question is Question0.
        batch_size: samples per forward pass.
        mode: "3d" or "2d" (see ``predict_batch``).
        max_samples: evaluate only the first N samples (0 = all).
        progress: show a tqdm bar.
        desc: label of the bar.
        return_samples: also keep per-sample metrics under "samples".

    Returns:
        geal.metrics.evaluate's dict ("overall", "per_class", "per_affordance", "num_samples",
        "one_class_policy") plus "mode".
    """
    was_training = model.training
    model.eval()
    try:
        def predict(points, questions, object_classes, _affordances):
            return predict_batch(model, points, questions, object_classes, mode)

        result = evaluate_predictor(predict, dataset, batch_size, max_samples, progress, desc, return_samples)
    finally:
        model.train(was_training)
    result["mode"] = mode
    return result


def evaluate_predictor(predictor, dataset, batch_size: int = 8, max_samples: int = 0, progress: bool = True,
                       desc: str = "eval", return_samples: bool = False) -> dict:
    """The paper's tables for any predictor: a GEAL model's (``evaluate_model``) or a baseline's.

    Args:
        predictor: callable (points [B, N, 3], questions, object_classes, affordances) -> [B, N]
            scores in [0, 1] (geal.question_sensitivity.Predictor; geal.baselines).
        dataset, batch_size, max_samples, progress, desc, return_samples: as ``evaluate_model``.

    Returns:
        geal.metrics.evaluate's dict.
    """
    from tqdm import tqdm

    from geal.data import collate_samples

    if len(dataset) == 0:
        raise ValueError("the dataset to evaluate is empty")
    preds, gts, classes, affordances = [], [], [], []
    total = len(dataset) if max_samples <= 0 else min(len(dataset), max_samples)
    with tqdm(total=total, desc=desc, unit="sample", disable=not progress, leave=False) as bar:
        for group in iterate_batches(dataset, batch_size, max_samples):
            batch = collate_samples(group)
            with torch.inference_mode():
                scores = predictor(batch["points"], batch["question"], batch["object_class"], batch["affordance"])
            scores = scores.float()  # geal.metrics rejects scores outside [0, 1]: no clamp hides a bad predictor
            for i in range(scores.shape[0]):
                preds.append(scores[i].cpu().numpy())
                gts.append(batch["mask"][i].cpu().numpy())
            classes.extend(batch["object_class"])
            affordances.extend(batch["affordance"])
            bar.update(len(group))
    return geal_metrics.evaluate(preds, gts, classes, affordances, return_samples=return_samples)


# --------------------------------------------------------------------------------------------------
# corruption suite


def read_corruption_manifest(corrupt_root) -> tuple:
    """Lists the sets of a corrupted suite written by ``geal corrupt`` (geal.corrupt.write_suite).

    The suite has one sub-folder per ``{kind}_{level}`` and a manifest.json that records the split
    and setting the sets were made from; without a manifest the sub-folders are found by name.

    Returns:
        (entries, manifest): entries is a list of (kind, level, path) in CORRUPTIONS order then level
        order; manifest is the parsed manifest.json ({} when absent).
    """
    from geal.corrupt import CORRUPTIONS, LEVELS, MANIFEST, subset_name

    corrupt_root = os.fspath(corrupt_root)
    if not os.path.isdir(corrupt_root):
        raise FileNotFoundError(f"--corrupt: no such folder: {corrupt_root}")
    manifest = {}
    manifest_path = os.path.join(corrupt_root, MANIFEST)
    if os.path.isfile(manifest_path):
        try:
            with open(manifest_path, encoding="utf-8") as handle:
                manifest = json.load(handle)
        except ValueError as error:
            raise ValueError(f"--corrupt: {manifest_path} is not valid JSON ({error})") from None
    entries = []
    for kind in CORRUPTIONS:
        for level in LEVELS:
            folder = os.path.join(corrupt_root, subset_name(kind, level))
            if os.path.isdir(folder):
                entries.append((kind, level, folder))
    listed = manifest.get("sets") if isinstance(manifest.get("sets"), dict) else {}
    missing = sorted(set(listed) - {os.path.basename(folder) for _, _, folder in entries})
    if missing:
        raise ValueError(f"--corrupt: {manifest_path} lists sets with no folder: {', '.join(missing)} "
                         "(an interrupted `geal corrupt`? rerun it to resume)")
    if not entries:
        raise ValueError(f"--corrupt: {corrupt_root} has no {{kind}}_{{level}} sub-folders (e.g. jitter_1); "
                         "write a suite with `geal corrupt`")
    return entries, manifest


def _mean_defined(values: Iterable[Optional[float]]) -> Optional[float]:
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(values)) if values else None


def evaluate_corruptions(model, corrupt_root, split: str = None, setting: str = None, batch_size: int = 8,
                         mode: str = "3d", max_samples: int = 0, progress: bool = True) -> dict:
    """Evaluates every ``{kind}_{level}`` set of a corrupted suite.

    Args:
        model: a GEAL model.
        corrupt_root: folder written by ``geal corrupt``.
        split: split opened in each sub-folder; default: the one the manifest records (test).
        setting: seen / unseen; default: the one the manifest records (the suite holds only the
            samples of that setting already).
        batch_size: samples per forward pass (samples of differing point counts are never batched).
        mode: "3d" or "2d".
        max_samples: per set, evaluate only the first N samples (0 = all).
        progress: show tqdm bars.

    Returns:
        {"per_kind": {kind: {auc, aiou, sim, mae, levels: [evaluated levels]}} (means over levels),
         "per_level": {kind: {level: overall entry}}, "mean": mean over kinds, "mode": mode}.
    """
    from tqdm import tqdm

    from geal.data import open_dataset

    entries, manifest = read_corruption_manifest(corrupt_root)
    split = split or manifest.get("split", "test")
    setting = setting or manifest.get("setting", "seen")
    per_level = {}
    for kind, level, folder in tqdm(entries, desc="corruptions", unit="set", disable=not progress):
        dataset = open_dataset(folder, split, setting=setting, training=False)
        result = evaluate_model(model, dataset, batch_size=batch_size, mode=mode, max_samples=max_samples,
                                progress=progress, desc=f"{kind}_{level}")
        per_level.setdefault(kind, {})[str(level)] = result["overall"]
    result = summarize_corruptions(per_level)
    result.update(mode=mode, split=split, setting=setting, source=manifest.get("source"))
    return result


def summarize_corruptions(per_level: dict) -> dict:
    """Averages per-level results into per-type rows (SPEC §7: results per type are averaged over
    the five levels) and a mean over types.

    Args:
        per_level: {kind: {level (str): overall entry with auc/aiou/sim/mae/count}}.

    Returns:
        {"per_kind": {kind: {auc, aiou, sim, mae, levels, count}}, "per_level": per_level, "mean": {...},
         "averaging": description}. An AUC undefined at a level (all samples one-class) is left out of
        that type's mean; a mean over nothing is None, never NaN.
    """
    per_kind = {}
    for kind, levels in per_level.items():
        entry = {name: _mean_defined(levels[lv][name] for lv in levels) for name in METRIC_NAMES}
        entry["levels"] = sorted(int(lv) for lv in levels)
        entry["count"] = int(sum(levels[lv].get("count", 0) for lv in levels))
        per_kind[kind] = entry
    mean = {name: _mean_defined(per_kind[k][name] for k in per_kind) for name in METRIC_NAMES}
    return {"per_kind": per_kind, "per_level": per_level, "mean": mean,
            "averaging": "per type: mean over its levels of each level's overall metric; mean: over types"}


# --------------------------------------------------------------------------------------------------
# ablation (Table 5)


def model_flags(model) -> dict:
    """The ablation flags (use_2d, use_cam, use_gafm) of a model's configuration."""
    config = getattr(model, "config", None)
    return {name: bool(getattr(config, name)) for name in ("use_2d", "use_cam", "use_gafm")
            if config is not None and hasattr(config, name)}


def check_ablation_row(row: str, model) -> None:
    """Raises ValueError when ``model`` was not trained the way ablation ``row`` needs."""
    if row not in ABLATION_ROWS:
        raise ValueError(f"--ablation: unknown row {row!r}; expected one of {', '.join(ABLATION_ROWS)}")
    label, _, wanted = ABLATION_ROWS[row]
    flags = model_flags(model)
    wrong = {k: flags.get(k) for k, v in wanted.items() if k in flags and flags[k] != v}
    if wrong:
        raise ValueError(
            f"--ablation {row}: the row '{label}' needs a checkpoint trained with "
            + ", ".join(f"{k}={v}" for k, v in wanted.items())
            + "; this checkpoint has " + ", ".join(f"{k}={v}" for k, v in wrong.items())
            + f". {ABLATION_TRAINING[row]}"
        )


ABLATION_TRAINING = {
    "2d": "Any checkpoint with a trained 2D branch (stage 1, or a full stage-2 checkpoint, whose 2D branch "
          "stage 2 keeps frozen) gives this row.",
    "3d": "Train it with `model: {use_2d: false, use_cam: false}` in the config (stage 2 only: no 2D branch, "
          "no CAM; add use_gafm: false for the bare single-level baseline).",
    "2d3d_cam": "Train it with `model: {use_gafm: false}` (stages 1 and 2; CAM on, single-level features).",
    "full": "Train it with the default model flags (use_2d, use_cam and use_gafm all true).",
}


def evaluate_ablation(models: dict, dataset, batch_size: int = 8, max_samples: int = 0,
                      progress: bool = True) -> dict:
    """Table 5's rows on one dataset.

    Args:
        models: row key (see ABLATION_ROWS) -> (model, checkpoint path).
        dataset: the evaluation dataset.
        batch_size, max_samples, progress: as in ``evaluate_model``.

    Returns:
        {"rows": {row: {"label", "checkpoint", "flags", "mode", "overall"}}}
    """
    rows = {}
    for row in ABLATION_ROWS:  # the paper's order
        if row not in models:
            continue
        model, checkpoint = models[row]
        check_ablation_row(row, model)
        label, mode, _ = ABLATION_ROWS[row]
        result = evaluate_model(model, dataset, batch_size=batch_size, mode=mode, max_samples=max_samples,
                                progress=progress, desc=row)
        rows[row] = {"label": label, "checkpoint": os.fspath(checkpoint), "flags": model_flags(model),
                     "mode": mode, "overall": result["overall"], "num_samples": result["num_samples"]}
    if not rows:
        raise ValueError("--ablation: no rows to evaluate")
    return {"rows": rows}


# --------------------------------------------------------------------------------------------------
# markdown and files


def _fmt(value, percent: bool) -> str:
    if value is None:
        return "—"
    return f"{100 * value:.1f}" if percent else f"{value:.3f}"


def _metric_cells(entry: dict) -> str:
    return " | ".join([_fmt(entry["auc"], True), _fmt(entry["aiou"], True), _fmt(entry["sim"], False),
                       _fmt(entry["mae"], False)])


def results_markdown(result: dict, title: Optional[str] = None) -> str:
    """Markdown of ``evaluate_model``'s result (overall, per class, per affordance)."""
    return geal_metrics.to_markdown(result, title=title)


def corruption_markdown(result: dict, title: Optional[str] = "Corruptions") -> str:
    """Markdown of ``evaluate_corruptions``' result: one row per type (mean over its levels), the mean
    over types, then per-level AUC."""
    lines = [f"## {title}", ""] if title else []
    lines += ["| corruption | levels | AUC % | aIoU % | SIM | MAE |", "|---|---:|---:|---:|---:|---:|"]
    for kind, entry in result["per_kind"].items():
        lines.append(f"| {kind} | {len(entry['levels'])} | {_metric_cells(entry)} |")
    lines.append(f"| **mean** | | {_metric_cells(result['mean'])} |")
    lines += ["", "**aIoU % per level**", "", "| corruption | " + " | ".join(f"L{i}" for i in range(1, 6)) + " |",
              "|---|" + "---:|" * 5]
    for kind, levels in result["per_level"].items():
        cells = [_fmt(levels[str(i)]["aiou"], True) if str(i) in levels else "" for i in range(1, 6)]
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    lines += ["", f"_Averaging: {result['averaging']}._"]
    return "\n".join(lines) + "\n"


def ablation_markdown(result: dict, title: Optional[str] = "Ablation (Table 5)") -> str:
    """Markdown of ``evaluate_ablation``'s result, one row per model variant."""
    lines = [f"## {title}", ""] if title else []
    lines += ["| variant | use_2d | use_cam | use_gafm | scores from | AUC % | aIoU % | SIM | MAE |",
              "|---|:-:|:-:|:-:|---|---:|---:|---:|---:|"]
    for row in result["rows"].values():
        flags = row["flags"]
        marks = [("✓" if flags.get(k) else "✗") if k in flags else "?" for k in ("use_2d", "use_cam", "use_gafm")]
        source = "2D branch → points (top-K weighted sum)" if row["mode"] == "2d" else "3D branch"
        lines.append(f"| {row['label']} | " + " | ".join(marks) + f" | {source} | {_metric_cells(row['overall'])} |")
    lines += ["", "_Checkpoints: " + "; ".join(f"{r['label']}: `{r['checkpoint']}`" for r in result["rows"].values())
              + "._"]
    return "\n".join(lines) + "\n"


def write_results(out_dir, name: str, result: dict, markdown: str) -> dict:
    """Writes ``{name}.json`` and ``{name}.md`` into ``out_dir`` atomically.

    Returns:
        {"json": path, "md": path}
    """
    os.makedirs(out_dir, exist_ok=True)
    json_path = os.path.join(out_dir, f"{name}.json")
    md_path = os.path.join(out_dir, f"{name}.md")
    with atomic_write(json_path, "w", encoding="utf-8") as handle:
        json.dump(result, handle, indent=2, allow_nan=False)
        handle.write("\n")
    with atomic_write(md_path, "w", encoding="utf-8") as handle:
        handle.write(markdown)
    return {"json": json_path, "md": md_path}


# --------------------------------------------------------------------------------------------------
# pictures (PNG heatmaps through geal.pictures)


def _metric_rows(table: dict) -> list:
    """[[AUC %, aIoU %, SIM, MAE] per entry] with None kept (blank cells)."""
    rows = []
    for entry in table.values():
        rows.append([None if entry["auc"] is None else 100 * entry["auc"], 100 * entry["aiou"], entry["sim"],
                     entry["mae"]])
    return rows


def write_result_pictures(out_dir, name: str, result: dict) -> list:
    """Heatmaps of ``evaluate_model``'s per-class and per-affordance tables (AUC %, aIoU %, SIM, MAE).

    Returns:
        the PNG paths written.
    """
    from geal.pictures import heatmap

    paths = []
    columns = ["AUC %", "aIoU %", "SIM", "MAE"]
    for key, label in (("per_class", "object class"), ("per_affordance", "affordance")):
        table = result[key]
        if not table:
            continue
        path = os.path.join(out_dir, f"{name}_{key}.png")
        heatmap(_metric_rows(table), [f"{k} ({v['count']})" for k, v in table.items()], columns, path,
                title=f"{name}: per {label}", value_format="{:.2f}", colorbar_label="value")
        paths.append(path)
    return paths


def write_corruption_picture(out_dir, name: str, result: dict) -> str:
    """Heatmap of aIoU % per corruption type (rows) and level (columns), with the per-type mean."""
    from geal.pictures import heatmap

    kinds = list(result["per_level"])
    levels = sorted({int(lv) for levels in result["per_level"].values() for lv in levels})
    values = [[100 * result["per_level"][k][str(lv)]["aiou"] if str(lv) in result["per_level"][k] else None
               for lv in levels] + [100 * result["per_kind"][k]["aiou"]] for k in kinds]
    path = os.path.join(out_dir, f"{name}.png")
    heatmap(values, kinds, [f"L{lv}" for lv in levels] + ["mean"], path, title="aIoU % under corruption",
            value_format="{:.1f}", colorbar_label="aIoU %")
    return path


def write_ablation_picture(out_dir, name: str, result: dict) -> str:
    """Heatmap of the ablation rows (variants) against AUC %, aIoU %, SIM, MAE."""
    from geal.pictures import heatmap

    rows = result["rows"]
    path = os.path.join(out_dir, f"{name}.png")
    heatmap(_metric_rows({k: r["overall"] for k, r in rows.items()}), [r["label"] for r in rows.values()],
            ["AUC %", "aIoU %", "SIM", "MAE"], path, title="Ablation (Table 5)", value_format="{:.2f}",
            colorbar_label="value")
    return path
