"""geal.train: the two stages learn, write checkpoints/logs, cache the backbone, resume exactly."""
import dataclasses
import os

import pytest
import torch

from geal import cli
from geal.checkpoint import load_checkpoint
from geal.train import read_csv, train_stage
from training_fixtures import single_thread, tiny_run_config, write_tiny_laso


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    yield from single_thread()


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return write_tiny_laso(tmp_path_factory.mktemp("tiny_laso"))


def quiet(message):  # the trainer's one-line log
    pass


def weights(path):
    return load_checkpoint(path)["model"]


def assert_same_state(a: dict, b: dict):
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


@pytest.fixture(scope="module")
def stage1_run(tiny_data, tmp_path_factory):
    """Stage 1 for 2 epochs on the tiny set (shared by the tests below)."""
    out = tmp_path_factory.mktemp("run")
    result = train_stage(tiny_run_config(epochs=2), 1, str(out), data_root=str(tiny_data), progress=False, log=quiet)
    return out, result


def test_stage1_writes_checkpoints_logs_and_selects_on_validation(stage1_run):
    out, result = stage1_run
    folder = out / "stage1"
    assert result.epochs_done == 2
    for name in ("last.pt", "best.pt", "epochs.csv", "steps.csv", "config.yaml"):
        assert (folder / name).is_file(), name
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(folder / "tensorboard"))
    epochs = read_csv(folder / "epochs.csv")
    assert [row["epoch"] for row in epochs] == [1, 2]
    assert all(row["val_aiou"] is not None and 0 <= row["val_aiou"] <= 1 for row in epochs)
    best_row = max(epochs, key=lambda row: row["val_aiou"])
    best = load_checkpoint(folder / "best.pt")
    assert best["epoch"] == best_row["epoch"] == result.best_epoch
    assert best["best_metric"] == pytest.approx(best_row["val_aiou"])
    last = load_checkpoint(folder / "last.pt")
    assert (last["stage"], last["epoch"], last["step"]) == (1, 2, 0)
    assert last["scheduler"]["last_epoch"] == 2
    assert len(read_csv(folder / "steps.csv")) == epochs[-1]["global_step"]


def test_backbone_features_come_from_the_cache_after_the_first_epoch(stage1_run, tiny_data, tmp_path, monkeypatch):
    from geal.models import GEAL

    calls = []
    real = GEAL.backbone_features

    def counting(self, points):  # the real backbone, counted
        calls.append(points.shape[0])
        return real(self, points)

    monkeypatch.setattr(GEAL, "backbone_features", counting)
    out = tmp_path / "run"
    config = tiny_run_config(epochs=2)
    result = train_stage(config, 1, str(out), data_root=str(tiny_data), progress=False, log=quiet)
    clouds = 3 + 1  # train + val objects of the tiny set, each computed exactly once
    assert sum(calls) == clouds == result.cache_misses
    assert result.cache_hits > 0
    # Another run over the same data and backbone reuses the cache and never calls the backbone.
    calls.clear()
    config.stage1 = dataclasses.replace(config.stage1, epochs=1)
    train_stage(config, 1, str(tmp_path / "again"), data_root=str(tiny_data), progress=False, log=quiet,
                cache_dir=str(out / "feature_cache"))
    assert calls == []


def test_stage2_trains_the_3d_branch_from_stage1_and_reduces_the_loss(stage1_run, tiny_data):
    out, stage1 = stage1_run
    config = tiny_run_config(epochs=6, batch_size=8, lr_step_size=10)
    result = train_stage(config, 2, str(out), data_root=str(tiny_data), progress=False, log=quiet)
    epochs = read_csv(out / "stage2" / "epochs.csv")
    # one step per epoch: epoch 1's loss is the loss of the stage-1 weights
    assert epochs[-1]["train_loss"] < 0.9 * epochs[0]["train_loss"]
    assert all(row["train_consistency_loss"] > 0 for row in epochs)  # CAM consistency is in the loss
    before, after = weights(stage1.best_path), weights(result.last_path)
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert any("cam" in k for k in changed), "the CAM up-sampler is trained in stage 2"
    assert changed, "stage 2 changed nothing"
    frozen_2d = [k for k in before if k.startswith(("backbone", "image_backbone")) and k not in changed]
    assert all(not k.startswith(("backbone", "image_backbone")) for k in changed), "the 2D backbone stays frozen"
    del frozen_2d


