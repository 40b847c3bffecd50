"""The quickstart's figures over seeds: one row per finished `geal quickstart` run folder (issue 10).

A quickstart is one draw of geal-synth and one training (``--seed`` sets both), so its report is one
sample of what the configuration gives. This collects several run folders' results (seen / unseen
AUC and aIoU, the question-conditioning figures, the selected epoch) into one table, with the mean
and a 95% Student-t interval over the runs (geal.metrics.seed_ci), and marks issue 10's question
floors (median correlation <= 0.5, own-question lead >= 10 AUC points) per run.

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
            "correlation": question["median_correlation"], "lead": question["own_minus_other"]}


def markdown(rows: list, label: str) -> str:
    from geal.metrics import seed_ci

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
    cells = []
    for key, as_pct in (("seen_auc", True), ("seen_aiou", True), ("unseen_auc", True), ("unseen_aiou", True),
                        ("correlation", False), ("lead", True)):
        values = [r[key] for r in rows if r[key] is not None]
        ci = seed_ci(values)
        scale, fmt = (100, ".1f") if as_pct else (1, ".3f")
        if ci["mean"] is None:
            cells.append("—")
        elif ci["low"] is None:
            cells.append(f"{scale * ci['mean']:{fmt}}")
        else:
            cells.append(f"{scale * ci['mean']:{fmt}} ({scale * ci['low']:{fmt}}–{scale * ci['high']:{fmt}})")
    lines.append("| mean (95% CI over runs) | | " + " | ".join(cells) + " | |")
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
