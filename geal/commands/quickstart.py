"""`geal quickstart`: the whole pipeline on generated data, in minutes on a laptop CPU.

It generates geal-synth, trains stage 1 and stage 2 with the quickstart configuration, evaluates
the best stage-2 checkpoint (chosen on validation) on the seen and unseen test sets and on the
corruption suite, and writes a report folder: report.md (markdown tables), loss_curves.png,
heatmaps.png (predictions next to the ground truth) and the JSON results.

Seen and unseen come from one training run on the *unseen* setting's training split (the held-out
object-affordance pairs of SPEC §5 removed from training and validation): "seen" is the test samples
of the pairs that were trained on, "unseen" the test samples of the held-out pairs.
"""
import json
import os

DEFAULT_OUT = "runs/quickstart"

DESCRIPTION = """\
Run GEAL end to end on generated data: generate geal-synth, train stage 1 and stage 2 (quickstart
configuration), evaluate seen / unseen / the corruption suite, and write a report folder
(report.md, loss_curves.png, heatmaps.png, results/*.json). About 12 minutes on 2 quiet CPU cores
(7.6 min measured on 2 threads of a Zen 5 EPYC, nothing else running; older CPUs take up to 1.6x that) and
about 30 when other jobs keep the machine busy; README states the machines, the loads and which figures are
scaled. Rerunning with the same --out reuses finished steps (data, suite) and resumes training.
"""


DEFAULT_THREADS = 2  # the count README's figures were measured with
THREADS_FILE = "threads.json"


def choose_threads(requested: int, out: str) -> tuple[int, str]:
    """The torch thread count of a quickstart run in ``out``, and why.

    ``--threads N`` (N > 0) wins; otherwise an earlier (interrupted) run's recorded count, so that
    resuming trains on as many threads as the start did; otherwise DEFAULT_THREADS. The machine's
    load never matters: the same command must give the same model.

    Raises:
        ValueError: a negative count, or an unreadable record.
    """
    if not isinstance(requested, int) or isinstance(requested, bool) or requested < 0:
        raise ValueError(f"--threads: expected an integer >= 0, got {requested!r}")
    recorded = None
    path = os.path.join(out, THREADS_FILE)
    if os.path.isfile(path):
        try:
            with open(path, "r", encoding="utf-8") as handle:
                recorded = int(json.load(handle)["torch_threads"])
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f"--out: {path} is not a thread record written by geal quickstart ({error}); "
                             f"delete it or pass --threads") from None
    if requested > 0:
        if recorded is not None and recorded != requested:
            print(f"[quickstart] note: {out} was started with {_count(recorded, 'torch thread')}; resuming on "
                  f"{requested} gives another model than an uninterrupted run would", flush=True)
        return requested, "--threads"
    if recorded is not None:
        return recorded, f"as recorded in {THREADS_FILE} by the run that started this folder"
    return DEFAULT_THREADS, "the default; --threads to choose"


def record_threads(out: str, threads: int, how: str) -> None:
    """Write ``OUT/threads.json`` (atomically): the thread count the run's model depends on."""
    from geal.atomic import atomic_write

    with atomic_write(os.path.join(out, THREADS_FILE), "w", encoding="utf-8") as handle:
        json.dump({"torch_threads": int(threads), "chosen": how}, handle)
        handle.write("\n")


def _note_threads_in_config(path: str, threads: int) -> None:
    """Prefix the run's config.yaml with a comment naming the thread count (a comment, so the file
    still loads as a run configuration)."""
    from geal.atomic import atomic_write

    with open(path, "r", encoding="utf-8") as handle:
        text = handle.read()
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(f"# geal quickstart trained this run on {_count(threads, 'torch thread')} "
                     f"(recorded in {THREADS_FILE}; the model depends on the count)\n" + text)