def test_resume_after_an_interruption_ends_with_the_same_weights(stage1_run, tiny_data, tmp_path):
    out1, stage1 = stage1_run
    config = tiny_run_config(epochs=2, batch_size=1, checkpoint_every_steps=1, max_steps_per_epoch=3)
    straight = tmp_path / "straight"
    train_stage(config, 2, str(straight), data_root=str(tiny_data), init=stage1.best_path, progress=False, log=quiet)

    broken = tmp_path / "broken"
    # killed after step 2 of epoch 1 (mid-epoch), then after the end of epoch 1, then run to the end
    first = train_stage(config, 2, str(broken), data_root=str(tiny_data), init=stage1.best_path, progress=False,
                        log=quiet, stop_after_steps=2)
    assert first.stopped_early and load_checkpoint(broken / "stage2" / "last.pt")["step"] == 2
    second = train_stage(config, 2, str(broken), data_root=str(tiny_data), resume=True, progress=False, log=quiet,
                         stop_after_steps=1)
    assert second.stopped_early and load_checkpoint(broken / "stage2" / "last.pt")["epoch"] == 1
    train_stage(config, 2, str(broken), data_root=str(tiny_data), resume=True, progress=False, log=quiet)

    a, b = load_checkpoint(straight / "stage2" / "last.pt"), load_checkpoint(broken / "stage2" / "last.pt")
    assert_same_state(a["model"], b["model"])
    for x, y in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert_same_state(x, y)
    assert read_csv(straight / "stage2" / "steps.csv") == read_csv(broken / "stage2" / "steps.csv")
    assert [r["val_aiou"] for r in read_csv(straight / "stage2" / "epochs.csv")] == \
        [r["val_aiou"] for r in read_csv(broken / "stage2" / "epochs.csv")]


def test_bad_starts_give_clear_errors(stage1_run, tiny_data, tmp_path):
    out, stage1 = stage1_run
    with pytest.raises(FileNotFoundError, match="--resume: no checkpoint to resume"):
        train_stage(tiny_run_config(), 1, str(tmp_path / "fresh"), data_root=str(tiny_data), resume=True, log=quiet)
    with pytest.raises(FileNotFoundError, match="--init: stage 2 starts from a stage-1 checkpoint"):
        train_stage(tiny_run_config(), 2, str(tmp_path / "fresh"), data_root=str(tiny_data), log=quiet)
    other = tiny_run_config()
    other.model = dict(other.model, ffn_dim=32)
    with pytest.raises(ValueError, match="another model configuration.*ffn_dim"):
        train_stage(other, 2, str(tmp_path / "other"), data_root=str(tiny_data), init=stage1.best_path, log=quiet)
    changed = tiny_run_config(lr=5e-4)
    with pytest.raises(ValueError, match="other stage1 settings.*stage1.lr"):
        train_stage(changed, 1, str(out), data_root=str(tiny_data), resume=True, log=quiet)
    with pytest.raises(ValueError, match="already holds a stage-1 run.*--resume"):
        train_stage(tiny_run_config(), 1, str(out), data_root=str(tiny_data), log=quiet)
    with pytest.raises(FileNotFoundError, match="--data: no such dataset folder"):
        train_stage(tiny_run_config(), 1, str(tmp_path / "x"), data_root=str(tmp_path / "absent"), log=quiet)


def test_cli_train_help_and_errors(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--stage", "--config", "--data", "--out", "--resume", "--init", "torchrun"):
        assert option in text
    assert cli.main(["train", "--stage", "1", "--config", str(tmp_path / "absent.yaml")]) == 2
    assert "--config: no such file" in capsys.readouterr().err
