"""Unseen pairs split by whether training teaches their part (issue 10: explain the unseen figures).

geal-synth's LASO-Unseen split holds two kinds of pairs (geal.data.synth.trained_part_analogues):
- *with an analogue*: a trained pair of the same affordance is carried by a part of the same role
  (mug/grasp = the handle, trained on knife/grasp and bag/grasp handles; door/open = the handle,
  trained on the appliances' door handles): learnable from shape and the affordance word;
- *without*: no trained pair of that affordance uses that part (hat/grasp = the brim; chair/support
  = the backrest, while the only trained "support" is a table top): no model can learn them from
  this training split, only guess from priors.
A mean over the unseen split mixes the two. This script scores GEAL checkpoints (one per seed) and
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


def sample_pairs(dataset) -> list:
    """(object class, affordance) of every sample, in order."""
    return [(entry[1], entry[2]) for entry in dataset.entries]


def split_figures(samples: dict, pairs: list, kinds: list) -> dict:
    """Per-sample AUC / aIoU of one predictor summarised per kind and per pair.

    Returns:
        {"kinds": {kind: {"auc": ci, "aiou": ci}}, "pairs": {"class/affordance": {"auc": mean, ...}}}
        with ci from geal.metrics.bootstrap_ci (mean, low, high, count).
    """
    from geal.metrics import bootstrap_ci

    out = {"kinds": {}, "pairs": {}}
    for kind in KINDS:
        rows = [i for i, k in enumerate(kinds) if k == kind]
        out["kinds"][kind] = {m: bootstrap_ci([samples[m][i] for i in rows]) for m in ("auc", "aiou")}
    for pair in sorted(set(pairs)):
        rows = [i for i, p in enumerate(pairs) if p == pair]
        out["pairs"]["/".join(pair)] = {m: bootstrap_ci([samples[m][i] for i in rows])["mean"]
                                        for m in ("auc", "aiou")}
        out["pairs"]["/".join(pair)]["samples"] = len(rows)
    return out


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
    for name, entry in report["predictors"].items():
        for kind in KINDS:
            figures = entry["kinds"][kind]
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
    from geal.data.synth import trained_part_analogues
    from geal.evaluate import evaluate_model, evaluate_predictor
    from geal.metrics import seed_ci

    test = open_dataset(args.data, "test", setting="unseen", training=False)
    if len(test) == 0:
        raise SystemExit(f"--data {args.data}: no unseen test samples (is it a geal-synth folder in LASO format?)")
    pairs = sample_pairs(test)
    analogues = {"/".join(p): trained_part_analogues(*p) for p in sorted(set(pairs))}
    kinds = [KINDS[0] if analogues["/".join(p)] else KINDS[1] for p in pairs]
    report = {"name": args.name, "data": os.path.abspath(args.data), "samples": len(test),
              "checkpoints": [os.path.abspath(c) for c in args.checkpoints], "analogues": analogues,
              "predictors": {}}
    train = open_dataset(args.data, "train", setting="unseen", training=False)
    for name, predictor in fitted_baselines(train).items():
        result = evaluate_predictor(predictor, test, progress=False, desc=name, return_samples=True)
        report["predictors"][name] = split_figures(result["samples"], pairs, kinds)
    per_seed = []
    for path in args.checkpoints:
        model, _ = load_for_inference(path)
        result = evaluate_model(model, test, progress=True, desc=os.path.basename(os.path.dirname(os.path.dirname(path))),
                                return_samples=True)
        per_seed.append((result["samples"], split_figures(result["samples"], pairs, kinds)))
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

        entry = split_figures({m: per_sample_mean(m) for m in ("auc", "aiou")}, pairs, kinds)
        entry["seed_ci"] = {kind: seed_ci([fig["kinds"][kind]["auc"]["mean"] for _, fig in per_seed])
                            for kind in KINDS}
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
