"""geal.train: the two stages learn, write checkpoints/logs, cache the backbone, resume exactly.

The data is one geal-synth mug (4 samples) for training and one for validation, 256 points each;
the model is the tiny configuration of training_fixtures. Stage 1 runs once per module and the
stage-2 tests start from its checkpoint.
"""
import dataclasses
import math
import os

import pytest
import torch

from geal import cli
from geal.checkpoint import load_checkpoint
from geal.train import read_csv, train_stage
from training_fixtures import single_thread, tiny_run_config, write_tiny_laso

TRAIN_CLOUDS, VAL_CLOUDS = 1, 1


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    yield from single_thread()


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return write_tiny_laso(tmp_path_factory.mktemp("tiny_laso"))


def quiet(message):  # the trainer's one-line log
    pass


def assert_same_state(a: dict, b: dict):
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


@pytest.fixture(scope="module")
def stage1_run(tiny_data, tmp_path_factory):
    """Stage 1 for 2 epochs x 2 steps, counting the real backbone's calls."""
    from geal.models import GEAL

    calls = []
    real = GEAL.backbone_features

    def counting(self, points):  # the real backbone, counted
        calls.append(points.shape[0])
        return real(self, points)

    out = tmp_path_factory.mktemp("run")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(GEAL, "backbone_features", counting)
        result = train_stage(tiny_run_config(epochs=2), 1, str(out), data_root=str(tiny_data), progress=False,
                             log=quiet)
    return out, result, calls


