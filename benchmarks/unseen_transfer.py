"""Unseen pairs split by whether training teaches their part (issue 10: explain the unseen figures).

geal-synth's LASO-Unseen split holds two kinds of pairs (geal.data.synth.trained_part_analogues):
- *with an analogue*: a trained pair of the same affordance is carried by a part of the same role
  (mug/grasp = the handle, trained on knife/grasp and bag/grasp handles; door/open = the handle,
  trained on the appliances' door handles): learnable from shape and the affordance word;
- *without*: no trained pair of that affordance uses that part (hat/grasp = the brim; chair/support
  = the backrest, while the only trained "support" is a table top): no model can learn them from
  this training split, only guess from priors.
A mean over the unseen split mixes the two. A second split asks whether the class itself is new:
a *novel class* has every pair held out (mug, vase, scissors, display, keyboard: training never shows
it), a *known class* was trained on its other affordances. For the held-out pairs of known classes,
the GEAL maps are also scored against the masks of the object's trained affordances: a map that
matches one of those better than its own answered a question it was trained on, not the one asked. This script scores GEAL checkpoints (one per seed) and
the question-blind baselines on the same unseen test samples and reports both kinds apart: means
over seeds with a 95% Student-t CI, and a 95% bootstrap CI over samples, per pair too.

Run (any run folder trained in the unseen setting, e.g. the quickstart's or bench_geal's):
    python benchmarks/unseen_transfer.py --data RUN/geal-synth \
        --checkpoints RUN_SEED0/stage2/best.pt RUN_SEED1/stage2/best.pt --name quickstart
Writes benchmarks/results/unseen_transfer_<name>.{json,md,png}.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

KINDS = ("with analogue", "without analogue")
# The second split: a held-out pair on a class that training never shows (every pair of mug, vase,
# scissors, display and keyboard is held out), or a new affordance of a class trained on others.
CLASS_KINDS = ("novel class", "known class")


def novel_classes(held_out=None) -> set:
    """Classes all of whose geal-synth pairs are held out: training never shows them."""
    from geal.data.constants import LASO_UNSEEN_PAIRS
    from geal.data.synth import AFFORDANCE_PARTS

    held_out = LASO_UNSEEN_PAIRS if held_out is None else held_out
    return {c for c, table in AFFORDANCE_PARTS.items() if all((c, a) in held_out for a in table)}


def sample_pairs(dataset) -> list:
    """(object class, affordance) of every sample, in order."""
    return [(entry[1], entry[2]) for entry in dataset.entries]


def split_figures(samples: dict, pairs: list, kinds: list, class_kinds: list) -> dict:
    """Per-sample AUC / aIoU of one predictor summarised per kind (analogue or not), per class kind
    (novel or known class) and per pair.

    Returns:
        {"kinds": {kind: {"auc": ci, "aiou": ci}}, "class_kinds": {...the same...},
        "pairs": {"class/affordance": {"auc": mean, ...}}} with ci from geal.metrics.bootstrap_ci
        (mean, low, high, count).
    """
    from geal.metrics import bootstrap_ci

    out = {"kinds": {}, "class_kinds": {}, "pairs": {}}
    for key, labels, names in (("kinds", kinds, KINDS), ("class_kinds", class_kinds, CLASS_KINDS)):
        for kind in names:
            rows = [i for i, k in enumerate(labels) if k == kind]
            out[key][kind] = {m: bootstrap_ci([samples[m][i] for i in rows]) for m in ("auc", "aiou")}
    for pair in sorted(set(pairs)):
        rows = [i for i, p in enumerate(pairs) if p == pair]
        out["pairs"]["/".join(pair)] = {m: bootstrap_ci([samples[m][i] for i in rows])["mean"]
                                        for m in ("auc", "aiou")}
        out["pairs"]["/".join(pair)]["samples"] = len(rows)
    return out


def trained_masks(seen_test, held_out) -> dict:
    """{shape_id: {affordance: mask}} of the *trained* pairs' masks of every test object."""
    out: dict = {}
    for shape_id, object_class, affordance, mask in seen_test.entries:
        if (object_class, affordance) not in held_out:
            out.setdefault(shape_id, {})[affordance] = mask
    return out


