"""geal quickstart: a tiny end-to-end smoke run (generate, train both stages, evaluate, report)."""
import json

import pytest

from geal import cli, config
from training_fixtures import single_thread, TINY_MODEL


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    yield from single_thread()


def test_quickstart_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["quickstart", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--out", "--objects", "--seed"):
        assert option in text


def test_default_output_folder_is_not_a_configuration_name():
    # `geal quickstart` then `geal train --config quickstart` in the same directory must both work.
    out = cli.build_parser().parse_args(["quickstart"]).out
    assert out not in config.shipped_configs() and out.split("/")[0] not in config.shipped_configs()


def test_quickstart_end_to_end_on_a_tiny_configuration(tmp_path, capsys):
    stage = dict(epochs=1, batch_size=2, max_steps_per_epoch=1, text_encoder_lr=0.0, lr=1e-3)
    tiny = config.from_dict({"model": dict(TINY_MODEL), "stage1": dict(stage, consistency_weight=0.0),
                             "stage2": stage, "data": {"max_val_samples": 2}})
    config.save(tiny, tmp_path / "tiny.yaml")
    out = tmp_path / "report"
    code = cli.main(["quickstart", "--out", str(out), "--objects", "57", "--config", str(tmp_path / "tiny.yaml"),
                     "--max-eval-samples", "2", "--max-corrupt-samples", "1", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    report = (out / "report.md").read_text()
    for heading in ("Does it learn?", "untrained", "Seen (trained pairs)", "Corruption suite", "Wall time",
                    "Does it read the question?", "baseline: height profile prior", "AUC 95% CI"):
        assert heading in report
    baselines = json.loads((out / "results" / "baselines.json").read_text())
    assert set(baselines) == {"random", "height", "class_height_prior", "height_profile_prior"}
    assert baselines["height"]["seen"]["num_samples"] == 2
    conditioning = json.loads((out / "results" / "question_conditioning.json").read_text())
    assert -1.0 <= conditioning["median_correlation"] <= 1.0 and conditioning["objects"] >= 1
    references = json.loads((out / "results" / "question_conditioning_references.json").read_text())
    truth = references["ground truth (each question answered with its own mask)"]
    assert truth["own_auc"] == 1.0 and truth["objects"] == conditioning["objects"]
    assert "| ground truth (each question answered with its own mask) |" in report
    assert "| baseline: height profile prior |" in report
    for picture in ("loss_curves.png", "heatmaps.png", "corruption_curves.png"):
        assert (out / picture).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({picture})" in report
    # the prediction heatmaps carry a colour bar: viridis' top (yellow) and bottom (purple) on the right edge
    import matplotlib.image
    import numpy as np
    image = matplotlib.image.imread(out / "heatmaps.png")
    strip = image[:, -int(0.08 * image.shape[1]):, :3].reshape(-1, 3)
    for end in ((0.993, 0.906, 0.144), (0.267, 0.005, 0.329)):
        assert (np.abs(strip - end).max(axis=1) < 0.03).sum() > 20
    assert " 1 CPU threads" not in report and "CPU thread" in report
    corruptions = json.loads((out / "results" / "corruptions.json").read_text())
    assert len(corruptions["per_kind"]) == 7
    seen = json.loads((out / "results" / "seen.json").read_text())
    assert seen["num_samples"] == 2 and 0 <= seen["overall"]["aiou"] <= 1
    assert json.loads((out / "results" / "timings.json").read_text())["total"] > 0
    # a second run in the same folder reuses data, checkpoints and the suite instead of failing
    assert cli.main(["quickstart", "--out", str(out), "--objects", "57", "--config", str(tmp_path / "tiny.yaml"),
                     "--max-eval-samples", "2", "--max-corrupt-samples", "1", "--no-progress"]) == 0


def test_thread_count_is_fixed_recorded_and_never_follows_the_load(tmp_path, monkeypatch, capsys):
    from geal.commands import quickstart

    out = str(tmp_path / "run")
    # a machine far busier than its cores (the old rule switched to 1 thread here)
    monkeypatch.setattr(quickstart.os, "getloadavg", lambda: (64.0, 64.0, 64.0))
    assert quickstart.choose_threads(0, out) == (quickstart.DEFAULT_THREADS, "the default; --threads to choose")
    assert quickstart.choose_threads(3, out)[0] == 3
    (tmp_path / "run").mkdir()
    quickstart.record_threads(out, 3, "--threads")
    assert json.loads((tmp_path / "run" / quickstart.THREADS_FILE).read_text())["torch_threads"] == 3
    # a resumed run trains on the count the folder was started with, unless told otherwise (with a note)
    assert quickstart.choose_threads(0, out)[0] == 3
    capsys.readouterr()
    assert quickstart.choose_threads(1, out)[0] == 1
    assert "started with 3 torch threads" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--threads: expected an integer >= 0"):
        quickstart.choose_threads(-1, out)
    # the run's config.yaml names the count and still loads as a configuration
    path = tmp_path / "run" / "config.yaml"
    config.save(config.load("quickstart"), path)
    quickstart._note_threads_in_config(str(path), 3)
    assert path.read_text().startswith("# geal quickstart trained this run on 3 torch threads")
    assert config.load(str(path)).to_dict() == config.load("quickstart").to_dict()


def test_help_and_readme_state_the_same_timings():
    import os
    import re

    from geal.commands.quickstart import DESCRIPTION

    readme = open(os.path.join(os.path.dirname(__file__), "..", "..", "README.md"), encoding="utf-8").read()
    stated = re.search(r"about (\d+) min on 2 quiet cores, about (\d+) min on a busy machine", readme)
    assert stated, "README no longer states the quickstart's time"
    help_text = " ".join(DESCRIPTION.split())
    assert f"About {stated.group(1)} minutes on 2 quiet CPU cores" in help_text
    assert f"about {stated.group(2)} when other jobs keep the machine busy" in help_text
    for measured in re.findall(r"\((\d+\.\d) min measured", help_text):
        assert f"{measured} min wall" in readme
