"""GEAL figures on geal-synth (issue 4, deliverable 8), written to benchmarks/results/:

1. accuracy: the full model (2D branch + CAM + GAFM, stages 1 and 2) against the 3D-only baseline
   (``use_2d: false``, stage 2 only), with the quickstart configuration and with a longer one (same
   model, LONGER_FACTOR x the objects and epochs). Each model is trained in the unseen setting (the
   LASO-Unseen held-out object-affordance pairs never reach training or validation) and scored on
   the test samples of the pairs it trained on ("seen": new object instances), of the held-out pairs
   ("unseen") and on the corrupted suite of the seen pairs (7 types x 5 levels, each type averaged
   over its levels). --separate-seen trains a second model per variant in the seen setting for the
   seen and corrupted rows, as the paper does (twice the training);
2. timing: the wall-time split of one stage-2 training step (2D backbone, rasterizer, PointNet++,
   text encoder, rest of the forward, backward, optimizer) for the quickstart model and the paper's.

Outputs: bench_geal.json (everything), bench_geal.md (the tables), bench_geal_accuracy.png,
bench_geal_corruptions.png, bench_geal_step_split.png. Training runs live under --work (outside the
repository) and are reused when present (a rerun only redoes what is missing).

Run:  python benchmarks/bench_geal.py                 # everything
      python benchmarks/bench_geal.py --part timing   # only the step split
This trains 4 small models (8 with --separate-seen); see --help for the knobs that bound its time.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")

# The longer configuration: the quickstart's model with LONGER_FACTOR times the geal-synth objects
# and the epochs of both stages. Kept modest so the figure fits in minutes on two cores; it is not the
# paper's 50-epoch schedule.
LONGER_FACTOR = 2


def run_configs(names, epochs_scale: float, objects: int = 0, val_samples: int = 0, max_steps: int = 0,
                model_overrides: dict = None) -> dict:
    """{name: RunConfig} for the accuracy runs.

    Args:
        names: "quickstart" and/or "longer".
        epochs_scale: multiplies every stage's epochs (both configurations), to fit a time budget.
        objects: > 0 replaces the quickstart's geal-synth object count (the longer one multiplies it).
            Either way at least 3 instances per geal-synth class are generated, so that train, test and
            validation (the 3rd instance) all hold samples.
        val_samples: > 0 caps the validation samples scored after each epoch (data.max_val_samples).
        max_steps: > 0 caps the optimisation steps per epoch (stage.max_steps_per_epoch).
        model_overrides: GEALConfig fields to change in the quickstart's model section.
    """
    from geal import config as config_module
    from geal.data.synth import SYNTH_CLASSES

    base = config_module.load("quickstart").to_dict()
    if objects > 0:
        base["data"]["synth_objects"] = objects
    base["data"]["synth_objects"] = max(base["data"]["synth_objects"], 3 * len(SYNTH_CLASSES))
    if val_samples > 0:
        base["data"]["max_val_samples"] = val_samples
    base["model"].update(model_overrides or {})
    if max_steps > 0:
        for stage in ("stage1", "stage2"):
            base[stage]["max_steps_per_epoch"] = max_steps
    configs = {}
    for name in names:
        raw = copy.deepcopy(base)
        factor = LONGER_FACTOR if name == "longer" else 1
        raw["data"]["synth_objects"] *= factor
        for stage in ("stage1", "stage2"):
            raw[stage]["epochs"] = max(1, int(round(raw[stage]["epochs"] * factor * epochs_scale)))
        configs[name] = config_module.from_dict(raw, source=f"bench config {name}")
    return configs


def train_variant(run_config, variant: str, setting: str, out_dir: str, data_root: str, log) -> tuple:
    """Trains (or reuses) one model; returns (stage-2 best checkpoint, seconds spent training)."""
    import dataclasses

    from geal.train import train_stage

    config = copy.deepcopy(run_config)
    config.data = dataclasses.replace(config.data, setting=setting)
    if variant == "3d_only":
        config.model = dict(config.model, use_2d=False, use_cam=False)
    best = os.path.join(out_dir, "stage2", "best.pt")
    marker = os.path.join(out_dir, "done.json")
    if os.path.isfile(best) and os.path.isfile(marker):
        with open(marker) as handle:
            done = json.load(handle)
        if done.get("config") == config.to_dict():
            log(f"reusing {best}")
            return best, done["seconds"]
    if os.path.isdir(out_dir):
        # An interrupted or differently configured run of this benchmark: start it again.
        shutil.rmtree(out_dir)
    start = time.perf_counter()
    stages = (2,) if variant == "3d_only" else (1, 2)
    for stage in stages:
        log(f"training {variant} ({setting}) stage {stage} -> {out_dir}")
        train_stage(config, stage, out_dir, data_root=data_root, progress=False, log=lambda m: None)
    seconds = time.perf_counter() - start
    with open(marker, "w") as handle:
        json.dump({"config": config.to_dict(), "seconds": seconds}, handle)
    return best, seconds


def pair_subset(dataset, held_out):
    """The samples of ``dataset`` whose (class, affordance) pair is (True) or is not (False) a
    LASO-Unseen pair; None keeps every sample."""
    from torch.utils.data import Subset

    from geal.data import LASO_UNSEEN_PAIRS

    if held_out is None:
        return dataset
    keep = [i for i in range(len(dataset))
            if ((dataset[i]["object_class"], dataset[i]["affordance"]) in LASO_UNSEEN_PAIRS) == held_out]
    return Subset(dataset, keep)


def evaluate_suite(model, suite: str, held_out: bool, max_samples: int) -> dict:
    """The corrupted suite on the seen-pair samples only (the pairs the model trained on)."""
    from geal.data import open_dataset
    from geal.evaluate import evaluate_model, read_corruption_manifest, summarize_corruptions

    entries, manifest = read_corruption_manifest(suite)
    per_level = {}
    for kind, level, folder in entries:
        dataset = pair_subset(open_dataset(folder, manifest.get("split", "test"), training=False), held_out)
        result = evaluate_model(model, dataset, batch_size=8, max_samples=max_samples, progress=False)
        per_level.setdefault(kind, {})[str(level)] = result["overall"]
    return summarize_corruptions(per_level)


def accuracy_part(args, log) -> dict:
    """Trains the two variants per configuration in the unseen setting (the held-out pairs never
    reach training or validation) and evaluates each model on the test samples of the pairs it
    trained on ("seen"), of the held-out pairs ("unseen"), and on the corrupted suite of the seen
    pairs. With --separate-seen a second model per variant is trained in the seen setting for the
    "seen" and corrupted rows (the paper's protocol; twice the training time)."""
    from geal.corrupt import write_suite
    from geal.data import open_dataset
    from geal.data.synth import generate
    from geal.evaluate import evaluate_model
    from geal.predict import load_model

    work = args.work
    protocol = "separate" if args.separate_seen else "shared"
    results = {"configs": {}, "longer_factor": LONGER_FACTOR, "epochs_scale": args.epochs_scale, "protocol": protocol,
               "arguments": {k: v for k, v in vars(args).items() if k != "out"}}
    for name, run_config in run_configs(args.configs, args.epochs_scale, args.objects, args.val_samples, args.max_steps,
                                         json.loads(args.model_overrides)).items():
        data = run_config.data
        data_root = os.path.join(work, f"geal-synth-{data.synth_objects}-{data.synth_seed}")
        if not os.path.isdir(data_root):
            generate(data_root, num_objects=data.synth_objects, seed=data.synth_seed, fmt=data.synth_format,
                     progress=False)
        suite = data_root + "-C"
        write_suite(data_root, suite, split="test", setting="seen", kinds=args.kinds, levels=args.levels,
                    progress=False)
        test = open_dataset(data_root, "test", setting="seen", training=False)
        entry = {"config": run_config.to_dict(), "data": data_root, "variants": {}}
        for variant in ("full", "3d_only"):
            row = {}
            settings = ("unseen", "seen") if args.separate_seen else ("unseen",)
            models = {}
            for setting in settings:
                out_dir = os.path.join(work, name, f"{variant}-{setting}")
                checkpoint, seconds = train_variant(run_config, variant, setting, out_dir, data_root, log)
                models[setting] = load_model(checkpoint).model
                row[f"train_seconds_{setting}"] = seconds
            seen_model = models.get("seen", models["unseen"])
            seen_filter = None if args.separate_seen else False  # a seen-setting model trained on every pair
            for split, model, held_out in (("seen", seen_model, seen_filter), ("unseen", models["unseen"], True)):
                result = evaluate_model(model, pair_subset(test, held_out), batch_size=8, progress=False)
                row[split] = result["overall"]
                row[f"{split}_per_affordance"] = result["per_affordance"]
                log(f"{name} {variant} {split}: aIoU {100 * result['overall']['aiou']:.1f} "
                    f"({result['num_samples']} samples)")
            corrupted = evaluate_suite(seen_model, suite, held_out=seen_filter, max_samples=args.corrupt_samples)
            row["corrupt"] = corrupted["mean"]
            row["corrupt_per_kind"] = corrupted["per_kind"]
            row["corrupt_per_level"] = corrupted["per_level"]
            log(f"{name} {variant} corrupt: aIoU {100 * (corrupted['mean']['aiou'] or 0):.1f}")
            entry["variants"][variant] = row
        results["configs"][name] = entry
    return results


def timing_part(args, log) -> dict:
    import torch

    from geal import config as config_module
    from geal.commands.bench import synth_batch
    from geal.models import GEAL
    from geal.pipeline_timing import time_stage2_steps

    results = {}
    for name, batch_size in (("quickstart", args.batch_size), ("default", args.default_batch_size)):
        if batch_size <= 0:
            continue
        run_config = config_module.load(name)
        torch.manual_seed(0)
        model = GEAL(run_config.model_config())
        batch = synth_batch(batch_size)
        log(f"timing a stage-2 step of the {name} model, batch {batch_size}")
        load_before = os.getloadavg()[0]
        results[name] = time_stage2_steps(model, batch, steps=args.steps, warmup=1, stage_cfg=run_config.stage2,
                                          progress=False)
        # Other processes on the machine stretch wall times: keep the 1-minute load averages with them.
        results[name]["load_average_1min"] = [load_before, os.getloadavg()[0]]
    return results


# --------------------------------------------------------------------------------------------------
# tables and figures


def _pct(value):
    return "—" if value is None else f"{100 * value:.1f}"


def accuracy_markdown(accuracy: dict) -> str:
    lines = ["## Full model vs 3D-only baseline on geal-synth", "",
             "AUC and aIoU in %, SIM higher is better, MAE lower is better. seen: test samples of the pairs "
             "the model trained on; unseen: test samples of the held-out LASO-Unseen pairs (never in training "
             "or validation); corrupt: the seen-pair test samples under the corruption suite, mean over types "
             "of each type's mean over its levels. train s: wall seconds of training (both stages).", "",
             "| config | model | split | AUC | aIoU | SIM | MAE | train s |", "|---|---|---|---:|---:|---:|---:|---:|"]
    for name, entry in accuracy["configs"].items():
        for variant, row in entry["variants"].items():
            for split in ("seen", "unseen", "corrupt"):
                m = row[split]
                trained = row.get(f"train_seconds_{split}", row.get("train_seconds_unseen") if split == "seen" else None)
                seconds = "" if split == "corrupt" or trained is None else f"{trained:.0f}"
                sim = "—" if m["sim"] is None else f"{m['sim']:.3f}"
                mae = "—" if m["mae"] is None else f"{m['mae']:.3f}"
                lines.append(f"| {name} | {variant} | {split} | {_pct(m['auc'])} | {_pct(m['aiou'])} | {sim} | "
                             f"{mae} | {seconds} |")
    lines += ["", "What was run (per configuration):", ""]
    for name, entry in accuracy["configs"].items():
        config, run = entry["config"], entry.get("run", {})
        arguments = run.get("arguments", {})
        steps = config["stage1"]["max_steps_per_epoch"]
        lines.append(
            f"- **{name}**: geal-synth {config['data']['synth_objects']} objects, stage 1 "
            f"{config['stage1']['epochs']} epochs, stage 2 {config['stage2']['epochs']} epochs, batch "
            f"{config['stage2']['batch_size']}, {'at most ' + str(steps) if steps else 'all'} steps per epoch, "
            f"{config['data']['max_val_samples'] or 'all'} validation samples per epoch; model section "
            f"`{json.dumps(config['model'])}`; protocol {run.get('protocol', '?')}; corrupted sets: "
            f"{len(arguments.get('kinds', []))} types x {len(arguments.get('levels', []))} levels, "
            f"{arguments.get('corrupt_samples') or 'all'} samples each.")
    lines += ["", "### aIoU % per corruption type (mean over levels)", ""]
    kinds = None
    for name, entry in accuracy["configs"].items():
        for variant, row in entry["variants"].items():
            if kinds is None:
                kinds = list(row["corrupt_per_kind"])
                lines += ["| config | model | " + " | ".join(kinds) + " |", "|---|---|" + "---:|" * len(kinds)]
            lines.append(f"| {name} | {variant} | " + " | ".join(_pct(row["corrupt_per_kind"][k]["aiou"]) for k in kinds) + " |")
    return "\n".join(lines) + "\n"


def plot_accuracy(accuracy: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    configs = list(accuracy["configs"])
    splits = ("seen", "unseen", "corrupt")
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    for axis, metric in zip(axes, ("aiou", "auc")):
        width = 0.8 / (2 * len(configs))
        x = np.arange(len(splits))
        for c, name in enumerate(configs):
            for v, variant in enumerate(("full", "3d_only")):
                row = accuracy["configs"][name]["variants"][variant]
                values = [100 * (row[s][metric] or 0.0) for s in splits]
                offset = (2 * c + v - (2 * len(configs) - 1) / 2) * width
                bars = axis.bar(x + offset, values, width, label=f"{variant} ({name})",
                                color=plt.cm.tab20(2 * v + (1 if c else 0)))
                axis.bar_label(bars, fmt="%.0f", fontsize=7)
        axis.set_xticks(x, splits)
        axis.set_ylabel(f"{metric.upper() if metric == 'auc' else 'aIoU'} %")
        axis.set_title(f"{'AUC' if metric == 'auc' else 'aIoU'} on geal-synth")
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_corruptions(accuracy: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = list(accuracy["configs"])
    figure, axes = plt.subplots(1, len(configs), figsize=(6 * len(configs), 4), squeeze=False)
    for axis, name in zip(axes[0], configs):
        for variant, style in (("full", "-"), ("3d_only", "--")):
            per_level = accuracy["configs"][name]["variants"][variant]["corrupt_per_level"]
            for index, (kind, levels) in enumerate(per_level.items()):
                xs = sorted(int(lv) for lv in levels)
                axis.plot(xs, [100 * levels[str(lv)]["aiou"] for lv in xs], style, marker="o", markersize=3,
                          color=plt.cm.tab10(index), label=kind if variant == "full" else None)
        axis.set_xticks([1, 2, 3, 4, 5])
        axis.set_xlabel("severity level")
        axis.set_ylabel("aIoU %")
        axis.set_title(f"{name}: full (solid) vs 3D-only (dashed)")
    axes[0][0].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_step_split(timing: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geal.pipeline_timing import PART_LABELS, PARTS

    names = list(timing)
    figure, axis = plt.subplots(figsize=(10, 1.2 + 0.9 * len(names)))
    for row, name in enumerate(names):
        left = 0.0
        for index, part in enumerate(PARTS):
            seconds = timing[name]["parts"][part]["mean_s"]
            axis.barh(row, seconds, left=left, color=plt.cm.tab10(index), label=PART_LABELS[part] if row == 0 else None)
            left += seconds
        axis.text(left, row, f" {left:.2f} s", va="center", fontsize=8)
    axis.set_yticks(range(len(names)),
                    [f"{n} (batch {timing[n]['batch_size']} x {timing[n]['num_points']})" for n in names])
    axis.set_xlabel("seconds per stage-2 step")
    axis.set_title("Wall-time split of one stage-2 training step (CPU)")
    axis.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35), ncol=3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def write_atomic(path: str, text: str) -> None:
    from geal.atomic import atomic_write

    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("all", "accuracy", "timing"), default="all")
    parser.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "geal-bench-work"),
                        help="folder of the training runs, data and corrupted suites (outside the repository; "
                             "reused by reruns; default: %(default)s)")
    parser.add_argument("--out", default=RESULTS, help="results folder (default benchmarks/results)")
    parser.add_argument("--configs", nargs="+", default=["quickstart", "longer"], choices=("quickstart", "longer"))
    parser.add_argument("--epochs-scale", type=float, default=1.0,
                        help="multiply every stage's epochs (to fit a time budget; reported in the JSON)")
    parser.add_argument("--kinds", nargs="+", default=None, help="corruption types (default: all 7)")
    parser.add_argument("--levels", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    parser.add_argument("--corrupt-samples", type=int, default=0, help="samples per corrupted set (0 = all)")
    parser.add_argument("--objects", type=int, default=0,
                        help="geal-synth objects of the quickstart configuration (0: the config's own)")
    parser.add_argument("--val-samples", type=int, default=16,
                        help="validation samples scored per epoch for model selection (default 16; 0 = all)")
    parser.add_argument("--max-steps", type=int, default=0,
                        help="cap on optimisation steps per epoch (0 = the whole training split)")
    parser.add_argument("--model-overrides", default="{}", metavar="JSON",
                        help="GEALConfig fields changed in the quickstart model, e.g. '{\"feature_dim\": 128}' "
                             "(recorded in the JSON with every other setting)")
    parser.add_argument("--separate-seen", action="store_true",
                        help="also train each variant in the seen setting for the seen / corrupted rows "
                             "(the paper's protocol, twice the training)")
    parser.add_argument("--steps", type=int, default=3, help="timed stage-2 steps")
    parser.add_argument("--batch-size", type=int, default=8, help="batch of the quickstart-model timing")
    parser.add_argument("--default-batch-size", type=int, default=2,
                        help="batch of the paper-size model timing (0 skips it)")
    args = parser.parse_args(argv)
    from geal.corrupt import CORRUPTIONS

    args.kinds = tuple(args.kinds or CORRUPTIONS)
    os.makedirs(args.out, exist_ok=True)
    json_path = os.path.join(args.out, "bench_geal.json")
    def log(message):
        print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)

    import platform

    import torch

    timing = accuracy = None
    if args.part in ("all", "timing"):
        start = time.perf_counter()
        timing = timing_part(args, log)
        timing_seconds = time.perf_counter() - start
    if args.part in ("all", "accuracy"):
        start = time.perf_counter()
        accuracy = accuracy_part(args, log)
        accuracy["seconds"] = time.perf_counter() - start

    # Merge into the results on disk (read now, not at start: another part may have finished meanwhile).
    results = {}
    if os.path.isfile(json_path):
        with open(json_path) as handle:
            results = json.load(handle)
    results["machine"] = {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                          "torch_threads": torch.get_num_threads(), "torch": torch.__version__}
    if timing is not None:
        results["timing"] = timing
        results["timing_seconds"] = timing_seconds
        plot_step_split(results["timing"], os.path.join(args.out, "bench_geal_step_split.png"))
    if accuracy is not None:
        previous = results.get("accuracy", {}).get("configs", {})
        # A run of some configurations keeps the others' earlier results (each records its own settings).
        for name, entry in accuracy["configs"].items():
            entry["run"] = {k: accuracy[k] for k in accuracy if k != "configs"}
        accuracy["configs"] = {**{k: v for k, v in previous.items() if k not in accuracy["configs"]},
                               **accuracy["configs"]}
        order = ("quickstart", "longer")
        accuracy["configs"] = dict(sorted(accuracy["configs"].items(), key=lambda kv: order.index(kv[0])))
        results["accuracy"] = accuracy
        plot_accuracy(results["accuracy"], os.path.join(args.out, "bench_geal_accuracy.png"))
        plot_corruptions(results["accuracy"], os.path.join(args.out, "bench_geal_corruptions.png"))
    results["date_utc"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    write_atomic(json_path, json.dumps(results, indent=2) + "\n")

    from geal.pipeline_timing import timing_markdown

    sections = ["# GEAL benchmarks on geal-synth", "",
                f"Machine: {results['machine']['platform']}, {results['machine']['cpu_count']} CPUs, "
                f"torch {results['machine']['torch']} ({results['machine']['torch_threads']} threads). "
                f"Written {results['date_utc']} UTC by benchmarks/bench_geal.py.", ""]
    if "timing" in results:
        for name, timing in results["timing"].items():
            sections.append(timing_markdown(timing, title=f"Stage-2 step wall-time split: {name} model"))
            if "load_average_1min" in timing:
                before, after = timing["load_average_1min"]
                sections.append(f"1-minute load average before / after: {before:.1f} / {after:.1f} "
                                f"on {results['machine']['cpu_count']} CPUs (other processes stretch wall times).\n")
        sections.append("![step split](bench_geal_step_split.png)\n")
    if "accuracy" in results:
        sections.append(accuracy_markdown(results["accuracy"]))
        sections.append("![accuracy](bench_geal_accuracy.png)\n\n![corruptions](bench_geal_corruptions.png)\n")
    text = "\n".join(sections)
    write_atomic(os.path.join(args.out, "bench_geal.md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
