"""GEAL figures on geal-synth (issue 4, deliverable 8; issue 10, items 1 and 4), written to benchmarks/results/:

1. accuracy: the full model (2D branch + CAM + GAFM, stages 1 and 2) against the 3D-only baseline
   (``use_2d: false``, stage 2 only), with the quickstart configuration and with a longer one (same
   model, LONGER_FACTOR x the objects and epochs), each trained once per --seeds seed. Each model is
   trained in the unseen setting (the LASO-Unseen held-out object-affordance pairs never reach
   training or validation) and scored on the test samples of the pairs it trained on ("seen": new
   object instances), of the held-out pairs ("unseen") and on the corrupted suite of the seen pairs
   (7 types x 5 levels, --corrupt-samples samples per set, each type averaged over its levels).
   Every table carries the question-blind baselines of geal.baselines (random, height only, the
   class-height prior and the height-profile prior, fitted on the unseen-setting training split)
   on the same samples, and the question-conditioning figures of geal.question_sensitivity for
   each model and baseline. GEAL rows are means over seeds with a 95% Student-t CI over seeds and a
   95% percentile-bootstrap CI over samples. --separate-seen trains a second model per variant and
   seed in the seen setting for the seen and corrupted rows, as the paper does (twice the training);
2. timing: the wall-time split of one stage-2 training step (2D backbone, rasterizer, PointNet++,
   text encoder, rest of the forward, backward, optimizer) for the quickstart model and the paper's.

Outputs: bench_geal.json (everything), bench_geal.md (the tables), bench_geal_accuracy.png,
bench_geal_corruptions.png, bench_geal_step_split.png. Training runs live under --work (outside the
repository, one folder per configuration, variant, setting and seed) and are reused when finished
with the same configuration (their done.json); a rerun only redoes what is missing.

Run:  python benchmarks/bench_geal.py                 # everything
      python benchmarks/bench_geal.py --part timing   # only the step split
This trains 4 small models per seed (8 with --separate-seen); see --help for the knobs that bound its time.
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

# The models of the accuracy part (--variants), as Table 5's rows: name -> (label, what is trained,
# model-section changes, scores from). "2d_only" trains nothing of its own: it scores the 2D branch
# of the "full" model's checkpoint (stage 2 keeps that branch frozen), mapped back to the points.
VARIANTS = {
    "2d_only": ("2D only (mapped back to points)", "full", {}, "2d"),
    "3d_only": ("3D only", "3d_only", {"use_2d": False, "use_cam": False}, "3d"),
    "nogafm": ("2D + 3D + CAM (no GAFM)", "nogafm", {"use_gafm": False}, "3d"),
    "full": ("full (with GAFM)", "full", {}, "3d"),
}
DEFAULT_VARIANTS = ("full", "3d_only")
VARIANT_ORDER = ("full", "3d_only", "nogafm", "2d_only")  # tables and plots: the default two first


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


def train_variant(run_config, variant: str, setting: str, out_dir: str, data_root: str, log, seed: int = None) -> tuple:
    """Trains (or reuses) one model; returns (stage-2 best checkpoint, seconds spent training).

    ``seed`` (when given) replaces RunConfig.seed (model initialisation, data order, training noise).
    A finished run is reused when its done.json records the same configuration (seed included)."""
    import dataclasses

    from geal.train import train_stage

    if variant not in VARIANTS or VARIANTS[variant][1] != variant:
        raise ValueError(f"variant {variant!r} is not trained on its own; trained variants: "
                         f"{', '.join(v for v, spec in VARIANTS.items() if spec[1] == v)}")
    config = copy.deepcopy(run_config)
    config.data = dataclasses.replace(config.data, setting=setting)
    if seed is not None:
        config = dataclasses.replace(config, seed=int(seed))
    config.model = dict(config.model, **VARIANTS[variant][2])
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
        log(f"training {variant} ({setting}, seed {config.seed}) stage {stage} -> {out_dir}")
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
    entries = getattr(dataset, "entries", None)
    if entries is not None:  # read the pairs off the index instead of loading every cloud
        pairs = [(entry[1], entry[2]) for entry in entries]
    else:
        pairs = [(dataset[i]["object_class"], dataset[i]["affordance"]) for i in range(len(dataset))]
    keep = [i for i, pair in enumerate(pairs) if (pair in LASO_UNSEEN_PAIRS) == held_out]
    return Subset(dataset, keep)


# --------------------------------------------------------------------------------------------------
# statistics over seeds and samples

CLEAN_SPLITS = ("seen", "unseen", "corrupt_clean")  # corrupt_clean: the corrupted sets' samples, uncorrupted
CI_METRICS = ("auc", "aiou")  # the metrics that get confidence intervals (SIM and MAE: means only)
METRICS = ("auc", "aiou", "sim", "mae")


def _mean_defined(values):
    values = [v for v in values if v is not None]
    return float(sum(values) / len(values)) if values else None


def mean_entries(entries: list) -> dict:
    """The mean over seeds of metric entries ({auc, aiou, sim, mae, count, ...}); count etc. from the first."""
    out = {name: _mean_defined(entry.get(name) for entry in entries) for name in METRICS}
    for key in ("count", "auc_count", "one_class"):
        if key in entries[0]:
            out[key] = entries[0][key]
    return out


def per_sample_mean(runs: list):
    """Element-wise mean over runs of per-sample values (None = undefined, left out); None when the
    runs do not hold the same number of samples (they cannot be matched sample by sample)."""
    if not runs or len({len(run) for run in runs}) != 1:
        return None
    return [_mean_defined(values) for values in zip(*runs)]


def sample_ci(runs: list) -> dict:
    """Percentile-bootstrap CI over samples of per-sample values from several runs (seeds, or the sets
    of a corrupted suite) of the same samples: each sample's values are averaged over the runs first
    (the samples, not the runs, are what is resampled); runs of different lengths are pooled."""
    from geal.metrics import bootstrap_ci

    matched = per_sample_mean(runs)
    values = matched if matched is not None else [v for run in runs for v in run]
    result = bootstrap_ci(values)
    result["method"] = "per-sample mean over runs" if matched is not None else "pooled"
    return result


def split_ci(per_seed_overall: list, per_seed_samples: list) -> dict:
    """{metric: {"seeds": seed_ci over the seeds' overall means, "samples": bootstrap over samples}}."""
    from geal.metrics import seed_ci

    return {metric: {"seeds": seed_ci([overall[metric] for overall in per_seed_overall]),
                     "samples": sample_ci([samples[metric] for samples in per_seed_samples])}
            for metric in CI_METRICS}


# --------------------------------------------------------------------------------------------------
# evaluation


def spread_subset(dataset, count: int):
    """``count`` samples of ``dataset`` at evenly spaced indices (all of it when count <= 0 or it is
    smaller): the first N samples of a split are a few objects of a few classes, a spread is not."""
    import numpy as np
    from torch.utils.data import Subset

    if count <= 0 or count >= len(dataset):
        return dataset
    return Subset(dataset, sorted({int(i) for i in np.linspace(0, len(dataset) - 1, count).round()}))


def sample_keys(dataset) -> list:
    """(shape_id, affordance) of every sample, read off the index (Subsets of AffordanceDatasets)."""
    indices = list(range(len(dataset)))
    while hasattr(dataset, "indices"):
        indices = [dataset.indices[i] for i in indices]
        dataset = dataset.dataset
    return [(dataset.entries[i][0], dataset.entries[i][2]) for i in indices]


def open_suite(suite: str, held_out, count: int = 0) -> list:
    """[(kind, level, dataset)] of a corrupted suite, each set restricted as ``pair_subset`` and then
    to ``count`` evenly spaced samples (``spread_subset``; the same samples in every set)."""
    from geal.data import open_dataset
    from geal.evaluate import read_corruption_manifest

    entries, manifest = read_corruption_manifest(suite)
    return [(kind, level, spread_subset(pair_subset(open_dataset(folder, manifest.get("split", "test"),
                                                                 training=False), held_out), count))
            for kind, level, folder in entries]


def evaluate_suite(predictor, suite_sets: list, max_samples: int) -> tuple:
    """Scores a predictor on every set of a corrupted suite (``open_suite``).

    Returns:
        (summary, samples): summary is geal.evaluate.summarize_corruptions's dict (per_kind,
        per_level, mean); samples is {kind: {level (str): {metric: per-sample values}}}.
    """
    from geal.evaluate import evaluate_predictor, summarize_corruptions

    per_level, samples = {}, {}
    for kind, level, dataset in suite_sets:
        result = evaluate_predictor(predictor, dataset, batch_size=8, max_samples=max_samples, progress=False,
                                    return_samples=True)
        per_level.setdefault(kind, {})[str(level)] = result["overall"]
        samples.setdefault(kind, {})[str(level)] = result["samples"]
    return summarize_corruptions(per_level), samples


def evaluate_all(predictor, splits: dict, suite_sets: list, max_corrupt: int = 0) -> dict:
    """One predictor on the clean splits ({name: dataset}) and on the corrupted suite.

    Returns:
        {split: overall, f"{split}_per_affordance": ..., "samples": {split: per-sample values,
         "corrupt": {kind: {level: ...}}}, "corrupt": mean, "corrupt_per_kind", "corrupt_per_level"}.
    """
    from geal.evaluate import evaluate_predictor

    out = {"samples": {}}
    for split, dataset in splits.items():
        result = evaluate_predictor(predictor, dataset, batch_size=8, progress=False, return_samples=True)
        out[split] = result["overall"]
        out[f"{split}_per_affordance"] = result["per_affordance"]
        out["samples"][split] = result["samples"]
    corrupted, corrupt_samples = evaluate_suite(predictor, suite_sets, max_corrupt)
    out["corrupt"] = corrupted["mean"]
    out["corrupt_per_kind"] = corrupted["per_kind"]
    out["corrupt_per_level"] = corrupted["per_level"]
    out["samples"]["corrupt"] = corrupt_samples
    return out


def _suite_samples(corrupt_samples: dict, metric: str) -> list:
    """Per-sample values of every set of one run, one list per set (kind, level order)."""
    return [levels[level][metric] for levels in corrupt_samples.values() for level in levels]


def aggregate_runs(runs: list) -> dict:
    """Means and CIs over runs (seeds) of ``evaluate_all`` results: the row of the JSON.

    Clean splits and the corrupted mean get {metric: {"seeds", "samples"}} CIs (``split_ci``); for
    the corrupted mean the bootstrap resamples test samples, each averaged over every set of the
    suite and over the seeds; each corrupted set gets its own CIs under corrupt_per_level_ci."""
    from geal.evaluate import summarize_corruptions

    row = {"seeds_evaluated": len(runs)}
    for split in CLEAN_SPLITS:
        if split not in runs[0]:
            continue
        row[split] = mean_entries([run[split] for run in runs])
        row[f"{split}_ci"] = split_ci([run[split] for run in runs], [run["samples"][split] for run in runs])
        affordances = runs[0][f"{split}_per_affordance"]
        row[f"{split}_per_affordance"] = {a: mean_entries([run[f"{split}_per_affordance"][a] for run in runs])
                                          for a in affordances}
    per_level = {kind: {level: mean_entries([run["corrupt_per_level"][kind][level] for run in runs])
                        for level in levels} for kind, levels in runs[0]["corrupt_per_level"].items()}
    summary = summarize_corruptions(per_level)
    row["corrupt"] = summary["mean"]
    row["corrupt_per_kind"] = summary["per_kind"]
    row["corrupt_per_level"] = per_level
    # Each run's suite collapsed to one value per test sample (its mean over the sets), when the sets
    # hold the same samples; the seeds' CI is over each run's type-averaged mean.
    suite_runs = {metric: [] for metric in CI_METRICS}
    for run in runs:
        for metric in CI_METRICS:
            sets = _suite_samples(run["samples"]["corrupt"], metric)
            collapsed = per_sample_mean(sets)
            suite_runs[metric].append(collapsed if collapsed is not None else [v for s in sets for v in s])
    from geal.metrics import seed_ci

    row["corrupt_ci"] = {metric: {"seeds": seed_ci([run["corrupt"][metric] for run in runs]),
                                  "samples": sample_ci(suite_runs[metric])} for metric in CI_METRICS}
    row["corrupt_per_level_ci"] = {
        kind: {level: split_ci([run["corrupt_per_level"][kind][level] for run in runs],
                               [run["samples"]["corrupt"][kind][level] for run in runs]) for level in levels}
        for kind, levels in per_level.items()}
    return row


def question_summary(per_seed: list) -> dict:
    """Mean and seed CI of the question-conditioning figures over seeds (None entries skipped)."""
    from geal.metrics import seed_ci

    valid = [q for q in per_seed if q.get("median_correlation") is not None]
    out = {name: seed_ci([q.get(name) for q in valid])
           for name in ("median_correlation", "own_auc", "other_auc", "own_minus_other")}
    out["objects"] = valid[0]["objects"] if valid else 0
    out["auc_pairs"] = valid[0]["auc_pairs"] if valid else 0
    return out


def question_figures(predictor, dataset) -> dict:
    """geal.question_sensitivity.question_sensitivity, or {"error": why} when the dataset has no object
    with two or more affordances."""
    from geal.question_sensitivity import question_sensitivity

    try:
        return question_sensitivity(predictor, dataset)
    except ValueError as error:
        return {"error": str(error), "median_correlation": None}


def _strip_samples(run: dict) -> dict:
    return {k: v for k, v in run.items() if k != "samples"}


def accuracy_part(args, log) -> dict:
    """Trains the two variants per configuration and seed in the unseen setting (the held-out pairs
    never reach training or validation) and evaluates each model on the test samples of the pairs it
    trained on ("seen"), of the held-out pairs ("unseen"), and on the corrupted suite of the seen
    pairs; the baselines of geal.baselines (fitted on the unseen-setting training split) are scored
    on the same samples. With --separate-seen a second model per variant and seed is trained in the
    seen setting for the "seen" and corrupted rows (the paper's protocol; twice the training time)."""
    from geal.baselines import fitted_baselines
    from geal.corrupt import write_suite
    from geal.data import open_dataset
    from geal.data.synth import generate
    from geal.evaluate import evaluate_predictor
    from geal.predict import load_model
    from geal.question_sensitivity import model_predictor

    work = args.work
    seeds = list(dict.fromkeys(args.seeds))
    protocol = "separate" if args.separate_seen else "shared"
    results = {"configs": {}, "longer_factor": LONGER_FACTOR, "epochs_scale": args.epochs_scale, "protocol": protocol,
               "seeds": seeds, "arguments": {k: v for k, v in vars(args).items() if k != "out"}}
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
        seen_filter = None if args.separate_seen else False  # a seen-setting model trained on every pair
        splits = {"seen": pair_subset(test, seen_filter), "unseen": pair_subset(test, True)}
        suite_sets = open_suite(suite, seen_filter, args.corrupt_samples)
        # The clean reference of the corrupted rows: the same samples, uncorrupted (when the suite's
        # sets list the seen split's samples in its order, as geal.corrupt.write_suite writes them).
        clean_reference = spread_subset(splits["seen"], args.corrupt_samples)
        if suite_sets and sample_keys(clean_reference) == sample_keys(suite_sets[0][2]):
            splits["corrupt_clean"] = clean_reference
        else:
            log(f"{name}: the corrupted sets do not hold the seen split's samples in order; no matched clean reference")
        entry = {"config": run_config.to_dict(), "data": data_root, "variants": {}, "baselines": {}}

        # Baselines: deterministic, evaluated once (bootstrap CIs over samples only).
        train_split = open_dataset(data_root, "train", setting="unseen", training=False)
        for baseline, predictor in fitted_baselines(train_split).items():
            run = evaluate_all(predictor, splits, suite_sets)
            row = aggregate_runs([run])
            row["question"] = question_figures(predictor, test)
            entry["baselines"][baseline] = row
            log(f"{name} baseline {baseline}: seen AUC {_pct(row['seen']['auc'])}, unseen AUC "
                f"{_pct(row['unseen']['auc'])}, corrupt AUC {_pct(row['corrupt']['auc'])}")
        # The ceiling of the question figures: every question answered with its own mask.
        from geal.question_sensitivity import mask_predictor

        entry["question_ceiling"] = question_figures(mask_predictor(test), test)

        for variant in args.variants:
            _label, trained_as, _changes, mode = VARIANTS[variant]
            settings = ("unseen", "seen") if args.separate_seen else ("unseen",)
            runs, per_seed, questions = [], [], []
            for seed in seeds:
                models, seconds = {}, {}
                for setting in settings:
                    out_dir = os.path.join(work, name, f"{trained_as}-{setting}-seed{seed}")
                    checkpoint, seconds[setting] = train_variant(run_config, trained_as, setting, out_dir, data_root,
                                                                 log, seed=seed)
                    models[setting] = load_model(checkpoint).model
                seen_model = models.get("seen", models["unseen"])
                run = evaluate_all(model_predictor(seen_model, mode), {k: v for k, v in splits.items() if k != "unseen"},
                                   suite_sets)
                result = evaluate_predictor(model_predictor(models["unseen"], mode), splits["unseen"], batch_size=8,
                                            progress=False, return_samples=True)
                run["unseen"] = result["overall"]
                run["unseen_per_affordance"] = result["per_affordance"]
                run["samples"]["unseen"] = result["samples"]
                question = question_figures(model_predictor(models["unseen"], mode), test)
                runs.append(run)
                questions.append(question)
                per_seed.append({"seed": seed, **{f"train_seconds_{s}": seconds[s] for s in settings},
                                 **{k: v for k, v in _strip_samples(run).items() if not k.endswith("_per_affordance")},
                                 "question": question})
                log(f"{name} {variant} seed {seed}: seen AUC {_pct(run['seen']['auc'])} aIoU "
                    f"{_pct(run['seen']['aiou'])}, unseen AUC {_pct(run['unseen']['auc'])} aIoU "
                    f"{_pct(run['unseen']['aiou'])}, corrupt AUC {_pct(run['corrupt']['auc'])} aIoU "
                    f"{_pct(run['corrupt']['aiou'])}; question corr. {_frac(question.get('median_correlation'))}, own - other "
                    f"AUC {_pct(question.get('own_minus_other'))}")
                del models, seen_model
            row = aggregate_runs(runs)
            for setting in settings:
                row[f"train_seconds_{setting}"] = sum(p[f"train_seconds_{setting}"] for p in per_seed) / len(per_seed)
            row["seeds"] = seeds
            row["trained_as"], row["scores_from"] = trained_as, mode
            row["question"] = question_summary(questions)
            row["per_seed"] = per_seed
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


def _frac(value):
    return "—" if value is None else f"{value:.3f}"


def _interval(ci, percent: bool = True, bounds=(0.0, 1.0)) -> str:
    """'low–high' of a {"mean","low","high","count"} CI, clipped to ``bounds`` (a Student-t interval
    over few seeds can pass the metric's range); '—' when missing, 'n/a (1 run)' for one run."""
    if not ci or ci.get("low") is None:
        return "—"
    if ci.get("count", 0) < 2:
        return "n/a (1 run)"
    scale = 100.0 if percent else 1.0
    digits = 1 if percent else 3
    low, high = max(bounds[0], ci["low"]), min(bounds[1], ci["high"])
    return f"{scale * low:.{digits}f}–{scale * high:.{digits}f}"


def _bar(ci, value: float):
    """(below, above) in % of a CI around ``value`` (%), clipped to [0, 100]; None without a CI."""
    if not ci or ci.get("low") is None:
        return None
    return max(0.0, value - 100 * max(0.0, ci["low"])), max(0.0, 100 * min(1.0, ci["high"]) - value)


SPLIT_LABELS = {"corrupt_clean": "clean ref."}


def _ci_of(row: dict, split: str, metric: str, kind: str):
    return (row.get(f"{split}_ci") or {}).get(metric, {}).get(kind)


BASELINE_LABELS = {"random": "random", "height": "height only", "class_height_prior": "class-height prior",
                   "height_profile_prior": "height-profile prior"}


def accuracy_markdown(accuracy: dict) -> str:
    seeds = accuracy.get("seeds") or []
    lines = ["## Full model vs 3D-only vs question-blind baselines on geal-synth", "",
             "AUC and aIoU in %, SIM higher is better, MAE lower is better. seen: test samples of the pairs "
             "the model trained on; unseen: test samples of the held-out LASO-Unseen pairs (never in training "
             "or validation); corrupt: the seen-pair test samples under the corruption suite, mean over types "
             "of each type's mean over its levels, on --corrupt-samples evenly spaced seen-pair test samples "
             "(the same samples in every set); clean ref.: those same samples uncorrupted. GEAL rows are the mean over the seeds' models "
             f"(seeds {', '.join(str(s) for s in seeds) or '?'}); **CI seeds**: 95% Student-t interval over the "
             "seeds' means (geal.metrics.seed_ci); **CI samples**: 95% percentile bootstrap over test samples "
             "(geal.metrics.bootstrap_ci, 2000 resamples), each sample's value first averaged over the seeds "
             "(and, for corrupt, over every corrupted set of the suite), so the samples, not the seeds, are "
             "resampled. Baselines (geal.baselines, fitted on the unseen-setting training split) are "
             "deterministic: sample CIs only. Intervals are clipped to the metric's range. samples: test samples per seed (corrupt: per set). "
             "train s: wall seconds of training per seed (both stages).", "",
             "| config | model | split | AUC | AUC CI seeds | AUC CI samples | aIoU | aIoU CI seeds | aIoU CI samples "
             "| SIM | MAE | samples | train s |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, entry in accuracy["configs"].items():
        rows = [(variant, row, True) for variant, row in entry["variants"].items()]
        rows += [(BASELINE_LABELS.get(b, b), row, False) for b, row in (entry.get("baselines") or {}).items()]
        for label, row, trained_model in rows:
            for split in ("seen", "unseen", "corrupt", "corrupt_clean"):
                m = row.get(split)
                if not m:
                    continue
                trained = row.get(f"train_seconds_{split}", row.get("train_seconds_unseen") if split == "seen" else None)
                seconds = "" if split == "corrupt" or trained is None or not trained_model else f"{trained:.0f}"
                if seconds and row.get("trained_as", label) != label:
                    seconds = f"({row['trained_as']}'s)"  # scores a checkpoint trained for another row
                if split == "corrupt":
                    first = next(iter((row.get("corrupt_per_level") or {}).values()), {})
                    count = next(iter(first.values()), {}).get("count", "") if first else ""
                else:
                    count = m.get("count", "")
                cells = [name, f"**{label}**" if trained_model else label, SPLIT_LABELS.get(split, split)]
                for metric in CI_METRICS:
                    cells += [_pct(m[metric]),
                              _interval(_ci_of(row, split, metric, "seeds")) if trained_model else "",
                              _interval(_ci_of(row, split, metric, "samples"))]
                cells += [_frac(m["sim"]), _frac(m["mae"]), str(count), seconds]
                lines.append("| " + " | ".join(cells) + " |")
    lines += ablation_rows_markdown(accuracy)
    lines += question_markdown(accuracy)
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
            f"`{json.dumps(config['model'])}`; protocol {run.get('protocol', '?')}; seeds "
            f"{', '.join(str(s) for s in run.get('seeds', [])) or '?'}; corrupted sets: "
            f"{len(arguments.get('kinds', []))} types x {len(arguments.get('levels', []))} levels, "
            + (f"at most {arguments['corrupt_samples']} samples each (evenly spaced; the samples column "
               f"gives the count used, all of the seen split when it is smaller)."
               if arguments.get('corrupt_samples') else "all seen-pair samples each."))
    for metric, title in (("aiou", "aIoU"), ("auc", "AUC")):
        lines += ["", f"### {title} % per corruption type (mean over levels; GEAL: mean over seeds)", "",
                  "clean ref.: the same samples uncorrupted (the seen split where an older run did not record it).",
                  ""]
        kinds = None
        for name, entry in accuracy["configs"].items():
            rows = list(entry["variants"].items())
            rows += [(BASELINE_LABELS.get(b, b), row) for b, row in (entry.get("baselines") or {}).items()]
            for label, row in rows:
                per_kind = row.get("corrupt_per_kind") or {}
                if kinds is None:
                    kinds = list(per_kind)
                    lines += ["| config | model | clean ref. | " + " | ".join(kinds) + " |",
                              "|---|---|---:|" + "---:|" * len(kinds)]
                clean = (row.get("corrupt_clean") or row.get("seen") or {}).get(metric)
                lines.append(f"| {name} | {label} | {_pct(clean)} | "
                             + " | ".join(_pct(per_kind.get(k, {}).get(metric)) for k in kinds) + " |")
    return "\n".join(lines) + "\n"


def ablation_rows_markdown(accuracy: dict) -> list:
    """Table 5's rows (the --variants of a configuration, in the paper's order) side by side: AUC
    and aIoU on every split with the 95% CI over seeds. Empty unless a configuration has 3 or more."""
    lines = []
    for name, entry in accuracy["configs"].items():
        present = [v for v in VARIANTS if v in entry["variants"]]  # VARIANTS is in the paper's order
        if len(present) < 3:
            continue
        if not lines:
            lines = ["", "### Ablation (Table 5)", "",
                     "The rows of GEAL's Table 5 trained the same way (unseen setting, same data, schedule and "
                     "seeds): mean over seeds [95% Student-t CI over seeds]. 2D only scores the full model's "
                     "2D branch on its 12 renders, mapped back to the points (geal.render.map_to_points); the "
                     "others score their 3D branch. Corrupt: mean over the suite's types; clean ref.: the same "
                     "samples uncorrupted.", "",
                     "| config | row | use_2d | use_cam | use_gafm | seen AUC | unseen AUC | corrupt AUC | "
                     "clean ref. AUC | seen aIoU | unseen aIoU | corrupt aIoU |",
                     "|---|---|:-:|:-:|:-:|---:|---:|---:|---:|---:|---:|---:|"]
        base = dict(entry["config"]["model"])
        for variant in present:
            row = entry["variants"][variant]
            label, trained_as, changes, _mode = VARIANTS[variant]
            flags = {**{k: base.get(k, True) for k in ("use_2d", "use_cam", "use_gafm")}, **changes}
            cells = [name, label] + ["✓" if flags[k] else "✗" for k in ("use_2d", "use_cam", "use_gafm")]
            for metric, splits in (("auc", ("seen", "unseen", "corrupt", "corrupt_clean")),
                                   ("aiou", ("seen", "unseen", "corrupt"))):
                for split in splits:
                    m = row.get(split) or {}
                    ci = _ci_of(row, split, metric, "seeds")
                    interval = f"[{_interval(ci)}]" if ci and ci.get("count", 0) >= 2 else ""
                    cells.append(f"{_pct(m.get(metric))} {interval}".strip())
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def _question_cell(value, percent: bool) -> tuple:
    """(mean, CI) cells of a question figure: a seed_ci dict (GEAL) or a plain number (a baseline)."""
    if isinstance(value, dict):
        mean = value.get("mean")
        return (_pct(mean) if percent else _frac(mean)), _interval(value, percent, bounds=(-1.0, 1.0))
    return (_pct(value) if percent else _frac(value)), ""


def question_markdown(accuracy: dict) -> list:
    """The question-conditioning table (geal.question_sensitivity on the seen-setting test split)."""
    rows = []
    for name, entry in accuracy["configs"].items():
        for variant, row in entry["variants"].items():
            if "question" in row:
                rows.append((name, f"**{variant}**", row["question"]))
        for baseline, row in (entry.get("baselines") or {}).items():
            if "question" in row:
                rows.append((name, BASELINE_LABELS.get(baseline, baseline), row["question"]))
        if "question_ceiling" in entry:
            rows.append((name, "ground truth (each question answered with its own mask)", entry["question_ceiling"]))
    if not rows:
        return []
    lines = ["", "### Question conditioning", "",
             "geal.question_sensitivity on the test objects (seen setting, every pair) that carry two or more "
             "affordances, each asked its own questions: the median Pearson correlation between the score "
             "maps of two different questions on one object (1 = the question is ignored), and the AUC of the "
             "own question's map against that affordance's mask minus the mean AUC of the object's other "
             "questions' maps against the same mask (0 = the question is worth nothing). GEAL: the model "
             "trained in the unseen setting, mean over seeds with the 95% Student-t CI over seeds. The ground "
             "truth's row is the ceiling (its correlation is how much an object's masks overlap). Issue 10's "
             "floor: median correlation <= 0.5 and own - other >= 10 AUC points.", "",
             "| config | model | objects | median corr. | CI seeds | own AUC % | other AUC % | own − other | CI seeds |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, label, q in rows:
        if q.get("error"):
            lines.append(f"| {name} | {label} | 0 | — | | — | — | — | |")
            continue
        corr, corr_ci = _question_cell(q.get("median_correlation"), percent=False)
        own, _ = _question_cell(q.get("own_auc"), percent=True)
        other, _ = _question_cell(q.get("other_auc"), percent=True)
        gap, gap_ci = _question_cell(q.get("own_minus_other"), percent=True)
        lines.append(f"| {name} | {label} | {q.get('objects', '')} | {corr} | {corr_ci} | {own} | {other} | {gap} | "
                     f"{gap_ci} |")
    return lines


def _error_bar(row: dict, split: str, metric: str, value: float):
    """(below, above) in % of the CI drawn on a bar: the seeds' CI, or the samples' with one seed."""
    ci = _ci_of(row, split, metric, "seeds")
    if not ci or ci.get("count", 0) < 2:
        ci = _ci_of(row, split, metric, "samples")
    return _bar(ci, value) or (0.0, 0.0)


BASELINE_STYLES = {"random": ("0.55", ":"), "height": ("tab:red", "--"), "class_height_prior": ("tab:purple", "--"),
                   "height_profile_prior": ("tab:brown", "--")}
VARIANT_COLOURS = {"full": "tab:blue", "3d_only": "tab:orange", "nogafm": "tab:green", "2d_only": "tab:pink"}


def _baseline_style(name: str):
    return BASELINE_STYLES.get(name, ("0.3", "--"))


def plot_accuracy(accuracy: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    configs = list(accuracy["configs"])
    splits = ("seen", "unseen", "corrupt")
    figure, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    for axis, metric in zip(axes, ("auc", "aiou")):
        variants = [v for v in VARIANT_ORDER if any(v in accuracy["configs"][n]["variants"] for n in configs)]
        per = max(1, len(variants))
        width = 0.8 / (per * len(configs))
        x = np.arange(len(splits))
        top = 0.0
        for c, name in enumerate(configs):
            entry = accuracy["configs"][name]
            for v, variant in enumerate(variants):
                row = entry["variants"].get(variant)
                if row is None:
                    continue
                values = [100 * (row[s][metric] or 0.0) for s in splits]
                errors = np.array([_error_bar(row, s, metric, values[i]) for i, s in enumerate(splits)]).T
                offset = (per * c + v - (per * len(configs) - 1) / 2) * width
                bars = axis.bar(x + offset, values, width, yerr=errors if errors.any() else None, capsize=3,
                                label=f"{variant} ({name})",
                                # A variant keeps its colour in every plot (never a baseline's line colour);
                                # a second configuration draws it lighter. `variants` come from VARIANT_ORDER.
                                color=VARIANT_COLOURS[variant], alpha=0.55 if c else 1.0,
                                error_kw={"elinewidth": 1})
                axis.bar_label(bars, fmt="%.0f", fontsize=7, label_type="center")
                top = max(top, max(values[i] + errors[1][i] for i in range(len(splits))))
            # Baselines: a line across this configuration's bars in each split group.
            left = (per * c - (per * len(configs) - 1) / 2 - 0.5) * width
            for baseline, row in (entry.get("baselines") or {}).items():
                colour, style = _baseline_style(baseline)
                for i, split in enumerate(splits):
                    value = (row.get(split) or {}).get(metric)
                    if value is None:
                        continue
                    axis.hlines(100 * value, x[i] + left, x[i] + left + per * width, colors=colour, linestyles=style,
                                linewidth=2, label=(BASELINE_LABELS.get(baseline, baseline) + " (baseline)")
                                if c == 0 and i == 0 else None)
                    top = max(top, 100 * value)
        axis.set_xticks(x, splits)
        axis.set_ylim(0, min(105.0, max(10.0, top * 1.12)))
        label = "AUC" if metric == "auc" else "aIoU"
        axis.set_ylabel(f"{label} %")
        axis.set_title(f"{label} on geal-synth: mean over seeds, 95% CI over seeds\n"
                       "(over samples with one seed); lines: baselines", fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
    figure.tight_layout(rect=(0, 0.06 + 0.035 * ((len(labels) - 1) // 4), 1, 1))
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_corruptions(accuracy: dict, path: str) -> None:
    """One panel per configuration x metric (AUC, aIoU) x corruption type: GEAL's variants per level
    with 95% CIs (over seeds; over samples with one seed), each variant's clean score on the same
    samples (the seen split for older results) as a dotted horizontal line, and the baselines'
    corrupted scores as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = list(accuracy["configs"])
    kinds = []
    for name in configs:
        for row in accuracy["configs"][name]["variants"].values():
            kinds += [k for k in row.get("corrupt_per_level", {}) if k not in kinds]
    panels = [(name, metric) for name in configs for metric in ("auc", "aiou")]
    all_levels = sorted({int(lv) for name in configs for row in accuracy["configs"][name]["variants"].values()
                         for levels in row.get("corrupt_per_level", {}).values() for lv in levels})
    columns = max(1, len(kinds))
    figure, axes = plt.subplots(len(panels), columns, figsize=(max(9.0, 2.6 * columns + 0.5), 2.4 * len(panels) + 1.0),
                                squeeze=False, sharex=True)
    handles = {}
    for r, (name, metric) in enumerate(panels):
        entry = accuracy["configs"][name]
        label = "AUC" if metric == "auc" else "aIoU"
        for k, kind in enumerate(kinds):
            axis = axes[r][k]
            for variant, row in entry["variants"].items():
                colour = VARIANT_COLOURS.get(variant, "tab:green")
                levels = row.get("corrupt_per_level", {}).get(kind)
                if not levels:
                    continue
                xs = sorted(int(lv) for lv in levels)
                ys = [100 * (levels[str(lv)][metric] or 0.0) for lv in xs]
                below, above = [], []
                for lv, y in zip(xs, ys):
                    cis = (row.get("corrupt_per_level_ci") or {}).get(kind, {}).get(str(lv), {}).get(metric, {})
                    ci = cis.get("seeds") if (cis.get("seeds") or {}).get("count", 0) >= 2 else cis.get("samples")
                    low, high = _bar(ci, y) or (0.0, 0.0)
                    below.append(low)
                    above.append(high)
                handle = axis.errorbar(xs, ys, yerr=[below, above] if any(below + above) else None, fmt="-o", markersize=3, capsize=2,
                                       color=colour, linewidth=1.3)
                handles.setdefault(f"{variant} (corrupted, 95% CI)", handle)
                clean = (row.get("corrupt_clean") or row.get("seen") or {}).get(metric)
                if clean is not None:
                    handles.setdefault(f"{variant} clean ({'same samples' if 'corrupt_clean' in row else 'seen'})",
                                       axis.axhline(100 * clean, color=colour, linestyle=":", linewidth=1.3))
            for baseline, row in (entry.get("baselines") or {}).items():
                levels = row.get("corrupt_per_level", {}).get(kind)
                if not levels:
                    continue
                colour, _ = _baseline_style(baseline)
                xs = sorted(int(lv) for lv in levels)
                handle, = axis.plot(xs, [100 * (levels[str(lv)][metric] or 0.0) for lv in xs], "--", color=colour,
                                    linewidth=1.0)
                handles.setdefault(f"{BASELINE_LABELS.get(baseline, baseline)} (baseline, corrupted)", handle)
            axis.set_xticks(all_levels or [1, 2, 3, 4, 5])
            if all_levels:
                axis.set_xlim(all_levels[0] - 0.3, all_levels[-1] + 0.3)
            axis.tick_params(labelsize=7)
            axis.set_title(f"{name}: {kind}", fontsize=8)
            if k == 0:
                axis.set_ylabel(f"{label} %", fontsize=8)
            if r == len(panels) - 1:
                axis.set_xlabel("severity level", fontsize=8)
    figure.legend(list(handles.values()), list(handles), loc="lower center", ncol=4, fontsize=7, frameon=False)
    figure.suptitle("Corrupted seen-pair test sets: GEAL (mean over seeds, 95% CI) against its clean score\n"
                    "on the same samples (dotted) and the baselines (dashed)", fontsize=9)
    figure.tight_layout(rect=(0, (0.35 + 0.18 * ((len(handles) - 1) // 4)) / figure.get_figheight(), 1,
                              1 - 0.45 / figure.get_figheight()))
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


def main(argv=None) -> int:
    from geal.atomic import atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("all", "accuracy", "timing"), default="all")
    parser.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "geal-bench-work"),
                        help="folder of the training runs, data and corrupted suites (outside the repository; "
                             "reused by reruns; default: %(default)s)")
    parser.add_argument("--out", default=RESULTS, help="results folder (default benchmarks/results)")
    parser.add_argument("--configs", nargs="+", default=["quickstart", "longer"], choices=("quickstart", "longer"))
    parser.add_argument("--epochs-scale", type=float, default=1.0,
                        help="multiply every stage's epochs (to fit a time budget; reported in the JSON)")
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=tuple(VARIANTS),
                        help="models to train (or reuse) and score: Table 5's rows; 2d_only scores the full "
                             "model's 2D branch (default: %(default)s). A run of other variants keeps the "
                             "earlier variants' results of the same configuration in the JSON")
    parser.add_argument("--kinds", nargs="+", default=None, help="corruption types (default: all 7)")
    parser.add_argument("--levels", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    parser.add_argument("--corrupt-samples", type=int, default=64,
                        help="samples per corrupted set (default %(default)s, the floor of issue 10; 0 = all)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                        help="training seeds (RunConfig.seed): each configuration and variant is trained once per "
                             "seed, and the tables report the mean with 95%% CIs over seeds (default: 0 1 2)")
    parser.add_argument("--objects", type=int, default=0,
                        help="geal-synth objects of the quickstart configuration (0: the config's own)")
    # 0: the configuration's own data.max_val_samples (the quickstart's is 0, its whole validation split), so the
    # benchmark selects each model's epoch as `geal quickstart` does; a cap of 16 let noise pick the epoch at 152
    # objects (benchmarks/results/quickstart_seeds_2026-12-25.md).
    parser.add_argument("--val-samples", type=int, default=0,
                        help="validation samples scored per epoch for model selection (default 0: the "
                             "configuration's own setting, the quickstart's whole validation split; N > 0 caps it)")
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
        # A run of some variants of a configuration keeps the other variants' results when the
        # configuration is the same (a Table 5 row added to an earlier full / 3D-only run).
        for name, entry in accuracy["configs"].items():
            before = previous.get(name)
            if before and before.get("config") == entry["config"]:
                kept = {v: row for v, row in before.get("variants", {}).items() if v not in entry["variants"]}
                entry["variants"] = dict(sorted({**kept, **entry["variants"]}.items(),
                                                key=lambda kv: VARIANT_ORDER.index(kv[0])
                                                if kv[0] in VARIANT_ORDER else len(VARIANT_ORDER)))
        accuracy["configs"] = {**{k: v for k, v in previous.items() if k not in accuracy["configs"]},
                               **accuracy["configs"]}
        order = ("quickstart", "longer")
        accuracy["configs"] = dict(sorted(accuracy["configs"].items(), key=lambda kv: order.index(kv[0])))
        results["accuracy"] = accuracy
        plot_accuracy(results["accuracy"], os.path.join(args.out, "bench_geal_accuracy.png"))
        plot_corruptions(results["accuracy"], os.path.join(args.out, "bench_geal_corruptions.png"))
    results["date_utc"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    atomic_write_text(json_path, json.dumps(results, indent=2) + "\n")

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
    atomic_write_text(os.path.join(args.out, "bench_geal.md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
