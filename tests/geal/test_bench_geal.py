"""benchmarks/bench_geal.py's accuracy part (issue 10, items 1 and 4): every (config, variant) is
trained once per seed and reported with CIs over seeds and over samples, the question-blind
baselines are scored on the same samples, the question-conditioning figures are kept per model, the
corrupted sets are evenly spread samples with a clean reference on the same samples, and a rerun
reuses the finished trainings. Tiny model, one optimisation step per stage, two seeds, 2 x 1
corrupted sets of 4 samples."""
import json

import pytest

from script_loader import load_script
from tiny_checkpoint import TINY_MODEL

bench = load_script("benchmarks/bench_geal.py")


def test_sample_ci_resamples_samples_averaged_over_runs():
    # Two seeds that disagree on every sample but agree on the mean: averaged per sample, each
    # sample is 0.5 and the bootstrap interval collapses; pooled, it would be wide.
    ci = bench.sample_ci([[0.0, 1.0, 0.0, 1.0], [1.0, 0.0, 1.0, 0.0]])
    assert ci["method"] == "per-sample mean over runs" and ci["count"] == 4
    assert ci["low"] == pytest.approx(0.5) and ci["high"] == pytest.approx(0.5)
    # Undefined values (one-class AUC) are left out per sample; unequal runs are pooled.
    assert bench.per_sample_mean([[None, 0.2], [None, 0.4]]) == [None, pytest.approx(0.3)]
    pooled = bench.sample_ci([[0.0, 1.0], [0.0, 1.0, 1.0]])
    assert pooled["method"] == "pooled" and pooled["count"] == 5 and pooled["low"] < pooled["high"]


def test_spread_subset_spans_the_split():
    data = list(range(100))
    subset = bench.spread_subset(data, 5)
    assert list(subset.indices) == [0, 25, 50, 74, 99]
    assert bench.spread_subset(data, 0) is data and bench.spread_subset(data, 500) is data


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("bench")
    out, work = root / "out", root / "work"
    argv = ["--part", "accuracy", "--configs", "quickstart", "--objects", "1", "--epochs-scale", "0.01",
            "--max-steps", "1", "--seeds", "0", "1", "--corrupt-samples", "4", "--kinds", "jitter", "scale",
            "--levels", "2", "--val-samples", "2", "--model-overrides", json.dumps(TINY_MODEL),
            "--out", str(out), "--work", str(work)]
    try:
        assert bench.main(argv) == 0
        first = json.loads((out / "bench_geal.json").read_text())
        yield argv, out, work, first
    finally:
        torch.set_num_threads(before)


def test_bench_reports_seeds_baselines_and_question_figures(bench_run):
    _argv, out, work, results = bench_run
    entry = results["accuracy"]["configs"]["quickstart"]
    assert results["accuracy"]["seeds"] == [0, 1]
    for variant in ("full", "3d_only"):
        row = entry["variants"][variant]
        assert [p["seed"] for p in row["per_seed"]] == [0, 1]
        # One training folder per seed, each finished (done.json records the seed it trained with).
        for seed in (0, 1):
            done = json.loads((work / "quickstart" / f"{variant}-unseen-seed{seed}" / "done.json").read_text())
            assert done["config"]["seed"] == seed
        for split in ("seen", "unseen", "corrupt", "corrupt_clean"):
            per_seed = [p[split]["auc"] for p in row["per_seed"]]
            assert row[split]["auc"] == pytest.approx(sum(per_seed) / 2)
            for metric in ("auc", "aiou"):
                seeds_ci = row[f"{split}_ci"][metric]["seeds"]
                samples_ci = row[f"{split}_ci"][metric]["samples"]
                assert seeds_ci["count"] == 2
                assert seeds_ci["low"] <= seeds_ci["mean"] <= seeds_ci["high"]
                assert samples_ci["count"] >= 1 and samples_ci["low"] <= samples_ci["high"]
        # Two seeds give two different models (different initialisations).
        assert row["per_seed"][0]["seen"]["mae"] != row["per_seed"][1]["seen"]["mae"]
        assert row["seen_ci"]["aiou"]["samples"]["count"] == row["seen"]["count"]
        # The corrupted sets: 4 evenly spread samples each, and the clean reference on those samples.
        assert row["corrupt_clean"]["count"] == 4
        assert all(level["count"] == 4 for levels in row["corrupt_per_level"].values() for level in levels.values())
        assert set(row["corrupt_per_level_ci"]) == {"jitter", "scale"}
        q = row["question"]
        assert q["median_correlation"]["count"] == 2 and q["objects"] >= 1
        per_seed = [p["question"]["median_correlation"] for p in row["per_seed"]]
        assert q["median_correlation"]["mean"] == pytest.approx(sum(per_seed) / 2)
        assert q["own_minus_other"]["mean"] == pytest.approx(
            sum(p["question"]["own_minus_other"] for p in row["per_seed"]) / 2)
    # Baselines on every split, deterministic (no seed CI), on the same samples as GEAL.
    baselines = entry["baselines"]
    assert set(baselines) == {"random", "height", "class_height_prior", "height_profile_prior"}
    full = entry["variants"]["full"]
    for row in baselines.values():
        for split in ("seen", "unseen", "corrupt_clean"):
            assert row[split]["count"] == full[split]["count"]
            assert "seeds" in row[f"{split}_ci"]["auc"] and row[f"{split}_ci"]["auc"]["seeds"]["count"] == 1
        assert row["corrupt"]["auc"] is not None
    assert 0.35 < baselines["random"]["seen"]["auc"] < 0.65
    # Question figures: a question-blind baseline gains nothing from the question, the affordance
    # prior does (it knows which affordance is asked).
    assert baselines["height"]["question"]["own_minus_other"] == pytest.approx(0.0, abs=1e-12)
    assert baselines["height"]["question"]["median_correlation"] == pytest.approx(1.0)
    assert baselines["height_profile_prior"]["question"]["own_minus_other"] > 0.0
    # The ceiling: the masks themselves, on the same objects.
    ceiling = entry["question_ceiling"]
    assert ceiling["own_auc"] == 1.0 and ceiling["objects"] == full["question"]["objects"]
    assert ceiling["own_minus_other"] > baselines["height_profile_prior"]["question"]["own_minus_other"]
    # The markdown carries the CIs, the baselines and the question table; the figures exist.
    text = (out / "bench_geal.md").read_text()
    for needle in ("AUC CI seeds", "aIoU CI samples", "height-profile prior", "clean ref.", "### Question conditioning",
                   "seeds 0, 1", "| ground truth (each question answered with its own mask) |"):
        assert needle in text, needle
    for name in ("bench_geal_accuracy.png", "bench_geal_corruptions.png"):
        assert (out / name).stat().st_size > 10_000


