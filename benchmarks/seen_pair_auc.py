"""Test AUC on the *trained* pairs of checkpoints trained in the unseen setting, per run, with seed CIs.

`benchmarks/unseen_transfer.py` scores the held-out pairs; a change meant to help them (negative
questions, geal.data.negatives) must also be checked on the pairs it was trained on. This scores the
test samples whose (class, affordance) pair is not held out (LASO_UNSEEN_PAIRS), Question0, for each
run's checkpoints (one per seed), and the question-blind baselines fitted on the unseen training split.

    python benchmarks/seen_pair_auc.py --data RUN/geal-synth \
        --run "3D-only=A/stage2/best.pt,B/stage2/best.pt" --run "with negatives=C/stage2/best.pt" \
        --name negatives_690

Writes <out>/seen_pair_auc_<name>.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)  # bench_geal


def trained_pair_test_set(data: str):
    """The test samples of the pairs the unseen setting trains (every pair but LASO_UNSEEN_PAIRS)."""
    from geal.data import open_dataset
    from geal.data.constants import LASO_UNSEEN_PAIRS

    test = open_dataset(data, "test", setting="seen", training=False)
    test.entries = [e for e in test.entries if (e[1], e[2]) not in LASO_UNSEEN_PAIRS]
    test.description += " (trained pairs only)"
    return test


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="geal-synth folder (LASO format) the checkpoints trained on")
    parser.add_argument("--run", action="append", default=[], metavar="NAME=CK[,CK...]",
                        help="a row: its name and its checkpoints, one per seed (repeatable)")
    parser.add_argument("--name", default="run", help="suffix of the output files")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)

    from bench_geal import sample_ci  # each sample the mean of its seeds, then the bootstrap
    from geal.atomic import atomic_write_text
    from geal.baselines import fitted_baselines
    from geal.checkpoint import load_for_inference
    from geal.data import open_dataset
    from geal.evaluate import evaluate_model, evaluate_predictor
    from geal.metrics import bootstrap_ci, seed_ci

    runs = {}
    for spec in args.run:
        name, sep, paths = spec.partition("=")
        if not sep or not name or not paths:
            parser.error(f"--run expects NAME=CK[,CK...], got {spec!r}")
        runs[name] = [p for p in paths.split(",") if p]
    test = trained_pair_test_set(args.data)
    rows = {}
    for name, paths in runs.items():
        per_seed, per_sample = [], []
        for path in paths:
            model, _ = load_for_inference(path)
            model.eval()
            result = evaluate_model(model, test, progress=False, return_samples=True)
            per_seed.append(100 * result["overall"]["auc"])
            per_sample.append(result["samples"]["auc"])
        percent = [[None if v is None else 100 * v for v in run] for run in per_sample]
        rows[name] = {"checkpoints": [os.path.abspath(p) for p in paths], "per_seed_auc": per_seed,
                      "seed_ci": seed_ci(per_seed), "bootstrap": sample_ci(percent)}
    train = open_dataset(args.data, "train", setting="unseen", training=False)
    for name, predictor in fitted_baselines(train).items():
        result = evaluate_predictor(predictor, test, progress=False, desc=name, return_samples=True)
        rows[name] = {"bootstrap": bootstrap_ci([100 * v for v in result["samples"]["auc"] if v is not None])}

    lines = [f"# Trained-pair test AUC ({args.name})", "",
             f"Data `{args.data}`, {len(test)} test samples of the pairs the unseen setting trains, Question0. "
             "Written by `benchmarks/seen_pair_auc.py`.", "",
             "| predictor | seeds | AUC % per seed | mean (95% CI over seeds) | 95% bootstrap over samples |",
             "|---|---:|---|---|---|"]
    for name, row in rows.items():
        b = row["bootstrap"]
        boot = f"{b['mean']:.1f} [{b['low']:.1f}, {b['high']:.1f}]"
        if "seed_ci" in row:
            s = row["seed_ci"]
            seeds = ", ".join(f"{v:.1f}" for v in row["per_seed_auc"])
            lines.append(f"| {name} | {len(row['per_seed_auc'])} | {seeds} | {s['mean']:.1f} [{s['low']:.1f}, "
                         f"{s['high']:.1f}] | {boot} |")
        else:
            lines.append(f"| {name} | – | – | – | {boot} |")
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, f"seen_pair_auc_{args.name}")
    atomic_write_text(stem + ".json", json.dumps({"data": os.path.abspath(args.data), "samples": len(test),
                                                  "rows": rows}, indent=2) + "\n")
    atomic_write_text(stem + ".md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {stem}.json, .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
