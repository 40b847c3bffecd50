"""How much of each geal-synth affordance sits at the top of its object (issue 10, item 2).

The "height" baseline scores a point by its normalised height and ignores the question. This audit
asks, per (class, affordance) pair, how well that rule does on geal-synth's own labels, straight from
the generator (no training, no split files):

- *height AUC*: AUC of the normalised height against the pair's mask (G >= 0.5), the height
  baseline's score on that pair (100: the part is the top of the object, 0: its bottom, 50: height
  says nothing);
- *top third*: the share of the mask's points in the top third of the object's height;
- *mean height*: the mean normalised height of the mask's points.

Means are over the first --instances objects of every class (data seed --seed, as `geal data synth`
builds them, each turned about the vertical axis). The summary splits the LASO-Unseen pairs (SPEC §5)
into those whose part is the top of the object (height AUC >= 90), where no model can beat the
height rule by much, and the rest, and says what a model would need on the rest to beat the rule by
10 points on the split's mean while only tying it on the top pairs.

    python benchmarks/synth_height_audit.py [--instances 6] [--seed 0]

Writes benchmarks/results/synth_height_audit.{json,md,png} (atomically).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

TOP_AUC = 0.90  # a pair whose part is the top of its object: the height rule is near perfect there
BOTTOM_AUC = 0.10


def audit(instances: int = 6, seed: int = 0) -> dict:
    """Per-pair height statistics of geal-synth.

    Args:
        instances: objects per class (instances 0 .. instances - 1 of each class).
        seed: the data seed.

    Returns:
        {"pairs": {"class/affordance": {"height_auc", "top_third", "mean_height", "objects",
        "held_out"}}, "instances", "seed"}; AUC and shares in [0, 1], means over the objects.
    """
    import torch

    from geal.baselines import normalized_height
    from geal.data.constants import LASO_UNSEEN_PAIRS
    from geal.data.synth import SYNTH_CLASSES, make_object
    from geal.metrics import POSITIVE_THRESHOLD, batch_metrics

    if instances < 1:
        raise ValueError(f"instances must be >= 1, got {instances}")
    per_pair: dict = {}
    for instance in range(instances):
        for class_index in range(len(SYNTH_CLASSES)):
            obj = make_object(instance * len(SYNTH_CLASSES) + class_index, seed=seed)
            height = normalized_height(torch.from_numpy(obj["points"])[None])[0].numpy().astype(np.float64)
            for affordance, mask in obj["masks"].items():
                positive = mask >= POSITIVE_THRESHOLD
                if not positive.any() or positive.all():
                    continue
                auc = float(batch_metrics(height[None], mask[None].astype(np.float64))["auc"][0])
                per_pair.setdefault((obj["object_class"], affordance), []).append(
                    (auc, float((height[positive] >= 2.0 / 3.0).mean()), float(height[positive].mean())))
    pairs = {}
    for (object_class, affordance), rows in sorted(per_pair.items()):
        values = np.array(rows)
        pairs[f"{object_class}/{affordance}"] = {
            "height_auc": float(values[:, 0].mean()), "top_third": float(values[:, 1].mean()),
            "mean_height": float(values[:, 2].mean()), "objects": len(rows),
            "held_out": (object_class, affordance) in LASO_UNSEEN_PAIRS}
    return {"pairs": pairs, "instances": instances, "seed": seed}


def summary(report: dict) -> dict:
    """Means over pairs, all and held out, and the held-out split's top / other decomposition.

    ``needed_on_rest`` is the mean AUC a model must reach on the held-out pairs that are not top
    pairs for the split's mean (over pairs) to be 10 points above the height rule's, if on the top
    pairs it only ties the rule; None when that needs more than 1.
    """
    pairs = report["pairs"]
    aucs = {name: entry["height_auc"] for name, entry in pairs.items()}
    held = [name for name, entry in pairs.items() if entry["held_out"]]
    top = [name for name in held if aucs[name] >= TOP_AUC]
    rest = [name for name in held if aucs[name] < TOP_AUC]
    held_mean = float(np.mean([aucs[n] for n in held])) if held else None
    needed = None
    if held and rest:
        target = (held_mean + 0.10) * len(held) - sum(aucs[n] for n in top)
        needed = target / len(rest)
        needed = float(needed) if needed <= 1.0 else None
    return {
        "all_pairs": float(np.mean(list(aucs.values()))), "pairs": len(aucs),
        "top_pairs": sorted(n for n in aucs if aucs[n] >= TOP_AUC),
        "bottom_pairs": sorted(n for n in aucs if aucs[n] <= BOTTOM_AUC),
        "held_out_mean": held_mean, "held_out_top": sorted(top),
        "held_out_rest_mean": float(np.mean([aucs[n] for n in rest])) if rest else None,
        "needed_on_rest": needed,
    }


def to_markdown(report: dict, summ: dict) -> str:
    pct = lambda x: "–" if x is None else f"{100 * x:.1f}"  # noqa: E731
    lines = [
        "# geal-synth: where each affordance sits in height", "",
        f"`python benchmarks/synth_height_audit.py --instances {report['instances']} --seed {report['seed']}`: "
        f"the first {report['instances']} objects of every class, straight from the generator. *Height AUC* is the "
        "height baseline's AUC on the pair (100: the part is the object's top, 0: its bottom); *top third*: the "
        "share of the mask's points in the top third of the object's height. U: a LASO-Unseen (held-out) pair.", "",
        f"- Mean over all {summ['pairs']} pairs: height AUC **{pct(summ['all_pairs'])}**. "
        f"{len(summ['top_pairs'])} pairs are their object's top (AUC >= {100 * TOP_AUC:.0f}), "
        f"{len(summ['bottom_pairs'])} its bottom (<= {100 * BOTTOM_AUC:.0f}): the rule's mean is made of near-perfect "
        "pairs (rims, caps, lids, table tops) and pairs where height says nothing or the opposite.",
        f"- Held-out pairs: mean **{pct(summ['held_out_mean'])}**. Of them, {len(summ['held_out_top'])} are top "
        f"parts ({', '.join(summ['held_out_top'])}), where a model can at best tie the rule; the other "
        f"{sum(1 for e in report['pairs'].values() if e['held_out']) - len(summ['held_out_top'])} average "
        f"{pct(summ['held_out_rest_mean'])}.",
        f"- To beat the height rule by 10 points on the held-out mean while tying it on the top parts, a model "
        f"must average **{pct(summ['needed_on_rest'])}** on the others.", "",
        "| pair | held out | height AUC | top third | mean height | objects |",
        "|---|:-:|---:|---:|---:|---:|",
    ]
    for name, e in sorted(report["pairs"].items(), key=lambda kv: -kv[1]["height_auc"]):
        lines.append(f"| {name} | {'U' if e['held_out'] else ''} | {pct(e['height_auc'])} | {e['top_third']:.2f} | "
                     f"{e['mean_height']:.2f} | {e['objects']} |")
    return "\n".join(lines) + "\n"


def plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geal.atomic import atomic_write

    items = sorted(report["pairs"].items(), key=lambda kv: kv[1]["height_auc"])
    fig, ax = plt.subplots(figsize=(7, 0.18 * len(items) + 1.2))
    colours = ["tab:red" if e["held_out"] else "tab:blue" for _, e in items]
    ax.barh(range(len(items)), [100 * e["height_auc"] for _, e in items], color=colours)
    ax.set_yticks(range(len(items)), [name for name, _ in items], fontsize=6)
    ax.axvline(50, color="grey", lw=0.8, ls="--")
    ax.set_xlim(0, 100)
    ax.set_ylim(-0.7, len(items) - 0.3)
    ax.set_xlabel("height baseline AUC % (red: held-out pair)")
    ax.set_title("geal-synth: how well 'higher is more likely' does per pair", fontsize=9)
    fig.tight_layout()
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--instances", type=int, default=6, help="objects per class")
    parser.add_argument("--seed", type=int, default=0, help="data seed")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    parser.add_argument("--name", default="synth_height_audit")
    args = parser.parse_args(argv)
    from geal.atomic import atomic_write

    report = audit(args.instances, args.seed)
    summ = summary(report)
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, args.name)
    with atomic_write(stem + ".json", "w", encoding="utf-8") as handle:
        json.dump({**report, "summary": summ}, handle, indent=1)
    text = to_markdown(report, summ)
    with atomic_write(stem + ".md", "w", encoding="utf-8") as handle:
        handle.write(text)
    plot(report, stem + ".png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