def add_parser(subparsers):
    import argparse

    parser = subparsers.add_parser("quickstart", help="generate data, train both stages, evaluate, write a report",
                                   description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    # Not "quickstart": a folder named like a shipped configuration in the working directory used to
    # hide that configuration from --config (geal.config.load now resolves names first).
    parser.add_argument("--out", default=DEFAULT_OUT, help="report / run folder (default: %(default)s)")
    parser.add_argument("--objects", type=int, default=None,
                        help="geal-synth objects to generate (default: the quickstart config's data.synth_objects)")
    parser.add_argument("--seed", type=int, default=0, help="seed of data generation and training (default: 0)")
    parser.add_argument("--config", default="quickstart",
                        help="run configuration (default: the shipped %(default)s configuration)")
    parser.add_argument("--max-eval-samples", type=int, default=0,
                        help="evaluate at most this many samples per test set (0 = all; for smoke runs)")
    parser.add_argument("--max-corrupt-samples", type=int, default=0,
                        help="evaluate at most this many samples per corrupted set, 35 sets (default: %(default)s; "
                             "0 = all)")
    parser.add_argument("--threads", type=int, default=0,
                        help=f"torch CPU threads (default 0: {DEFAULT_THREADS}, or the count an earlier run in --out "
                             f"recorded). The trained model depends on the thread count (sums split across threads "
                             f"round differently), so it is fixed, never taken from the machine's load, and "
                             f"recorded in OUT/{THREADS_FILE} and OUT/config.yaml")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bars")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    parser.set_defaults(func=run)
    return parser


# --------------------------------------------------------------------------------------------------
# pieces


def held_out_pairs():
    """The (object class, affordance) pairs the unseen setting removes from training."""
    from geal.data import LASO_UNSEEN_PAIRS

    return set(LASO_UNSEEN_PAIRS)


def seen_pairs_subset(dataset):
    """The samples of ``dataset`` whose (class, affordance) pair is trained on in the unseen setting."""
    import torch

    held = held_out_pairs()
    keep = [i for i, (c, a) in enumerate(zip(dataset.object_classes, dataset.affordances)) if (c, a) not in held]
    subset = torch.utils.data.Subset(dataset, keep)
    subset.object_classes = [dataset.object_classes[i] for i in keep]
    subset.affordances = [dataset.affordances[i] for i in keep]
    return subset


def evaluate_corruption_suite(model, suite_root, progress: bool, max_samples: int) -> dict:
    """geal.evaluate's corruption tables, restricted to the trained pairs (as the seen table)."""
    from geal.data import open_dataset
    from geal.evaluate import evaluate_model, read_corruption_manifest, summarize_corruptions
    from geal.metrics import bootstrap_ci

    entries, manifest = read_corruption_manifest(suite_root)
    per_level = {}
    for kind, level, folder in entries:
        dataset = seen_pairs_subset(open_dataset(folder, manifest.get("split", "test"),
                                                 setting=manifest.get("setting", "seen"), training=False))
        if len(dataset) == 0:
            continue
        # Drop/add sets vary in point count: evaluate_model batches equal counts only.
        result = evaluate_model(model, dataset, batch_size=8, max_samples=max_samples, progress=False,
                                desc=f"{kind}_{level}", return_samples=True)
        entry = dict(result["overall"])
        entry["aiou_ci"] = [bootstrap_ci(result["samples"]["aiou"])[end] for end in ("low", "high")]
        per_level.setdefault(kind, {})[str(level)] = entry
        if progress:
            print(f"  {kind}_{level}: aIoU {100 * result['overall']['aiou']:.1f}% ({result['num_samples']} samples)",
                  flush=True)
    result = summarize_corruptions(per_level)
    result.update(mode="3d", split=manifest.get("split", "test"), setting="trained pairs of the seen test split",
                  max_samples_per_set=max_samples or None)
    return result


def plot_loss_curves(stage_dirs: dict, path: str) -> str:
    """Training loss per step and validation aIoU per epoch of both stages, as one PNG."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geal.train import read_csv

    figure, axes = plt.subplots(1, 3, figsize=(15, 4))
    for stage, folder in stage_dirs.items():
        steps = read_csv(os.path.join(folder, "steps.csv"))
        epochs = read_csv(os.path.join(folder, "epochs.csv"))
        ax = axes[stage - 1]
        ax.plot([r["global_step"] for r in steps], [r["loss"] for r in steps], lw=0.8, alpha=0.5, label="train (step)")
        if epochs:
            x = [r["global_step"] for r in epochs]
            ax.plot(x, [r["train_loss"] for r in epochs], "o-", label="train (epoch mean)")
            if any(r.get("val_loss") is not None for r in epochs):
                ax.plot(x, [r["val_loss"] for r in epochs], "s-", label="validation")
        ax.set_title(f"stage {stage} loss" + (" (2D branch)" if stage == 1 else " (3D branch + 0.1 x CAM)"))
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        ax.legend()
        axes[2].plot([r["epoch"] for r in epochs], [100 * (r["val_aiou"] or 0) for r in epochs], "o-",
                     label=f"stage {stage}" + (" (2D mapped to points)" if stage == 1 else " (3D)"))
    axes[2].set_title("validation aIoU")
    axes[2].set_xlabel("epoch")
    axes[2].set_ylabel("aIoU %")
    axes[2].legend()
    figure.tight_layout()
    _save_figure(figure, path)
    plt.close(figure)
    return path


def _save_figure(figure, path: str) -> None:
    """Save a matplotlib figure atomically (temp file + os.replace)."""
    from geal.atomic import atomic_save

    atomic_save(path, lambda tmp: figure.savefig(tmp, dpi=110, format="png"))


def plot_heatmaps(model, samples: list, path: str) -> str:
    """Ground truth and prediction of a few samples, each as two projections of the cloud coloured by score.

    Args:
        model: GEAL in eval mode.
        samples: list of (title, sample dict) with points [N, 3], mask [N], question, object_class.
        path: the PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from geal.evaluate import predict_batch

    rows = len(samples)
    figure, axes = plt.subplots(rows, 4, figsize=(13, 3.2 * rows), squeeze=False)
    for row, (title, sample) in enumerate(samples):
        points = sample["points"][None]
        pred = predict_batch(model, points, [sample["question"]], [sample["object_class"]])[0].numpy()
        gt = sample["mask"].numpy()
        xyz = sample["points"].numpy()
        for col, (name, values, (a, b)) in enumerate([("ground truth", gt, (0, 1)), ("prediction", pred, (0, 1)),
                                                      ("ground truth", gt, (2, 1)), ("prediction", pred, (2, 1))]):
            ax = axes[row, col]
            # y-up clouds (SPEC §3): x-y is the front view, z-y the side view
            order = np.argsort(xyz[:, 2 if a == 0 else 0])
            drawn = ax.scatter(xyz[order, a], xyz[order, b], c=values[order], cmap="viridis", vmin=0, vmax=1, s=3)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name} ({'front' if a == 0 else 'side'})", fontsize=9)
        import textwrap

        question = "\n".join(textwrap.wrap(f"\u201c{sample['question']}\u201d", 32))
        axes[row, 0].set_ylabel(f"{title}\n{question}", fontsize=8)
    figure.tight_layout(rect=(0, 0, 0.92, 1))
    # one scale for every panel (ground truth and prediction alike, vmin 0, vmax 1)
    bar_axis = figure.add_axes([0.935, 0.2, 0.015, 0.6])
    figure.colorbar(drawn, cax=bar_axis, label="affordance score (0 to 1)")
    _save_figure(figure, path)
    plt.close(figure)
    return path


