"""Does a checkpoint read its question? The two figures of geal.question_sensitivity for any
checkpoints, next to the question-blind baselines (whose gap is 0 by construction) and the
height-profile prior (which knows the affordance but no shape).

    python benchmarks/question_conditioning.py --data DIR --checkpoint full=RUN/stage2/best.pt \
        [--checkpoint tokens_only=OTHER/stage2/best.pt] [--setting seen] [--split test]

Writes <out>/question_conditioning.{json,md,png} (default out: benchmarks/results). DIR is a
dataset folder (geal-synth or real LASO/PIAD); the priors are fitted on its train split.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def measure(checkpoints: dict, data: str, setting: str, split: str, max_objects: int = 0) -> dict:
    """{name: question_sensitivity result} for every checkpoint and baseline."""
    from geal.baselines import fitted_baselines
    from geal.checkpoint import load_for_inference
    from geal.data import open_dataset
    from geal.question_sensitivity import model_predictor, question_sensitivity

    test = open_dataset(data, split, setting, training=False)
    train = open_dataset(data, "train", setting, training=False)
    results = {}
    for name, path in checkpoints.items():
        model, _ = load_for_inference(path)
        results[name] = question_sensitivity(model_predictor(model), test, max_objects)
        results[name]["checkpoint"] = os.path.abspath(path)
    for name, baseline in fitted_baselines(train).items():
        results[f"baseline: {name}"] = question_sensitivity(baseline, test, max_objects)
    return results


def markdown(results: dict, data: str, setting: str, split: str) -> str:
    lines = ["# Question conditioning", "",
             f"Objects of `{data}` ({split} split, {setting} setting) that carry two or more affordances, "
             "each asked all of its own questions (Question0). *corr.* = Pearson correlation of the score "
             "maps of two different questions on one object (median over pairs); *own* = AUC of the map of "
             "an affordance's own question against its mask; *other* = mean AUC against the same mask of the "
             "maps of the object's other questions. Written by `benchmarks/question_conditioning.py`.", "",
             "| predictor | objects | median corr. | own AUC % | other AUC % | own − other |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['objects']} | {r['median_correlation']:.3f} | {100 * r['own_auc']:.1f} | "
                     f"{100 * r['other_auc']:.1f} | {100 * r['own_minus_other']:+.1f} |")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(results)
    own = [100 * results[n]["own_auc"] for n in names]
    other = [100 * results[n]["other_auc"] for n in names]
    x = np.arange(len(names))
    figure, axes = plt.subplots(1, 2, figsize=(4 + 1.4 * len(names), 4))
    axes[0].bar(x - 0.2, own, 0.4, label="own question")
    axes[0].bar(x + 0.2, other, 0.4, label="other questions")
    axes[0].axhline(50, color="grey", lw=0.8, ls="--")
    axes[0].set_ylabel("AUC % against the affordance's mask")
    axes[0].legend(loc="lower right")
    axes[1].bar(x, [results[n]["median_correlation"] for n in names], 0.6, color="tab:purple")
    axes[1].set_ylabel("median correlation between\nquestions on one object")
    axes[1].axhline(0, color="grey", lw=0.8)
    axes[1].set_ylim(-0.45, 1.05)
    for ax in axes:
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset folder (geal-synth, LASO or PIAD)")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                        help="a checkpoint to measure (repeatable)")
    parser.add_argument("--setting", default="seen", choices=("seen", "unseen"))
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument("--max-objects", type=int, default=0, help="first N qualifying objects (0 = all)")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)
    checkpoints = {}
    for item in args.checkpoint:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            parser.error(f"--checkpoint: expected NAME=PATH, got {item!r}")
        if not os.path.isfile(path):
            parser.error(f"--checkpoint: no such file {path!r}")
        checkpoints[name] = path
    sys.path.insert(0, os.path.dirname(HERE))
    from geal.atomic import atomic_write

    results = measure(checkpoints, args.data, args.setting, args.split, args.max_objects)
    os.makedirs(args.out, exist_ok=True)
    text = markdown(results, args.data, args.setting, args.split)
    with atomic_write(os.path.join(args.out, "question_conditioning.md"), "w", encoding="utf-8") as handle:
        handle.write(text)
    with atomic_write(os.path.join(args.out, "question_conditioning.json"), "w", encoding="utf-8") as handle:
        json.dump(results, handle, indent=2)
    plot(results, os.path.join(args.out, "question_conditioning.png"))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
