"""geal.evaluate and `geal eval`: the paper's tables on a tiny geal-synth set with a tiny untrained
checkpoint — metrics present and finite, per-class / per-affordance keys that match the data,
corruption rows averaged over levels, ablation rows, and files written."""
import json
import math

import numpy as np
import pytest
import torch

from geal.cli import main
from geal.evaluate import (ABLATION_ROWS, check_ablation_row, corruption_markdown, evaluate_ablation,
                           evaluate_corruptions, evaluate_model, predict_batch, results_markdown,
                           summarize_corruptions)
from tiny_checkpoint import write_tiny_checkpoint

METRICS = ("auc", "aiou", "sim", "mae")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from geal.data.synth import generate, object_split

    # The fewest objects whose split assignment puts 3 of them in test.
    count = next(n for n in range(1, 1000) if [object_split(i) for i in range(n)].count("test") == 3)
    root = tmp_path_factory.mktemp("synth") / "geal-synth"
    generate(root, num_objects=count, seed=0, fmt="laso", progress=False)
    return root


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("ck") / "full.pt")


@pytest.fixture(scope="module")
def loaded(checkpoint):
    from geal.predict import load_model

    return load_model(checkpoint)


@pytest.fixture(scope="module")
def test_set(synth):
    from geal.data import open_dataset

    return open_dataset(synth, "test", setting="seen", training=False)


def _assert_entry_finite(entry):
    for name in METRICS:
        value = entry[name]
        if name == "auc" and value is None:
            continue
        assert isinstance(value, float) and math.isfinite(value), (name, value)
        assert 0.0 <= value <= 1.0


def test_evaluate_model_tables_match_the_data(loaded, test_set):
    result = evaluate_model(loaded.model, test_set, batch_size=4, progress=False)
    assert result["num_samples"] == len(test_set)
    _assert_entry_finite(result["overall"])
    assert result["overall"]["auc"] is not None  # geal-synth has two-class masks
    classes = {test_set[i]["object_class"] for i in range(len(test_set))}
    affordances = {test_set[i]["affordance"] for i in range(len(test_set))}
    assert set(result["per_class"]) == classes
    assert set(result["per_affordance"]) == affordances
    assert sum(e["count"] for e in result["per_class"].values()) == len(test_set)
    for entry in list(result["per_class"].values()) + list(result["per_affordance"].values()):
        _assert_entry_finite(entry)
    json.dumps(result, allow_nan=False)  # JSON-ready, no NaN
    markdown = results_markdown(result, title="seen")
    assert "Per object class" in markdown and sorted(classes)[0] in markdown


def test_evaluation_uses_question0_and_the_3d_branch_with_the_trained_fusion(loaded, test_set, synth):
    """Scores equal a direct 3D-branch forward with Question0, the checkpoint's GAFM untouched."""
    from geal.data import collate_samples

    model = loaded.model
    assert model.config.use_gafm  # the tiny checkpoint was trained (built) with fusion on
    batch = collate_samples([test_set[i] for i in range(2)])
    model.eval()
    with torch.no_grad():
        direct = model(batch["points"], batch["question"], batch["object_class"], branches=("3d",))["score3d"]
    via_eval = predict_batch(model, batch["points"], batch["question"], batch["object_class"], "3d")
    torch.testing.assert_close(via_eval, direct.float().clamp(0, 1))
    result = evaluate_model(model, test_set, batch_size=2, max_samples=2, progress=False, return_samples=True)
    from geal.metrics import sample_metrics

    expected = sample_metrics(direct[0], batch["mask"][0])
    assert result["samples"]["mae"][0] == pytest.approx(expected["mae"], abs=1e-6)
    assert model.config.use_gafm  # evaluation switched nothing off
    # Question0 (evaluation) differs from the training draws (Question1..14).
    from geal.data import open_dataset

    questions = {test_set[i]["question"] for i in range(len(test_set))}
    training = open_dataset(synth, "test", training=True, seed=1)
    assert {training[i]["question"] for i in range(len(training))} != questions


def test_2d_mode_maps_the_2d_branch_back_to_the_points(loaded, test_set):
    from geal.data import collate_samples
    from geal.render import map_to_points

    batch = collate_samples([test_set[0]])
    scores = predict_batch(loaded.model, batch["points"], batch["question"], batch["object_class"], "2d")
    assert scores.shape == batch["mask"].shape
    with torch.no_grad():
        score2d = loaded.model(batch["points"], batch["question"], batch["object_class"], branches=("2d",))["score2d"]
    torch.testing.assert_close(scores, map_to_points(batch["points"], score2d.unsqueeze(2))[..., 0].clamp(0, 1))


def test_summarize_corruptions_averages_levels_and_skips_undefined_auc():
    def entry(auc, aiou):
        return {"auc": auc, "aiou": aiou, "sim": aiou / 2, "mae": 1 - aiou, "count": 3}

    per_level = {"jitter": {str(lv): entry(0.5 + 0.1 * lv, 0.1 * lv) for lv in range(1, 6)},
                 "scale": {"1": entry(None, 0.2), "2": entry(0.8, 0.4)}}
    summary = summarize_corruptions(per_level)
    assert summary["per_kind"]["jitter"]["aiou"] == pytest.approx(0.3)
    assert summary["per_kind"]["jitter"]["auc"] == pytest.approx(0.8)
    assert summary["per_kind"]["jitter"]["levels"] == [1, 2, 3, 4, 5]
    assert summary["per_kind"]["scale"]["auc"] == pytest.approx(0.8)  # the undefined level is left out
    assert summary["per_kind"]["scale"]["aiou"] == pytest.approx(0.3)
    assert summary["mean"]["aiou"] == pytest.approx(0.3)
    assert summary["mean"]["auc"] == pytest.approx(0.8)
    markdown = corruption_markdown(summary)
    assert "| jitter | 5 |" in markdown and "| scale | 2 |" in markdown