def lit_instead(preds: list, own_aucs: list, test, masks_by_shape: dict) -> list:
    """For each held-out test sample: does the model's map find the held-out part, or the part of one
    of the object's *trained* affordances?

    Args:
        preds: the model's score map of each sample of ``test``, in order (as it was evaluated).
        own_aucs: each map's AUC against its own mask (geal.metrics' per-sample "auc").

    Returns:
        per sample {"own": AUC against its own mask, "trained": the highest AUC against a trained
        pair's mask of the same object (None if the class has no trained pair), "which": that
        affordance}.
    """
    from geal.metrics import sample_metrics

    rows = []
    for (shape_id, _, _, _), pred, own in zip(test.entries, preds, own_aucs):
        best, which = None, None
        for affordance, mask in sorted(masks_by_shape.get(shape_id, {}).items()):
            auc = sample_metrics(pred, mask)["auc"]
            if auc is not None and (best is None or auc > best):
                best, which = auc, affordance
        rows.append({"own": own, "trained": best, "which": which})
    return rows


def summarize_lit_instead(per_seed: list, pairs: list) -> tuple:
    """Per held-out pair, over seeds and samples: mean own-mask AUC, mean best trained-mask AUC, the
    share of samples whose map matches a trained pair's mask better than its own, and the trained
    affordance matched most often; and that share over every sample that has both AUCs.

    Returns:
        ({"class/affordance": {...}}, overall share)
    """
    from collections import Counter

    scored = [r for seed in per_seed for r in seed if r["own"] is not None and r["trained"] is not None]
    share = sum(r["trained"] > r["own"] for r in scored) / max(1, len(scored))
    out = {}
    for pair in sorted(set(pairs)):
        rows = [seed[i] for seed in per_seed for i, p in enumerate(pairs) if p == pair]
        rows = [r for r in rows if r["own"] is not None and r["trained"] is not None]
        if not rows:
            continue
        out["/".join(pair)] = {
            "own": sum(r["own"] for r in rows) / len(rows),
            "trained": sum(r["trained"] for r in rows) / len(rows),
            "share_trained_better": sum(r["trained"] > r["own"] for r in rows) / len(rows),
            "which": Counter(r["which"] for r in rows).most_common(1)[0][0], "rows": len(rows)}
    return out, share


def _pct(value) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def _ci(ci: dict) -> str:
    if ci.get("mean") is None:
        return "–"
    return f"{_pct(ci['mean'])} [{_pct(ci['low'])}, {_pct(ci['high'])}]"


