"""The quickstart's figures over seeds: one row per finished `geal quickstart` run folder (issue 10).

A quickstart is one draw of geal-synth and one training (``--seed`` sets both), so its report is one
sample of what the configuration gives. This collects several run folders' results (seen / unseen
AUC and aIoU, the question-conditioning figures, the selected epoch) into one table, with the mean
and a 95% Student-t interval over the runs (geal.metrics.seed_ci), and marks issue 10's question
floors (median correlation <= 0.5, own-question lead >= 10 AUC points) per run. A second table sets
each run against its own baselines (results/baselines.json: the same test samples): the model's AUC
minus the height-profile prior's on seen pairs, and minus the height rule's and the prior's on unseen
pairs (issue 10's unseen floors: +10 and +5 points), with the test set sizes and the run's wall time.

    for s in 0 1 2; do geal quickstart --out runs/qs$s --seed $s; done
    python benchmarks/quickstart_seeds.py runs/qs0 runs/qs1 runs/qs2 [--label "shipped config"] [--out FILE.md]

Prints the markdown table (and writes it atomically with --out).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

CORRELATION_FLOOR, LEAD_FLOOR = 0.5, 0.10


def run_row(folder: str) -> dict:
    """The figures of one finished quickstart run folder."""
    results = os.path.join(folder, "results")
    missing = [name for name in ("seen.json", "question_conditioning.json") if not os.path.exists(os.path.join(results, name))]
    if missing:
        raise SystemExit(f"{folder}: not a finished quickstart run (no results/{', results/'.join(missing)})")

    def load(name):
        path = os.path.join(results, name)
        if not os.path.exists(path):
            return None
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)

    from geal.config import load as load_config

    seen, unseen, question = load("seen.json"), load("unseen.json"), load("question_conditioning.json")
    baselines, timings = load("baselines.json") or {}, load("timings.json") or {}

    def baseline_auc(name, split):
        entry = baselines.get(name, {}).get(split)
        return entry["overall"]["auc"] if entry else None
    seed = load_config(os.path.join(folder, "config.yaml")).seed
    best_epoch = None
    epochs = os.path.join(folder, "stage2", "epochs.csv")
    if os.path.exists(epochs):
        with open(epochs, encoding="utf-8") as handle:
            best = [row for row in csv.DictReader(handle) if row.get("best") == "1"]
        best_epoch = int(best[-1]["epoch"]) if best else None
    return {"folder": folder, "seed": seed, "best_epoch": best_epoch,
            "seen_auc": seen["overall"]["auc"], "seen_aiou": seen["overall"]["aiou"],
            "unseen_auc": unseen["overall"]["auc"] if unseen else None,
            "unseen_aiou": unseen["overall"]["aiou"] if unseen else None,
            "correlation": question["median_correlation"], "lead": question["own_minus_other"],
            "seen_samples": seen["overall"].get("count"), "unseen_samples": unseen["overall"].get("count") if unseen else None,
            "prior_seen_auc": baseline_auc("height_profile_prior", "seen"),
            "height_unseen_auc": baseline_auc("height", "unseen"),
            "prior_unseen_auc": baseline_auc("height_profile_prior", "unseen"),
            "wall_min": timings["total"] / 60 if "total" in timings else None}


def _difference(a, b):
    return None if a is None or b is None else a - b


def _mean_cell(values: list, scale: float, fmt: str) -> str:
    from geal.metrics import seed_ci

    ci = seed_ci([v for v in values if v is not None])
    if ci["mean"] is None:
        return "—"
    if ci["low"] is None:
        return f"{scale * ci['mean']:{fmt}}"
    return f"{scale * ci['mean']:{fmt}} ({scale * ci['low']:{fmt}}–{scale * ci['high']:{fmt}})"


def baselines_markdown(rows: list) -> str:
    """Each run against its own baselines on the same test samples (AUC points), with the set sizes."""
    def cell(x, fmt="+.1f", scale=100):
        return "—" if x is None else f"{scale * x:{fmt}}"

    def count(n):
        return "—" if n is None else str(n)

    lines = ["| seed | seen / unseen samples | prior, seen AUC % | model − prior, seen | height, unseen AUC % | "
             "model − height, unseen | model − prior, unseen | wall min |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    diffs = [(_difference(r["seen_auc"], r["prior_seen_auc"]), _difference(r["unseen_auc"], r["height_unseen_auc"]),
              _difference(r["unseen_auc"], r["prior_unseen_auc"])) for r in rows]
    for r, (seen_prior, unseen_height, unseen_prior) in zip(rows, diffs):
        lines.append(f"| {r['seed']} | {count(r['seen_samples'])} / {count(r['unseen_samples'])} | "
                     f"{cell(r['prior_seen_auc'], '.1f')} | {cell(seen_prior)} | {cell(r['height_unseen_auc'], '.1f')} | "
                     f"{cell(unseen_height)} | {cell(unseen_prior)} | {cell(r['wall_min'], '.1f', 1)} |")
    seen_prior, unseen_height, unseen_prior = (_mean_cell(list(column), 100, "+.1f") for column in zip(*diffs))
    lines.append(f"| mean (95% CI over runs) | | | {seen_prior} | | {unseen_height} | {unseen_prior} | |")
    return "\n".join(lines) + "\n"


def markdown(rows: list, label: str) -> str:
    def pct(x):
        return "—" if x is None else f"{100 * x:.1f}"

    lines = [f"**{label}** ({len(rows)} runs)", "",
             "| seed | selected epoch | seen AUC % | seen aIoU % | unseen AUC % | unseen aIoU % | median corr. | lead | "
             "question floors |", "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        holds = r["correlation"] <= CORRELATION_FLOOR and r["lead"] >= LEAD_FLOOR
        lines.append(f"| {r['seed']} | {r['best_epoch'] or '—'} | {pct(r['seen_auc'])} | {pct(r['seen_aiou'])} | "
                     f"{pct(r['unseen_auc'])} | {pct(r['unseen_aiou'])} | {r['correlation']:.3f} | {pct(r['lead'])} | "
                     f"{'hold' if holds else '**miss**'} |")
    cells = [_mean_cell([r[key] for r in rows], 100 if as_pct else 1, ".1f" if as_pct else ".3f")
             for key, as_pct in (("seen_auc", True), ("seen_aiou", True), ("unseen_auc", True), ("unseen_aiou", True),
                                 ("correlation", False), ("lead", True))]
    lines.append("| mean (95% CI over runs) | | " + " | ".join(cells) + " | |")
    if any(r["prior_seen_auc"] is not None or r["height_unseen_auc"] is not None for r in rows):
        lines += ["", "Against the run's own baselines (AUC points, the same test samples):", "", baselines_markdown(rows).rstrip("\n")]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="finished `geal quickstart --out` folders")
    ap.add_argument("--label", default="geal quickstart")
    ap.add_argument("--out", default=None, help="also write the table to this markdown file")
    args = ap.parse_args(argv)
    text = markdown([run_row(folder) for folder in args.folders], args.label)
    print(text)
    if args.out:
        from geal.atomic import atomic_write_text

        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
