"""Stage-1 epoch time of this checkout against an older revision, in one run (issue 10, item 3).

A stage-1 step is cheap (the 2D backbone's features come from the on-disk cache); what an epoch
costs beyond its steps is the frozen text encoder on the 12 per-view prompts of every sample, new
questions each epoch. So this times whole epochs, not steps: `geal train --stage 1 --epochs 1`
of the given configuration, in alternating subprocesses of the two code paths, sharing one data
folder and one backbone feature cache (filled by a first, untimed run). It reports the epoch
seconds the trainer logs (training + validation) and each process's CPU time, with the training and
validation losses of both sides (they must agree up to float rounding).

Run:  python benchmarks/bench_stage1_epoch.py --baseline d5ec25c --repeats 2 --threads 1
Writes benchmarks/results/stage1_epoch_<baseline>.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, HERE)

from bench_train_step import baseline_tree, cpu_model  # noqa: E402  (the same old-side worktree)

EPOCH_LINE = re.compile(r"stage 1 epoch 1: train loss ([0-9.]+), val loss ([0-9.]+).*?, ([0-9.]+)s")


def run_epoch(root: str, config: str, out: str, threads: int) -> dict:
    """One `geal train --stage 1 --epochs 1 --overwrite` with `root`'s geal; its epoch line and CPU time."""
    code = ("import sys, geal; assert geal.__file__.startswith(sys.argv[1]), geal.__file__; "
            "from geal.cli import main; sys.exit(main(sys.argv[2:]))")
    env = dict(os.environ, PYTHONPATH=root, OMP_NUM_THREADS=str(threads))
    before = os.times()
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, root, "train", "--stage", "1", "--config", config,
                           "--out", out, "--epochs", "1", "--no-progress", "--overwrite"],
                          cwd=tempfile.gettempdir(),  # not the repository: `-c` puts the cwd first on sys.path
                          env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = os.times()
    match = EPOCH_LINE.search(proc.stdout + proc.stderr)
    if proc.returncode or not match:
        raise SystemExit(f"{root}: training failed (rc {proc.returncode}):\n{(proc.stdout + proc.stderr)[-3000:]}")
    return {"epoch_s": float(match.group(3)), "train_loss": float(match.group(1)), "val_loss": float(match.group(2)),
            "process_wall_s": wall, "process_cpu_s": (after.children_user + after.children_system)
            - (before.children_user + before.children_system)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="d5ec25c", help="git revision of the old code path")
    parser.add_argument("--config", default="quickstart", help="run configuration (shipped name or YAML)")
    parser.add_argument("--repeats", type=int, default=2, help="epochs per side, alternating")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args()
    sys.path.insert(0, REPO)
    from geal.atomic import atomic_write

    load = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory(prefix="geal-stage1-") as tmp:
        run_dir = os.path.join(tmp, "run")
        old_root = baseline_tree(args.baseline, os.path.join(tmp, "tree"))
        try:
            print("untimed first run (generates geal-synth, fills the backbone feature cache) ...", flush=True)
            run_epoch(REPO, args.config, run_dir, args.threads)
            sides = {"new": [], "old": []}
            for repeat in range(args.repeats):
                for side, root in (("old", old_root), ("new", REPO)):
                    sides[side].append(run_epoch(root, args.config, run_dir, args.threads))
                    load.append(os.getloadavg()[0])
                    print(f"repeat {repeat + 1}/{args.repeats} {side}: {sides[side][-1]}", flush=True)
        finally:
            subprocess.run(["git", "-C", REPO, "worktree", "remove", "--force", old_root], check=False,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    summary = {side: {"median_epoch_s": statistics.median(r["epoch_s"] for r in runs),
                      "median_process_cpu_s": statistics.median(r["process_cpu_s"] for r in runs),
                      "losses": [(r["train_loss"], r["val_loss"]) for r in runs], "runs": runs}
               for side, runs in sides.items()}
    speedup = summary["old"]["median_epoch_s"] / summary["new"]["median_epoch_s"]
    cpu = cpu_model()
    result = {"baseline": args.baseline, "config": args.config, "threads": args.threads, "cpu": cpu,
              "load": load, "sides": summary, "speedup": speedup,
              "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    lines = [f"# Stage-1 epoch, this checkout vs {args.baseline}", "",
             f"`{args.config}`, {args.threads} thread(s), {cpu}, load {min(load):.2f}–{max(load):.2f}, "
             f"{result['date_utc']} UTC; {args.repeats} alternating epochs per side (backbone features from the cache).", "",
             "| code | median epoch s (train + validation) | median process CPU s | train / val loss |",
             "|---|---:|---:|---|"]
    for side in ("old", "new"):
        s = summary[side]
        lines.append(f"| {side} | {s['median_epoch_s']:.1f} | {s['median_process_cpu_s']:.1f} | "
                     f"{s['losses'][0][0]:.4f} / {s['losses'][0][1]:.4f} |")
    lines += ["", f"**Speed-up: {speedup:.2f}x** (old median epoch / new median epoch)."]
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, f"stage1_epoch_{args.baseline}")
    with atomic_write(stem + ".json", "w", encoding="utf-8") as handle:
        handle.write(json.dumps(result, indent=2) + "\n")
    with atomic_write(stem + ".md", "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
