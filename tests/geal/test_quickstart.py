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
    for heading in ("Does it learn?", "untrained", "Seen (trained pairs)", "Corruption suite", "Wall time"):
        assert heading in report
    for picture in ("loss_curves.png", "heatmaps.png"):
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