def _count(number: int, noun: str) -> str:
    """``1 CPU thread``, ``2 CPU threads``."""
    return f"{number} {noun}{'' if number == 1 else 's'}"


def plot_corruption_curves(corruptions: dict, seen: dict, path: str) -> str:
    """aIoU per corruption type and level with bootstrap 95% CIs over samples, and the clean (seen)
    aIoU of the same model as the reference line (the same test samples before corruption)."""
    import math

    from geal.metrics import bootstrap_ci
    from geal.pictures import corruption_curves

    per_level = corruptions["per_level"]
    levels = sorted({int(level) for entry in per_level.values() for level in entry})

    def at(kind, level, key):
        entry = per_level[kind].get(str(level))
        return None if entry is None else entry[key]

    values, intervals, counts = {}, {}, {}
    for kind in per_level:
        values[kind] = [None if at(kind, lv, "aiou") is None else 100 * at(kind, lv, "aiou") for lv in levels]
        intervals[kind] = [None if at(kind, lv, "aiou_ci") is None else tuple(100 * v for v in at(kind, lv, "aiou_ci"))
                           for lv in levels]
        counts[kind] = [at(kind, lv, "count") for lv in levels if at(kind, lv, "count") is not None]
    clean = bootstrap_ci(seen["samples"]["aiou"])
    highs = [high for band in intervals.values() for b in band if b is not None for high in b[1:]] + [100 * clean["high"]]
    top = min(100.0, 10.0 * math.ceil((max(highs) + 5.0) / 10.0))  # room above the highest bar, in steps of 10
    corruption_curves(values, path, levels=levels, intervals=intervals, clean=100 * seen["overall"]["aiou"],
                      value_range=(0.0, top),
                      clean_interval=(100 * clean["low"], 100 * clean["high"]), counts=counts,
                      title="aIoU % under corruption (95% bootstrap CI); dashed: clean seen test")
    return path