def test_stage1_writes_checkpoints_logs_and_selects_on_validation(stage1_run):
    out, result, _ = stage1_run
    folder = out / "stage1"
    assert result.epochs_done == 2
    for name in ("last.pt", "best.pt", "epochs.csv", "steps.csv", "config.yaml"):
        assert (folder / name).is_file(), name
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(folder / "tensorboard"))
    epochs = read_csv(folder / "epochs.csv")
    assert [row["epoch"] for row in epochs] == [1, 2]
    assert all(row["val_aiou"] is not None and 0 <= row["val_aiou"] <= 1 for row in epochs)
    best_row = max(epochs, key=lambda row: row["val_auc"])  # first of equal values wins, as in training
    best = load_checkpoint(folder / "best.pt")
    assert best["epoch"] == best_row["epoch"] == result.best_epoch
    assert best["best_metric"] == pytest.approx(best_row["val_auc"])
    last = load_checkpoint(folder / "last.pt")
    assert (last["stage"], last["epoch"], last["step"]) == (1, 2, 0)
    assert last["scheduler"]["last_epoch"] == 2
    assert last["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-3 * 0.5 ** 2)  # StepLR(1, 0.5)
    steps = read_csv(folder / "steps.csv")
    assert len(steps) == epochs[-1]["global_step"] == 4  # 4 samples, batch 2, 2 epochs


def test_backbone_features_come_from_the_cache_after_the_first_epoch(stage1_run, tiny_data, tmp_path):
    out, result, calls = stage1_run
    # every cloud (train and validation) went through the backbone exactly once, in epoch 1
    assert sum(calls) == TRAIN_CLOUDS + VAL_CLOUDS == result.cache_misses
    assert result.cache_hits > 0
    # another run over the same data and backbone reuses the cache: the backbone is never called
    from geal.models import GEAL

    again = []
    real = GEAL.backbone_features
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(GEAL, "backbone_features", lambda self, points: again.append(1) or real(self, points))
        config = tiny_run_config(epochs=1, max_steps_per_epoch=1)
        rerun = train_stage(config, 1, str(tmp_path / "again"), data_root=str(tiny_data), progress=False,
                            log=quiet, cache_dir=str(out / "feature_cache"))
    assert again == [] and rerun.cache_misses == 0 and rerun.cache_hits > 0


def test_a_few_training_steps_reduce_the_loss(tiny_data, tmp_path):
    # the 3D branch alone (no 2D branch to start from), one step per epoch over the same 4 samples
    # (the questions still change every epoch and GAFM's gating noise is on; dropout and weight
    # decay are off so that 20 steps of a model this small show the trend clearly)
    config = tiny_run_config(epochs=20, batch_size=4, lr=3e-4, lr_step_size=100, weight_decay=0.0,
                             max_val_samples=1)
    config.model = dict(config.model, use_2d=False, use_cam=False, dropout=0.0)
    result = train_stage(config, 2, str(tmp_path / "run"), data_root=str(tiny_data), progress=False, log=quiet)
    losses = [row["train_loss"] for row in result.history]
    assert len(losses) == 20
    # epoch 1's loss is the loss of the initial weights; the last epochs' must be clearly lower
    assert sum(losses[-3:]) / 3 < 0.85 * losses[0], losses


def test_stage2_trains_the_3d_branch_and_cam_upsampler_from_stage1(stage1_run, tiny_data):
    out, stage1, _ = stage1_run
    config = tiny_run_config(epochs=1, batch_size=2, max_steps_per_epoch=1)
    result = train_stage(config, 2, str(out), data_root=str(tiny_data), progress=False, log=quiet)
    assert result.history[0]["train_consistency_loss"] > 0  # CAM's MSE is part of the loss
    assert result.history[0]["train_loss"] > result.history[0]["train_affordance_loss"]
    before, after = load_checkpoint(stage1.best_path), load_checkpoint(result.last_path)
    # the frozen wheel weights are not stored, only their hashes, which must not have moved
    assert set(before["external"]) == {"backbone.", "text_encoder.transformer."}
    assert before["external"] == after["external"]
    before, after = before["model"], after["model"]
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert any(k.startswith("pointnet.") for k in changed), "the 3D branch trains in stage 2"
    assert any(k.startswith("cam.upsampler.") for k in changed), "the CAM up-sampler trains in stage 2"
    frozen = [k for k in changed if k.startswith(("backbone.", "decoder2d.", "align2d.", "text_encoder."))]
    assert not frozen, f"frozen 2D-branch / text weights changed: {frozen[:3]}"


def test_resume_after_an_interruption_ends_with_the_same_weights(stage1_run, tiny_data, tmp_path):
    _, stage1, _ = stage1_run
    config = tiny_run_config(epochs=2, batch_size=1, checkpoint_every_steps=1, max_steps_per_epoch=2)
    straight = tmp_path / "straight"
    train_stage(config, 2, str(straight), data_root=str(tiny_data), init=stage1.best_path, progress=False, log=quiet)

    broken = tmp_path / "broken"
    # stopped (as by a kill) after step 1 of epoch 1, then after the end of epoch 1, then run to the end
    first = train_stage(config, 2, str(broken), data_root=str(tiny_data), init=stage1.best_path, progress=False,
                        log=quiet, stop_after_steps=1)
    assert first.stopped_early and load_checkpoint(broken / "stage2" / "last.pt")["step"] == 1
    second = train_stage(config, 2, str(broken), data_root=str(tiny_data), resume=True, progress=False, log=quiet,
                         stop_after_steps=1)
    assert second.stopped_early and load_checkpoint(broken / "stage2" / "last.pt")["epoch"] == 1
    train_stage(config, 2, str(broken), data_root=str(tiny_data), resume=True, progress=False, log=quiet)

    a, b = load_checkpoint(straight / "stage2" / "last.pt"), load_checkpoint(broken / "stage2" / "last.pt")
    assert_same_state(a["model"], b["model"])
    assert a["optimizer"]["state"].keys() == b["optimizer"]["state"].keys()
    for key in a["optimizer"]["state"]:
        assert_same_state(a["optimizer"]["state"][key], b["optimizer"]["state"][key])
    assert read_csv(straight / "stage2" / "steps.csv") == read_csv(broken / "stage2" / "steps.csv")
    assert [r["val_aiou"] for r in read_csv(straight / "stage2" / "epochs.csv")] == \
        [r["val_aiou"] for r in read_csv(broken / "stage2" / "epochs.csv")]


def test_bad_starts_give_clear_errors(stage1_run, tiny_data, tmp_path):
    out, stage1, _ = stage1_run
    data = str(tiny_data)
    with pytest.raises(FileNotFoundError, match="--resume: no checkpoint to resume"):
        train_stage(tiny_run_config(), 1, str(tmp_path / "fresh"), data_root=data, resume=True, log=quiet)
    with pytest.raises(FileNotFoundError, match="--init: stage 2 starts from a stage-1 checkpoint"):
        train_stage(tiny_run_config(), 2, str(tmp_path / "fresh"), data_root=data, log=quiet)
    other = tiny_run_config()
    other.model = dict(other.model, ffn_dim=32)
    with pytest.raises(ValueError, match="another model configuration.*ffn_dim"):
        train_stage(other, 2, str(tmp_path / "other"), data_root=data, init=stage1.best_path, log=quiet)
    changed = tiny_run_config(lr=5e-4)
    with pytest.raises(ValueError, match="other stage1 settings.*stage1.lr"):
        train_stage(changed, 1, str(out), data_root=data, resume=True, log=quiet)
    with pytest.raises(ValueError, match="already holds a stage-1 run.*--resume"):
        train_stage(tiny_run_config(), 1, str(out), data_root=data, log=quiet)
    with pytest.raises(FileNotFoundError, match="--data: no such dataset folder"):
        train_stage(tiny_run_config(), 1, str(tmp_path / "x"), data_root=str(tmp_path / "absent"), log=quiet)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"\x00" * 10)
    with pytest.raises(ValueError, match="--init: cannot read"):
        train_stage(tiny_run_config(), 2, str(tmp_path / "y"), data_root=data, init=str(broken), log=quiet)


