"""The trainer's own stage-2 epochs, this checkout against an older revision, in alternating runs.

`bench_train_step.py` times one step on a few fixed batches, warmed up. A user waits for
`geal train`, whose epochs also hold different batches every step, the validation pass and the
checkpoints. This runs `geal train --stage 2` itself for a few epochs from one stage-1 checkpoint
and its feature cache (those of a quickstart run), for both checkouts in fresh processes that
alternate (new, old, new, old, ...), and times, inside the trainer:

- every training step (from one batch's `load_batch` to the next, or to the validation pass), as
  wall time and as the process's CPU time (all threads);
- the validation passes;
- each epoch as `epochs.csv` records it.

The first epoch's steps are reported apart: they fill the per-cloud memos and the text cache.

Each worker checks that it imported `geal` from the checkout it stands for: `python -m` and a
script's own folder put the working directory first on `sys.path`, and an earlier A/B of this kind
timed one checkout twice for that reason. The first training losses of the two sides are printed;
they differ where the revisions draw other random numbers (dropout masks).

    python benchmarks/bench_trainer_epochs.py --baseline 5afaa10 --run runs/quickstart --epochs 3 --rounds 3

Writes --out/trainer_epochs_vs_<baseline>.json and .md (atomically).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)


def worker(root: str, run: str, epochs: int, threads: int, json_out: str) -> None:
    """Trains stage 2 for `epochs` epochs with the `geal` of `root`; writes its timings to json_out."""
    import geal

    found = os.path.dirname(os.path.dirname(os.path.abspath(geal.__file__)))
    if os.path.realpath(found) != os.path.realpath(root):
        raise SystemExit(f"imported geal from {found}, not from the checkout {root}")
    import torch

    torch.set_num_threads(threads)
    import geal.train as train
    from geal.cli import main as cli_main

    events: list = []  # ("load" | "val_start" | "val_end", wall, cpu)
    inside_validation = [False]
    load_batch, validate = train.load_batch, train.validate

    def timed_load_batch(*a, **k):
        if not inside_validation[0]:
            events.append(("load", time.perf_counter(), time.process_time()))
        return load_batch(*a, **k)

    def timed_validate(*a, **k):
        events.append(("val_start", time.perf_counter(), time.process_time()))
        inside_validation[0] = True
        try:
            return validate(*a, **k)
        finally:
            inside_validation[0] = False
            events.append(("val_end", time.perf_counter(), time.process_time()))

    train.load_batch, train.validate = timed_load_batch, timed_validate
    out = tempfile.mkdtemp(prefix="trainer_epochs_")
    try:
        code = cli_main(["train", "--stage", "2", "--config", os.path.join(run, "config.yaml"),
                         "--init", os.path.join(run, "stage1", "best.pt"), "--out", out,
                         "--cache", os.path.join(run, "feature_cache"), "--epochs", str(epochs), "--no-progress"])
        if code not in (None, 0):
            raise SystemExit(f"geal train returned {code}")
        with open(os.path.join(out, "stage2", "epochs.csv"), encoding="utf-8") as f:
            epoch_seconds = [float(row["seconds"]) for row in csv.DictReader(f)]
        with open(os.path.join(out, "stage2", "steps.csv"), encoding="utf-8") as f:
            first_losses = [float(row["loss"]) for _, row in zip(range(3), csv.DictReader(f))]
    finally:
        shutil.rmtree(out, ignore_errors=True)

    steps, validations, epoch = [], [], 0
    for (kind, wall, cpu), (next_kind, next_wall, next_cpu) in zip(events, events[1:]):
        if kind == "load" and next_kind in ("load", "val_start"):
            steps.append({"epoch": epoch, "wall": next_wall - wall, "cpu": next_cpu - cpu})
        if kind == "val_start" and next_kind == "val_end":
            validations.append(next_wall - wall)
            epoch += 1
    with open(json_out, "w", encoding="utf-8") as f:
        json.dump({"steps": steps, "validations": validations, "epoch_seconds": epoch_seconds,
                   "first_losses": first_losses}, f)


def run_side(tree: str, args) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as handle:
        out = handle.name
    env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS=str(args.threads))
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", tree, "--run", os.path.abspath(args.run),
           "--epochs", str(args.epochs), "--threads", str(args.threads), "--json-out", out]
    try:
        # cwd outside both trees: the script's folder, not the cwd, is sys.path[0] here, but a
        # `python -m` user of this pattern would import from the cwd.
        subprocess.run(cmd, env=env, check=True, cwd=tempfile.gettempdir(), stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True)
        with open(out, encoding="utf-8") as f:
            return json.load(f)
    except subprocess.CalledProcessError as error:
        raise SystemExit(f"worker for {tree} failed:\n{error.stderr[-3000:]}") from None
    finally:
        os.unlink(out)


def summarise(results: list) -> dict:
    warm = [s for r in results for s in r["steps"] if s["epoch"] > 0]
    cold = [s for r in results for s in r["steps"] if s["epoch"] == 0]
    later_epochs = [sec for r in results for sec in r["epoch_seconds"][1:]]
    return {"warm_steps": len(warm),
            "step_wall_s": statistics.median(s["wall"] for s in warm) if warm else None,
            "step_cpu_s": statistics.median(s["cpu"] for s in warm) if warm else None,
            "first_epoch_step_wall_s": statistics.median(s["wall"] for s in cold) if cold else None,
            "validation_s": statistics.median(v for r in results for v in r["validations"]),
            "epoch_s_after_first": statistics.median(later_epochs) if later_epochs else None,
            "first_epoch_s": statistics.median(r["epoch_seconds"][0] for r in results),
            "first_losses": results[0]["first_losses"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="5afaa10", help="git revision of the old code")
    parser.add_argument("--run", default=os.path.join(REPO, "runs", "quickstart"),
                        help="a quickstart run folder: config.yaml, stage1/best.pt, feature_cache/")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2, help="runs per side, alternating")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    parser.add_argument("--worker", metavar="ROOT", help=argparse.SUPPRESS)
    parser.add_argument("--json-out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, args.run, args.epochs, args.threads, args.json_out)
        return 0
    for need in ("config.yaml", os.path.join("stage1", "best.pt"), "feature_cache"):
        if not os.path.exists(os.path.join(args.run, need)):
            parser.error(f"--run {args.run} has no {need} (run `geal quickstart` first, or point --run at its output)")
    if args.epochs < 2:
        parser.error("--epochs must be >= 2: the first epoch fills the caches and is reported apart")

    sys.path.insert(0, HERE)
    sys.path.insert(0, REPO)
    from bench_train_step import baseline_tree, cpu_model

    from geal.evaluate import write_results

    old_tree = tempfile.mkdtemp(prefix="trainer_epochs_old_")
    os.rmdir(old_tree)
    baseline_tree(args.baseline, old_tree)  # both sides use this checkout's rasterizer build
    try:
        load = [os.getloadavg()[0]]
        runs = {"new": [], "old": []}
        for r in range(args.rounds):
            for side, tree in (("new", REPO), ("old", old_tree)):
                print(f"round {r + 1}/{args.rounds}: {side} ...", flush=True)
                runs[side].append(run_side(tree, args))
        load.append(os.getloadavg()[0])
    finally:
        subprocess.run(["git", "-C", REPO, "worktree", "remove", "--force", old_tree], check=False,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    summary = {side: summarise(results) for side, results in runs.items()}
    doc = {"baseline": args.baseline, "run": os.path.abspath(args.run), "epochs": args.epochs, "rounds": args.rounds,
           "threads": args.threads, "cpu": cpu_model(), "load": load,
           "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "summary": summary, "runs": runs}
    o, n = summary["old"], summary["new"]
    lines = [f"# The trainer's stage-2 epochs, this checkout vs {args.baseline}", "",
             f"`geal train --stage 2` from {args.run}'s stage-1 checkpoint and feature cache, {args.epochs} epochs, "
             f"{args.rounds} alternating runs per side, {args.threads} threads, {doc['cpu']}, load {load[0]:.2f} before / "
             f"{load[1]:.2f} after, {doc['started']}. Steps after the first epoch (warm memos); medians.", "",
             "| code | step wall s | step CPU s | first-epoch step wall s | validation s | epoch s (after the first) | "
             "first epoch s | first training losses |", "|---|---:|---:|---:|---:|---:|---:|---|"]
    for side in ("old", "new"):
        s = summary[side]
        lines.append(f"| {side} | {s['step_wall_s']:.3f} | {s['step_cpu_s']:.3f} | {s['first_epoch_step_wall_s']:.3f} | "
                     f"{s['validation_s']:.2f} | {s['epoch_s_after_first']:.2f} | {s['first_epoch_s']:.2f} | "
                     f"{', '.join(f'{v:.5f}' for v in s['first_losses'])} |")
    lines += ["", f"**Step: {o['step_wall_s'] / n['step_wall_s']:.2f}x wall, {o['step_cpu_s'] / n['step_cpu_s']:.2f}x CPU; "
              f"epoch: {o['epoch_s_after_first'] / n['epoch_s_after_first']:.2f}x** (old / new)."]
    write_results(args.out, f"trainer_epochs_vs_{args.baseline}", doc, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