def ci_row(split: str, name: str, result: dict) -> str:
    """One report row with the bootstrap CI of the AUC (``result`` from evaluate_* with
    return_samples=True)."""
    from geal.metrics import bootstrap_ci

    entry = result["overall"]
    ci = bootstrap_ci(result.get("samples", {}).get("auc", []))
    band = "—" if ci["low"] is None else f"{100 * ci['low']:.1f} – {100 * ci['high']:.1f}"
    auc = "—" if entry["auc"] is None else f"{100 * entry['auc']:.1f}"
    return (f"| {split} | {name} | {entry['count']} | {auc} | {band} | {100 * entry['aiou']:.1f} | "
            f"{entry['sim']:.3f} | {entry['mae']:.3f} |")


# --------------------------------------------------------------------------------------------------
# the command


def run(args) -> int:
    import dataclasses
    import json
    import os
    import platform
    import time

    import torch

    from geal import config as config_module
    from geal.checkpoint import load_for_inference
    from geal.data import open_dataset
    from geal.atomic import atomic_write
    from geal.evaluate import corruption_markdown, evaluate_model, results_markdown, write_results
    from geal.question_sensitivity import sensitivity_markdown
    from geal.train import derived_seed, ensure_synth, seed_everything, stage_dir, train_stage

    start, cpu_start = time.time(), time.process_time()
    timings = {}
    progress = not args.no_progress
    if args.seed < 0:
        raise ValueError(f"--seed: expected an integer >= 0, got {args.seed}")
    if args.objects is not None and args.objects < 4:
        raise ValueError(f"--objects: expected an integer >= 4 (train, val and test need objects), got {args.objects}")
    for name in ("max_eval_samples", "max_corrupt_samples"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')}: expected an integer >= 0, got {getattr(args, name)}")
    limit = args.max_eval_samples
    if args.threads < 0:
        raise ValueError(f"--threads: expected an integer >= 0, got {args.threads}")
    run_config = config_module.load(args.config)
    objects = args.objects if args.objects is not None else run_config.data.synth_objects
    out = os.path.abspath(args.out)
    threads, how = choose_threads(args.threads, out)
    os.makedirs(out, exist_ok=True)
    record_threads(out, threads, how)
    torch.set_num_threads(threads)
    print(f"[quickstart] torch on {_count(threads, 'thread')} ({how})", flush=True)

    def phase(name, began):
        timings[name] = round(time.time() - began, 1)
        print(f"[quickstart] {name}: {timings[name]:.0f}s (total {time.time() - start:.0f}s)", flush=True)

    # 1. data
    began = time.time()
    data_root = ensure_synth(os.path.join(out, "geal-synth"), objects, args.seed, "laso")
    run_config.data = dataclasses.replace(run_config.data, root=data_root, setting="unseen", synth_objects=objects,
                                          synth_seed=args.seed)
    run_config.seed = args.seed
    config_module.save(run_config, os.path.join(out, "config.yaml"))
    _note_threads_in_config(os.path.join(out, "config.yaml"), threads)
    test_all = open_dataset(data_root, "test", setting="seen", training=False)
    seen_test = seen_pairs_subset(test_all)
    try:
        unseen_test = open_dataset(data_root, "test", setting="unseen", training=False)
    except ValueError:  # this draw of geal-synth has no test object of a held-out pair
        unseen_test = []
    # read once: its length is the training set's, and the baselines' priors are fitted on it
    train_set = open_dataset(data_root, "train", setting="unseen", training=False)
    train_size = len(train_set)
    val_size = len(open_dataset(data_root, "val", setting="unseen", training=False))
    phase("generate geal-synth", began)

    # 2. the untrained baseline: the exact initial weights stage 1 starts from
    began = time.time()
    from geal.models import GEAL

    seed_everything(derived_seed(run_config.seed, 1, 0xC0FFEE))
    untrained = GEAL(run_config.model_config()).eval()
    baseline = evaluate_model(untrained, seen_test, max_samples=limit, progress=progress, desc="untrained")
    del untrained
    phase("untrained baseline", began)

    # 3. training (resumes when a previous quickstart in the same folder was interrupted)
    results = {}
    for stage in (1, 2):
        began = time.time()
        resume = os.path.isfile(os.path.join(stage_dir(out, stage), "last.pt"))
        result = train_stage(run_config, stage, out, data_root=data_root, resume=resume, progress=progress)
        results[stage] = result
        phase(f"train stage {stage}", began)

    # 4. evaluation of the best stage-2 checkpoint (selected on validation)
    began = time.time()
    model, _ = load_for_inference(results[2].best_path)
    seen = evaluate_model(model, seen_test, max_samples=limit, progress=progress, desc="seen", return_samples=True)
    unseen = (evaluate_model(model, unseen_test, max_samples=limit, progress=progress, desc="unseen",
                             return_samples=True)
              if len(unseen_test) else None)
    # Question-blind baselines on the same samples (the priors fitted on the training split only),
    # and whether the model reads its question at all (geal.question_sensitivity).
    from geal.baselines import fitted_baselines
    from geal.evaluate import evaluate_predictor
    from geal.question_sensitivity import mask_predictor, model_predictor, question_sensitivity

    predictors = fitted_baselines(train_set)
    baselines = {name: {split: evaluate_predictor(predictor, dataset, max_samples=limit, progress=False,
                                                  return_samples=True)
                        for split, dataset in (("seen", seen_test), ("unseen", unseen_test)) if len(dataset)}
                 for name, predictor in predictors.items()}
    conditioning = question_sensitivity(model_predictor(model), test_all)
    # The same figures of the masks themselves (the ceiling) and of the prior that reads the question's
    # affordance but no shape: what the model's figures are to be read against.
    conditioning_references = {
        "ground truth (each question answered with its own mask)": question_sensitivity(mask_predictor(test_all),
                                                                                          test_all),
        "baseline: height profile prior": question_sensitivity(predictors["height_profile_prior"], test_all)}
    phase("evaluate seen / unseen", began)

    began = time.time()
    from geal.corrupt import write_suite

    suite = os.path.join(out, "corrupt")
    write_suite(data_root, suite, split="test", setting="seen", seed=args.seed, progress=progress)
    corruptions = evaluate_corruption_suite(model, suite, progress, args.max_corrupt_samples)
    phase("corruption suite", began)

    # 5. report
    began = time.time()
    results_dir = os.path.join(out, "results")
    write_results(results_dir, "seen", seen, results_markdown(seen, "Seen (trained pairs)"))
    write_results(results_dir, "untrained_seen", baseline, results_markdown(baseline, "Untrained model, seen"))
    if unseen is not None:
        write_results(results_dir, "unseen", unseen, results_markdown(unseen, "Unseen (held-out pairs)"))
    write_results(results_dir, "corruptions", corruptions, corruption_markdown(corruptions))
    with atomic_write(os.path.join(results_dir, "baselines.json"), "w", encoding="utf-8") as handle:
        json.dump(baselines, handle, indent=2)
    with atomic_write(os.path.join(results_dir, "question_conditioning.json"), "w", encoding="utf-8") as handle:
        json.dump(conditioning, handle, indent=2)
    with atomic_write(os.path.join(results_dir, "question_conditioning_references.json"), "w",
                      encoding="utf-8") as handle:
        json.dump(conditioning_references, handle, indent=2)
    pictures = []
    try:  # per-class / per-affordance / per-corruption heatmaps (geal.pictures via geal.evaluate)
        from geal.evaluate import write_corruption_picture, write_result_pictures

        pictures += write_result_pictures(out, "seen", seen)
        pictures.append(write_corruption_picture(out, "corruptions", corruptions))
        pictures.append(plot_corruption_curves(corruptions, seen, os.path.join(out, "corruption_curves.png")))
    except ImportError as error:
        print(f"[quickstart] table pictures skipped: {error}")
    plot_loss_curves({1: results[1].out_dir, 2: results[2].out_dir}, os.path.join(out, "loss_curves.png"))
    picks = []
    for title, dataset in (("seen", seen_test), ("unseen", unseen_test)):
        for index in sorted({0, len(dataset) // 2})[: len(dataset)]:
            sample = dataset[index]
            picks.append((f"{title}: {sample['object_class']} / {sample['affordance']}", sample))
    plot_heatmaps(model, picks, os.path.join(out, "heatmaps.png"))
    phase("figures", began)
    timings["total"] = round(time.time() - start, 1)
    timings["cpu time of this process"] = round(time.process_time() - cpu_start, 1)

    lines = [
        "# GEAL quickstart report", "",
        f"geal-synth with {objects} objects (seed {args.seed}); quickstart configuration "
        f"(`config.yaml`); {_count(torch.get_num_threads(), 'CPU thread')} on {platform.machine()} "
        f"({platform.processor() or platform.system()}). Total wall time **{timings['total'] / 60:.1f} min** "
        f"(CPU time {timings['cpu time of this process'] / 60:.1f} min; load average at the end "
        f"{os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan'):.1f}).", "",
        "Training uses the *unseen* setting's split: the held-out object-affordance pairs (SPEC §5) are "
        "removed from training and validation. **Seen** = test samples of the trained pairs, **unseen** = "
        "test samples of the held-out pairs. The model is the best stage-2 epoch on the validation split "
        f"(epoch {results[2].best_epoch}, val AUC {100 * (results[2].best_metric or 0):.1f}%); test is never "
        "used for selection. Scores come from the 3D branch alone (inference path).", "",
        f"Samples: train {train_size}, validation {val_size}, seen test {len(seen_test)}, "
        f"unseen test {len(unseen_test)}.", "",
        "## Does it learn?", "",
        "The trained model next to baselines that learn no shape and read no question (`geal.baselines`): "
        "random scores, the point's height, the class's mean training label by height (*class-height "
        "prior*), and the affordance's mean training label by height (*height-profile prior*: it knows "
        "the question's affordance but not the shape). Both priors are fitted on the training split. "
        "AUC 95% CI: percentile bootstrap over the test samples.", "",
        "| split | predictor | samples | AUC % | AUC 95% CI | aIoU % | SIM | MAE |",
        "|---|---|---:|---:|---|---:|---:|---:|",
    ]
    for split, result in (("seen", seen), ("unseen", unseen)):
        if result is None:
            continue
        lines.append(ci_row(split, "**GEAL (best stage 2)**", result))
        for name in baselines:
            lines.append(ci_row(split, f"baseline: {name.replace('_', ' ')}", baselines[name][split]))
    lines.append(ci_row("seen", "untrained (initial weights)", baseline))
    lines += ["", "## Does it read the question?", "",
              "On the test objects that carry several affordances, the model is asked each of the object's "
              "own questions; a question-blind model gives one map per object (correlation 1, gap 0). Beside the "
              "model: the ground truth (the ceiling: its correlation is how much an object's masks overlap) and "
              "the height-profile prior, which knows the question's affordance but no shape.", "",
              sensitivity_markdown({"GEAL (best stage 2)": conditioning, **conditioning_references},
                                   "Question conditioning")]
    lines += ["", "![loss curves](loss_curves.png)", "", "## Predictions", "",
              "Per-point scores (viridis, 0 to 1) next to the ground truth; front (x-y) and side (z-y) projections.",
              "", "![heatmaps](heatmaps.png)", "",
              results_markdown(seen, "Seen (trained pairs)"), ""]
    if unseen is not None:
        lines += [results_markdown(unseen, "Unseen (held-out pairs)"), ""]
    else:
        lines += ["## Unseen", "", "This geal-synth draw has no test sample of a held-out pair.", ""]
    lines += [corruption_markdown(corruptions, "Corruption suite (trained pairs, 7 types x 5 levels)"), ""]
    if args.max_corrupt_samples:
        lines += [f"_At most {args.max_corrupt_samples} samples per corrupted set were evaluated._", ""]
    lines += [f"![{os.path.splitext(os.path.basename(p))[0]}]({os.path.basename(p)})" for p in pictures] + [""]
    lines += [
              "## Training", "", "| stage | epochs | best epoch | best val AUC % | feature cache hits / misses |",
              "|---|---:|---:|---:|---|"]
    for stage, result in results.items():
        best = "—" if result.best_metric is None else f"{100 * result.best_metric:.1f}"
        lines.append(f"| {stage} | {result.epochs_done} | {result.best_epoch} | {best} | "
                     f"{result.cache_hits} / {result.cache_misses} |")
    lines += ["", "Stage 1 validation aIoU maps the 2D predictions back to the points (top-K weighted sum).", "",
              "## Wall time", "", "| phase | seconds |", "|---|---:|"]
    lines += [f"| {name} | {seconds:.0f} |" for name, seconds in timings.items()]
    lines += ["", f"Logs: `stage1/`, `stage2/` (epochs.csv, steps.csv, tensorboard/); results as JSON in `results/`.", ""]
    with atomic_write(os.path.join(out, "report.md"), "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines))
    with atomic_write(os.path.join(results_dir, "timings.json"), "w", encoding="utf-8") as handle:
        json.dump(timings, handle, indent=2)
    print(f"[quickstart] report: {os.path.join(out, 'report.md')}  (seen aIoU {100 * seen['overall']['aiou']:.1f}% "
          f"vs untrained {100 * baseline['overall']['aiou']:.1f}%; total {timings['total'] / 60:.1f} min)")
    return 0