def test_cli_train_help_and_errors(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--stage", "--config", "--data", "--out", "--resume", "--init", "torchrun"):
        assert option in text
    assert cli.main(["train", "--stage", "1", "--config", str(tmp_path / "absent.yaml")]) == 2
    assert "--config: no such file" in capsys.readouterr().err


def test_cli_train_on_an_empty_folder_leaves_no_empty_run_folder(capsys, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "run"
    assert cli.main(["train", "--stage", "1", "--config", "quickstart", "--data", str(empty), "--out", str(out)]) == 2
    assert "holds neither LASO files" in capsys.readouterr().err
    assert not out.exists()
    # a folder that was there before stays, with whatever it held
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert cli.main(["train", "--stage", "1", "--config", "quickstart", "--data", str(empty), "--out", str(out)]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_grouped_epoch_order_keeps_objects_together_and_covers_every_sample():
    from geal.train import DistInfo, EpochOrder

    groups = [[0, 1, 2], [3, 4], [5], [6, 7, 8, 9], [10, 11, 12, 13, 14]]  # the last is bigger than a batch
    single = DistInfo(rank=0, world_size=1, local_rank=0, device=torch.device("cpu"))
    order = EpochOrder(15, 4, seed=1, info=single, groups=groups)
    batches = order.batches(0)
    assert sorted(i for b in batches for i in b) == list(range(15))
    assert all(1 <= len(b) <= 4 for b in batches)
    for group in groups[:4]:  # every group that fits a batch lies in one batch
        assert sum(bool(set(group) & set(b)) for b in batches) == 1, (group, batches)
    assert order.batches(0) == batches and order.batches(1) != batches  # a function of the epoch
    # two ranks split the same batches between them
    ranks = [EpochOrder(15, 4, 1, DistInfo(rank=r, world_size=2, local_rank=r, device=torch.device("cpu")),
                        groups=groups).batches(0) for r in (0, 1)]
    assert sorted(ranks[0] + ranks[1]) == sorted(batches)
    with pytest.raises(ValueError, match="exactly once"):
        EpochOrder(15, 4, 1, single, groups=groups[:-1])


def test_resume_compares_stage_settings_and_reads_missing_keys_as_defaults():
    from geal.train import _changed_training_keys

    config = tiny_run_config()
    saved = {"stage2": dataclasses.asdict(config.stage2), "seed": config.seed}
    assert _changed_training_keys(saved, config, 2) == []
    older = dict(saved, stage2={k: v for k, v in saved["stage2"].items() if k != "negative_questions"})
    assert _changed_training_keys(older, config, 2) == []  # a checkpoint that predates the key
    config.stage2.negative_questions = 2
    assert _changed_training_keys(older, config, 2) == ["stage2.negative_questions"]
    config.stage2.epochs += 5  # more epochs is how a finished run trains further
    assert _changed_training_keys(older, config, 2) == ["stage2.negative_questions"]


def test_negative_questions_join_the_training_split(tiny_data, tmp_path):
    # stage 2 of the 3D branch with one negative question per training object: the trainer says how
    # many it added, each object's batch group grows by one, and training runs on them
    config = tiny_run_config(epochs=1, batch_size=4, negative_questions=1, group_by_object=True)
    config.model = dict(config.model, use_2d=False, use_cam=False)
    messages = []
    result = train_stage(config, 2, str(tmp_path / "run"), data_root=str(tiny_data), progress=False,
                         log=messages.append)
    from geal.data import open_dataset

    objects = {e[0] for e in open_dataset(str(tiny_data), "train", training=True).entries}
    added = [m for m in messages if "negative questions added" in m]
    assert added and added[0].startswith(f"stage 2: {len(objects)} negative questions added")
    assert result.epochs_done == 1 and all(math.isfinite(row["train_loss"]) for row in result.history)
