"""Stage-2 training-step time of this checkout against an older revision, in one run.

Issue 10 asks for a stage-2 step >= 4x faster than the old code path, measured side by side. This
script times the trainer's own step (geal.train.StageRunner.losses_of, backward, Adam) on the real
training batches of the quickstart (geal-synth, 76 objects, batches of 8 grouped by object, as the
quickstart trains them) and, for reference, on batches of 8 distinct clouds.

Both sides run in fresh subprocesses of this same script, alternating (new, old, new, old, ...), so
machine load hits both alike:

- **new**: the `geal` package of this checkout;
- **old**: `geal` of ``--baseline`` (a git revision, checked out into a temporary worktree), with
  *this* checkout's `geal_splat` (the compiled rasterizer): the comparison is of the model and
  training code, not of two rasterizer builds.

The 2D backbone's features are computed before the clock starts, as the on-disk feature cache
gives them to every epoch after the first. The first step's loss of both sides is printed too:
with the same seed and batch they agree up to float rounding, except where a change is meant to
alter the arithmetic (documented in the output).

    python benchmarks/bench_train_step.py --baseline 0e342ea --threads 2

One side's operator profile (this checkout only, no comparison):

    python benchmarks/bench_train_step.py --worker --profile --json-out /tmp/step.json --threads 1

Writes --out/train_step.json and train_step.md (atomically).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)


def worker(args) -> dict:
    """Times `args.steps` steps (after one warm-up) in this process; returns figures as a dict."""
    import torch

    torch.set_num_threads(args.threads)
    import geal
    from geal.config import load
    from geal.data import collate_samples, open_dataset
    from geal.data.synth import generate
    from geal.models import GEAL
    from geal.train import DistInfo, EpochOrder, StageRunner, build_optimizer

    run_config = load(args.config)
    stage_cfg = run_config.stage2
    with tempfile.TemporaryDirectory(prefix="geal-step-") as folder:
        generate(folder, num_objects=run_config.data.synth_objects, seed=run_config.data.synth_seed,
                 fmt="laso", progress=False)
        dataset = open_dataset(folder, "train", setting="seen", training=True, seed=run_config.seed)
        groups = None
        if args.batches == "grouped":
            by_shape: dict = {}
            for index, entry in enumerate(dataset.entries):
                by_shape.setdefault(entry[0], []).append(index)
            groups = list(by_shape.values())
        order = EpochOrder(len(dataset), args.batch_size, run_config.seed, DistInfo(), groups=groups)
        batches = [collate_samples([dataset[i] for i in indices]) for indices in order.batches(0)]
    batches = [b for b in batches if b["points"].shape[0] == args.batch_size][: args.steps + 1]
    torch.manual_seed(0)
    model = GEAL(run_config.model_config())
    trainable = model.set_stage(2)
    optimizer, _ = build_optimizer(model, trainable, stage_cfg)
    runner = StageRunner(model, 2, stage_cfg, cache=None, target_cache=None, device=torch.device("cpu"))
    model.train()
    with torch.no_grad():
        features = [model.backbone_features(b["points"]) if model.config.use_2d else None for b in batches]
    times, cpu, losses = [], [], []
    for index, (batch, feats) in enumerate(zip(batches, features)):
        runner.backbone_features = lambda points, _f=feats: _f
        start, start_cpu = time.perf_counter(), time.process_time()
        loss = runner.losses_of(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if index:  # the first step warms up allocators and thread pools
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        losses.append(float(loss))
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        batch, feats = batches[1], features[1]
        runner.backbone_features = lambda points: feats
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            loss = runner.losses_of(batch)["loss"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
        print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=25))
    clouds = [len({b["points"][i].numpy().tobytes() for i in range(args.batch_size)}) for b in batches[1:]]
    return {"geal": os.path.dirname(geal.__file__), "step_s": times, "cpu_s": cpu, "losses": losses,
            "distinct_clouds": clouds}


def run_side(side: str, args, pythonpath: str, config: str) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as handle:
        out = handle.name
    env = dict(os.environ, PYTHONPATH=pythonpath, OMP_NUM_THREADS=str(args.threads))
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--json-out", out, "--threads", str(args.threads),
           "--steps", str(args.steps), "--batch-size", str(args.batch_size), "--config", config,
           "--batches", args.batches]
    try:
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        with open(out, encoding="utf-8") as f:
            result = json.load(f)
    except subprocess.CalledProcessError as error:
        raise SystemExit(f"{side} worker failed:\n{error.stderr[-3000:]}") from None
    finally:
        os.unlink(out)
    return result


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else what `platform` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def baseline_tree(revision: str, folder: str) -> str:
    """A worktree of `revision` whose geal_splat is this checkout's (a symlink)."""
    subprocess.run(["git", "-C", REPO, "worktree", "add", "--detach", folder, revision], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    import shutil

    shutil.rmtree(os.path.join(folder, "geal_splat"))
    os.symlink(os.path.join(REPO, "geal_splat"), os.path.join(folder, "geal_splat"))
    return folder


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="0e342ea", help="git revision of the old code path")
    parser.add_argument("--config", default="quickstart",
                        help="run configuration (shipped name or YAML file) whose model and stage 2 are timed")
    parser.add_argument("--baseline-config", default=None,
                        help="the old side's configuration, if not --config (e.g. the old shipped quickstart: "
                             "compares the quickstart as shipped then and now, a model change included)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=4, help="timed steps per worker (after one warm-up)")
    parser.add_argument("--repeats", type=int, default=3, help="workers per side, alternating")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batches", choices=("grouped", "distinct"), default="grouped")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    parser.add_argument("--profile", action="store_true",
                        help="with --worker: print torch.profiler's operator table of one step")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json-out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        result = worker(args)
        with open(args.json_out, "w", encoding="utf-8") as f:
            json.dump(result, f)
        return 0

    sys.path.insert(0, REPO)
    from geal.atomic import atomic_write

    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="geal-baseline-") as tmp:
        old_root = baseline_tree(args.baseline, os.path.join(tmp, "tree"))
        try:
            sides = {"new": [], "old": []}
            for repeat in range(args.repeats):
                for side, path, config in (("new", REPO, args.config),
                                           ("old", old_root, args.baseline_config or args.config)):
                    print(f"repeat {repeat + 1}/{args.repeats}: {side} ...", flush=True)
                    sides[side].append(run_side(side, args, path, config))
        finally:
            subprocess.run(["git", "-C", REPO, "worktree", "remove", "--force", old_root], check=False,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    summary = {}
    for side, runs in sides.items():
        steps = [t for r in runs for t in r["step_s"]]
        summary[side] = {"median_step_s": statistics.median(steps), "steps": steps,
                         "median_cpu_s": statistics.median([t for r in runs for t in r["cpu_s"]]),
                         "first_losses": runs[0]["losses"][:3], "distinct_clouds": runs[0]["distinct_clouds"]}
    speedup = summary["old"]["median_step_s"] / summary["new"]["median_step_s"]
    cpu = cpu_model()
    result = {"baseline": args.baseline, "config": args.config,
              "baseline_config": args.baseline_config or args.config, "batch_size": args.batch_size,
              "batches": args.batches, "threads": args.threads, "cpu": cpu, "load_before": load,
              "load_after": os.getloadavg(), "sides": summary, "speedup": speedup}
    models = (f"model `{args.config}`" if not args.baseline_config else
              f"new side's model `{args.config}`, old side's `{args.baseline_config}`")
    lines = [f"# Stage-2 step, this checkout vs {args.baseline}", "",
             f"{models}, batch {args.batch_size} ({args.batches} batches: distinct clouds per batch "
             f"{summary['new']['distinct_clouds']}), {args.threads} threads, {cpu}, load "
             f"{load[0]:.2f} before / {result['load_after'][0]:.2f} after; {args.repeats} alternating workers per "
             f"side x {args.steps} timed steps; 2D backbone features precomputed (the feature cache).", "",
             "| code | median step s | median CPU s | first losses |", "|---|---:|---:|---|"]
    for side in ("old", "new"):
        s = summary[side]
        lines.append(f"| {side} | {s['median_step_s']:.3f} | {s['median_cpu_s']:.3f} | "
                     f"{', '.join(f'{v:.5f}' for v in s['first_losses'])} |")
    lines += ["", f"**Speed-up: {speedup:.2f}x** (old median / new median)."]
    os.makedirs(args.out, exist_ok=True)
    label = os.path.splitext(os.path.basename(args.config))[0]
    if args.baseline_config:
        label += "_vs_" + os.path.splitext(os.path.basename(args.baseline_config))[0]
    stem = os.path.join(args.out, f"train_step_{label}_{args.batches}")
    with atomic_write(stem + ".json", "w", encoding="utf-8") as f:
        json.dump(result, f, indent=2)
    with atomic_write(stem + ".md", "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