def test_corruption_picture_is_written(tmp_path):
    from geal.evaluate import write_corruption_picture

    entry = {"auc": 0.7, "aiou": 0.2, "sim": 0.3, "mae": 0.2, "count": 2}
    summary = summarize_corruptions({"jitter": {"1": entry, "2": dict(entry, aiou=0.1)}, "rotate": {"1": entry}})
    path = write_corruption_picture(tmp_path, "corrupt", summary)
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_evaluate_corruptions_per_type_is_the_mean_over_levels(loaded, synth, tmp_path):
    from geal.corrupt import write_suite

    suite = tmp_path / "suite"
    write_suite(synth, suite, split="test", kinds=("jitter", "drop_global"), levels=(1, 3), progress=False)
    result = evaluate_corruptions(loaded.model, suite, batch_size=2, max_samples=2, progress=False)
    assert set(result["per_kind"]) == {"jitter", "drop_global"}
    for kind in ("jitter", "drop_global"):
        levels = result["per_level"][kind]
        assert set(levels) == {"1", "3"}
        for name in ("aiou", "sim", "mae"):
            expected = np.mean([levels[lv][name] for lv in levels])
            assert result["per_kind"][kind][name] == pytest.approx(expected)
        for entry in levels.values():
            _assert_entry_finite(entry)
    json.dumps(result, allow_nan=False)


def test_ablation_rows_check_the_training_flags(loaded, test_set, tmp_path):
    with pytest.raises(ValueError, match="use_2d=False"):
        check_ablation_row("3d", loaded.model)  # the full model cannot stand in for "3D only"
    with pytest.raises(ValueError, match="use_gafm=False"):
        check_ablation_row("2d3d_cam", loaded.model)
    from geal.predict import load_model

    only3d = load_model(write_tiny_checkpoint(tmp_path / "only3d.pt", use_2d=False, use_cam=False)).model
    result = evaluate_ablation({"full": (loaded.model, "full.pt"), "2d": (loaded.model, "full.pt"),
                                "3d": (only3d, "only3d.pt")}, test_set, batch_size=2, max_samples=2,
                               progress=False)
    assert list(result["rows"]) == ["2d", "3d", "full"]  # the paper's order
    assert result["rows"]["2d"]["mode"] == "2d" and result["rows"]["3d"]["flags"]["use_2d"] is False
    for row in result["rows"].values():
        _assert_entry_finite(row["overall"])
    assert set(ABLATION_ROWS) == {"2d", "3d", "2d3d_cam", "full"}


def test_eval_cli_writes_markdown_and_json(checkpoint, synth, tmp_path, capsys):
    out = tmp_path / "eval"
    code = main(["eval", "--checkpoint", str(checkpoint), "--data", str(synth), "--split", "seen",
                 "--out", str(out), "--batch-size", "4", "--max-samples", "4", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "Per affordance" in captured.out
    result = json.loads((out / "eval_seen.json").read_text())
    assert result["flags"]["use_gafm"] is True and result["stage"] == 2
    assert (out / "eval_seen.md").read_text().count("|") > 20
    for png in ("eval_seen_per_class.png", "eval_seen_per_affordance.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))

    code = main(["eval", "--data", str(synth), "--ablation", f"2d={checkpoint}", f"full={checkpoint}",
                 "--out", str(out), "--batch-size", "1", "--max-samples", "1", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    table = (out / "ablation_seen.md").read_text()
    assert "2D only" in table and "full (with GAFM)" in table
    assert (out / "ablation_seen.png").is_file()


def test_eval_cli_bad_arguments_give_clear_messages(checkpoint, synth, tmp_path, capsys):
    stage1 = write_tiny_checkpoint(tmp_path / "stage1.pt", stage=1)
    cases = [
        (["--data", str(synth), "--ablation", f"full={stage1}"], "stage-1 checkpoint"),
        (["--checkpoint", str(checkpoint), "--data", str(tmp_path / "none")], "--data"),
        (["--checkpoint", str(tmp_path / "none.pt"), "--data", str(synth)], "--checkpoint"),
        (["--data", str(synth)], "--checkpoint"),
        (["--checkpoint", str(checkpoint), "--data", str(synth), "--ablation", "3d"], "use_2d=False"),
        (["--checkpoint", str(checkpoint), "--data", str(synth), "--ablation", "bogus"], "unknown row"),
        (["--checkpoint", str(checkpoint), "--data", str(synth), "--corrupt", str(tmp_path)], "--corrupt"),
    ]
    for arguments, message in cases:
        code = main(["eval", *arguments, "--out", str(tmp_path / "o"), "--no-progress", "--max-samples", "1"])
        err = capsys.readouterr().err
        assert code == 2, arguments
        assert message in err and "Traceback" not in err, (arguments, err)