def test_bench_rerun_reuses_finished_trainings(bench_run, capsys):
    argv, out, work, first = bench_run
    capsys.readouterr()
    assert bench.main(argv) == 0
    log = capsys.readouterr().out
    assert log.count("reusing ") == 4  # 2 variants x 2 seeds
    assert "training full" not in log and "training 3d_only" not in log
    second = json.loads((out / "bench_geal.json").read_text())
    for variant in ("full", "3d_only"):
        a = first["accuracy"]["configs"]["quickstart"]["variants"][variant]
        b = second["accuracy"]["configs"]["quickstart"]["variants"][variant]
        assert [p["train_seconds_unseen"] for p in a["per_seed"]] == [p["train_seconds_unseen"] for p in b["per_seed"]]
        assert a["seen"] == b["seen"] and a["corrupt"] == b["corrupt"]


def test_bench_adds_table5_rows_to_an_earlier_run(bench_run, capsys):
    # The Table 5 rows run later on the same work folder: the full model is reused (2d_only scores its
    # 2D branch, nothing new is trained for it), the no-GAFM model is trained per seed, and the JSON
    # keeps the earlier full / 3D-only results beside the new rows.
    argv, out, work, first = bench_run
    capsys.readouterr()
    assert bench.main(argv + ["--variants", "nogafm", "2d_only"]) == 0
    log = capsys.readouterr().out
    assert "training nogafm" in log and "training full" not in log
    assert log.count("reusing ") == 2  # full, once per seed, for the 2D-only row
    for seed in (0, 1):
        done = json.loads((work / "quickstart" / f"nogafm-unseen-seed{seed}" / "done.json").read_text())
        assert done["config"]["model"]["use_gafm"] is False
    results = json.loads((out / "bench_geal.json").read_text())
    variants = results["accuracy"]["configs"]["quickstart"]["variants"]
    assert list(variants) == ["full", "3d_only", "nogafm", "2d_only"]
    earlier = first["accuracy"]["configs"]["quickstart"]["variants"]
    assert variants["full"]["seen"] == earlier["full"]["seen"]  # kept, not rerun
    assert variants["2d_only"]["trained_as"] == "full" and variants["2d_only"]["scores_from"] == "2d"
    assert variants["nogafm"]["trained_as"] == "nogafm" and variants["nogafm"]["scores_from"] == "3d"
    # The 2D branch's scores are not the 3D branch's: another row, other numbers.
    assert variants["2d_only"]["seen"]["mae"] != variants["full"]["seen"]["mae"]
    text = (out / "bench_geal.md").read_text()
    assert "### Ablation (Table 5)" in text and "2D + 3D + CAM (no GAFM)" in text and "(full's)" in text
    with pytest.raises(ValueError, match="not trained on its own"):
        bench.train_variant(None, "2d_only", "unseen", str(work / "x"), str(work), print)