def markdown(report: dict) -> str:
    lines = [f"# Unseen pairs with and without a trained part analogue ({report['name']})", "",
             f"Data `{report['data']}`, {report['samples']} unseen test samples; GEAL: {len(report['checkpoints'])} "
             f"checkpoint(s) (one per seed). An analogue is a trained pair of the same affordance carried by a "
             f"part of the same role: the same name, or names that geal.data.synth.labels.PART_ROLES equates "
             f"(trained_part_analogues).", "",
             "| predictor | kind | samples | AUC % (95% CI over seeds) | AUC % (95% bootstrap over samples) | aIoU % |",
             "|---|---|---:|---|---|---:|"]
    for key, names in (("kinds", KINDS), ("class_kinds", CLASS_KINDS)):
        if key == "class_kinds":
            lines += ["", f"By class: a *novel class* has every pair held out ({', '.join(report['novel_classes'])}), "
                      "so training never shows it; a *known class* was trained on its other affordances.", "",
                      "| predictor | class | samples | AUC % (95% CI over seeds) | AUC % (95% bootstrap over samples) "
                      "| aIoU % |", "|---|---|---:|---|---|---:|"]
        for name, entry in report["predictors"].items():
            for kind in names:
                figures = entry[key][kind]
                seeds = entry.get("seed_ci", {}).get(kind)
                lines.append(f"| {name} | {kind} | {figures['auc']['count']} | "
                             f"{_ci(seeds) if seeds else '–'} | {_ci(figures['auc'])} | {_pct(figures['aiou']['mean'])} |")
    lines += ["", "Per pair (AUC %; checkpoints: mean over seeds):", "",
              "| pair | analogues in training | samples | " + " | ".join(report["predictors"]) + " |",
              "|---|---|---:|" + "---:|" * len(report["predictors"])]
    for pair, analogues in sorted(report["analogues"].items(), key=lambda kv: (not kv[1], kv[0])):
        any_entry = next(iter(report["predictors"].values()))
        if pair not in any_entry["pairs"]:
            continue
        cells = [_pct(entry["pairs"][pair]["auc"]) for entry in report["predictors"].values()]
        lines.append(f"| {pair} | {', '.join(analogues) or '—'} | {any_entry['pairs'][pair]['samples']} | "
                     + " | ".join(cells) + " |")
    lit = report.get("lit_instead")
    if lit:
        share = report["lit_instead_share"]
        lines += ["", f"### What the model lights on a held-out pair ({report['lit_instead_label']})", "",
                  "The same map scored against the masks of the object's *trained* affordances (the best of them): "
                  "where that AUC is higher than against the held-out pair's own mask, the model answered a question "
                  f"it was trained on instead of the one asked. Over all held-out samples of classes with a trained "
                  f"pair and all checkpoints: **{100 * share:.0f}%** of maps match a trained pair's part better than "
                  "their own.", "",
                  "| pair | AUC vs own mask | AUC vs best trained-pair mask | share matching a trained pair better | "
                  "trained affordance it matches |", "|---|---:|---:|---:|---|"]
        for pair, row in sorted(lit.items(), key=lambda kv: -kv[1]["share_trained_better"]):
            lines.append(f"| {pair} | {_pct(row['own'])} | {_pct(row['trained'])} | "
                         f"{100 * row['share_trained_better']:.0f}% | {row['which']} |")
    return "\n".join(lines) + "\n"


def picture(report: dict, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(report["predictors"])
    fig, ax = plt.subplots(figsize=(1.2 + 1.3 * len(names), 3.6))
    width = 0.38
    for k, kind in enumerate(KINDS):
        means, lows, highs = [], [], []
        for name in names:
            ci = report["predictors"][name].get("seed_ci", {}).get(kind) or report["predictors"][name]["kinds"][kind]["auc"]
            boot = report["predictors"][name]["kinds"][kind]["auc"]
            means.append(100 * (ci["mean"] or 0))
            lows.append(100 * ((ci["mean"] or 0) - min(ci["low"] or 0, boot["low"] or 0)))
            highs.append(100 * (max(ci["high"] or 0, boot["high"] or 0) - (ci["mean"] or 0)))
        ax.bar(np.arange(len(names)) + (k - 0.5) * width, means, width, yerr=[lows, highs], capsize=3, label=kind)
    ax.axhline(50, color="grey", lw=0.8, ls=":")
    ax.set_xticks(np.arange(len(names)), names, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("unseen AUC %")
    ax.set_ylim(0, 100)
    ax.set_title("unseen pairs, with / without a trained part analogue\n(bars: the wider of the seed and sample 95% CIs)",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="geal-synth folder (LASO format) the checkpoints trained on")
    parser.add_argument("--checkpoints", nargs="*", default=[], help="stage-2 best.pt of each seed (unseen setting)")
    parser.add_argument("--name", default="run", help="suffix of the output files")
    parser.add_argument("--label", default="GEAL", help="the checkpoints' row name (e.g. 'GEAL 3D-only')")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)

    from geal.baselines import fitted_baselines
    from geal.checkpoint import load_for_inference
    from geal.data import open_dataset
    from geal.data.constants import LASO_UNSEEN_PAIRS
    from geal.data.synth import trained_part_analogues
    from geal.evaluate import evaluate_predictor, predict_batch
    from geal.metrics import seed_ci

    test = open_dataset(args.data, "test", setting="unseen", training=False)
    if len(test) == 0:
        raise SystemExit(f"--data {args.data}: no unseen test samples (is it a geal-synth folder in LASO format?)")
    pairs = sample_pairs(test)
    analogues = {"/".join(p): trained_part_analogues(*p) for p in sorted(set(pairs))}
    kinds = [KINDS[0] if analogues["/".join(p)] else KINDS[1] for p in pairs]
    novel = novel_classes()
    class_kinds = [CLASS_KINDS[0] if p[0] in novel else CLASS_KINDS[1] for p in pairs]
    report = {"name": args.name, "data": os.path.abspath(args.data), "samples": len(test),
              "checkpoints": [os.path.abspath(c) for c in args.checkpoints], "analogues": analogues,
              "novel_classes": sorted(novel),
              "predictors": {}}
    train = open_dataset(args.data, "train", setting="unseen", training=False)
    for name, predictor in fitted_baselines(train).items():
        result = evaluate_predictor(predictor, test, progress=False, desc=name, return_samples=True)
        report["predictors"][name] = split_figures(result["samples"], pairs, kinds, class_kinds)
    per_seed, lit = [], []
    masks_by_shape = trained_masks(open_dataset(args.data, "test", setting="seen", training=False), LASO_UNSEEN_PAIRS)
    for path in args.checkpoints:
        model, _ = load_for_inference(path)
        model.eval()
        maps = []  # the maps the evaluation scores, kept for the trained-pair check

        def predict(points, questions, object_classes, _affordances, _model=model, _maps=maps):
            scores = predict_batch(_model, points, questions, object_classes)
            _maps.extend(scores)
            return scores

        result = evaluate_predictor(predict, test, progress=True, return_samples=True,
                                    desc=os.path.basename(os.path.dirname(os.path.dirname(path))))
        per_seed.append((result["samples"], split_figures(result["samples"], pairs, kinds, class_kinds)))
        lit.append(lit_instead(maps, result["samples"]["auc"], test, masks_by_shape))
    if lit:
        report["lit_instead"], report["lit_instead_share"] = summarize_lit_instead(lit, pairs)
        report["lit_instead_label"] = args.label
    if per_seed:
        # The bootstrap resamples samples, each the mean of its seeds' values (as bench_geal's
        # sample_ci: pooling the seeds would count each sample several times); the seed CI is over
        # the seeds' means.
        def per_sample_mean(metric):
            out = []
            for i in range(len(pairs)):
                values = [samples[metric][i] for samples, _ in per_seed if samples[metric][i] is not None]
                out.append(sum(values) / len(values) if values else None)
            return out

        entry = split_figures({m: per_sample_mean(m) for m in ("auc", "aiou")}, pairs, kinds, class_kinds)
        entry["seed_ci"] = {kind: seed_ci([fig[key][kind]["auc"]["mean"] for _, fig in per_seed])
                            for key, names in (("kinds", KINDS), ("class_kinds", CLASS_KINDS)) for kind in names}
        entry["per_seed"] = [fig for _, fig in per_seed]
        report["predictors"] = {args.label: entry, **report["predictors"]}
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, f"unseen_transfer_{args.name}")
    from geal.atomic import atomic_write

    with atomic_write(stem + ".json", "w", encoding="utf-8") as handle:
        handle.write(json.dumps(report, indent=2) + "\n")
    text = markdown(report)
    with atomic_write(stem + ".md", "w", encoding="utf-8") as handle:
        handle.write(text)
    picture(report, stem + ".png")
    print(text)
    print(f"wrote {stem}.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
