"""geal.checkpoint: atomic checkpoints that restore model, optimizer, scheduler and RNGs."""
import os
import random

import numpy as np
import pytest
import torch

from geal import checkpoint


def small_training_state():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2, weight_decay=1e-3)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=1, gamma=0.5)
    for _ in range(3):
        optimizer.zero_grad()
        model(torch.rand(5, 4)).pow(2).mean().backward()
        optimizer.step()
        scheduler.step()
    return model, optimizer, scheduler


def test_round_trip_restores_everything(tmp_path):
    model, optimizer, scheduler = small_training_state()
    path = tmp_path / "last.pt"
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    checkpoint.save_checkpoint(path, model=model, run_config={"seed": 0}, stage=2, epoch=3, step=1,
                               optimizer=optimizer, scheduler=scheduler, best_metric=0.25, best_epoch=2,
                               extra={"history": {"epochs": [{"epoch": 1}]}})
    expected = (random.random(), np.random.rand(), torch.rand(1))
    assert sorted(os.listdir(tmp_path)) == ["last.pt"]  # the temp file was renamed into place

    state = checkpoint.load_checkpoint(path)
    assert (state["stage"], state["epoch"], state["step"], state["best_metric"]) == (2, 3, 1, 0.25)
    assert state["extra"]["history"]["epochs"] == [{"epoch": 1}]
    checkpoint.set_rng_state(state["rng"])
    assert (random.random(), np.random.rand()) == expected[:2]
    assert torch.equal(torch.rand(1), expected[2])

    fresh, fresh_optimizer, fresh_scheduler = small_training_state()
    with torch.no_grad():
        for p in fresh.parameters():
            p.zero_()
    checkpoint.load_model_state(fresh, state, str(path))
    fresh_optimizer.load_state_dict(state["optimizer"])
    fresh_scheduler.load_state_dict(state["scheduler"])
    for a, b in zip(model.state_dict().values(), fresh.state_dict().values()):
        assert torch.equal(a, b)
    assert fresh_scheduler.get_last_lr() == scheduler.get_last_lr()


def test_unreadable_and_foreign_files_raise_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="--resume: no such checkpoint"):
        checkpoint.load_checkpoint(tmp_path / "absent.pt", "--resume")
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="cannot read .* as a geal checkpoint"):
        checkpoint.load_checkpoint(broken)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(ValueError, match="is not a geal checkpoint"):
        checkpoint.load_checkpoint(foreign)


def test_weights_of_another_architecture_are_refused(tmp_path):
    model, optimizer, scheduler = small_training_state()
    path = tmp_path / "a.pt"
    checkpoint.save_checkpoint(path, model=model, run_config={}, stage=1, epoch=1)
    other = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.ReLU(), torch.nn.Linear(16, 1))
    with pytest.raises(ValueError, match="another configuration.*shape mismatch"):
        checkpoint.load_model_state(other, checkpoint.load_checkpoint(path), str(path))


def test_load_for_inference_builds_the_trained_model_and_refuses_other_weights(tmp_path):
    from geal.models import GEAL
    from training_fixtures import tiny_run_config

    run = tiny_run_config()
    torch.manual_seed(0)
    model = GEAL(run.model_config())
    path = tmp_path / "best.pt"
    checkpoint.save_checkpoint(path, model=model, run_config=run.to_dict(), stage=2, epoch=1,
                               model_hash=run.model_hash())
    loaded, loaded_config = checkpoint.load_for_inference(path)
    assert not loaded.training
    assert loaded_config.to_dict() == run.to_dict()
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)

    # weights that do not fit the configuration stored beside them (another configuration's model)
    state = checkpoint.load_checkpoint(path)
    state["config"]["model"]["ffn_dim"] = 32
    torch.save(state, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="--checkpoint: .* another configuration"):
        checkpoint.load_for_inference(tmp_path / "mismatch.pt")
    # a stored configuration this version rejects
    state["config"]["model"]["no_such_field"] = 1
    torch.save(state, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="holds a configuration this version of geal does not accept"):
        checkpoint.load_for_inference(tmp_path / "foreign.pt")


def test_frozen_wheel_weights_are_stored_as_hashes_and_verified_on_load(tmp_path):
    from tiny_checkpoint import write_tiny_checkpoint

    from geal.models import GEAL

    path = write_tiny_checkpoint(tmp_path / "best.pt")
    state = checkpoint.load_checkpoint(path)
    assert set(state["external"]) == {"backbone.", "text_encoder.transformer."}
    assert not any(k.startswith(("backbone.", "text_encoder.transformer.")) for k in state["model"])
    model, run_config = checkpoint.load_for_inference(path)
    torch.manual_seed(0)  # write_tiny_checkpoint's seed: the model it saved
    original = GEAL(run_config.model_config()).state_dict()
    restored = model.state_dict()
    assert original.keys() == restored.keys()
    assert all(torch.equal(original[k], restored[k]) for k in original)
    # the rest of the model is what takes room: the two wheels' weights are ~105 MB
    stored = sum(v.numel() * v.element_size() for v in state["model"].values())
    assert os.path.getsize(path) < stored + 1_000_000

    # other installed weights than the trained ones: refused, naming the module
    other = GEAL(run_config.model_config())
    with torch.no_grad():
        next(other.backbone.parameters()).add_(1e-3)
    with pytest.raises(ValueError, match=r"trained with other weights for 'backbone'"):
        checkpoint.load_model_state(other, state, str(path))
    # strict: a stored tensor missing from the file is an error, not silently the constructor's
    del state["model"][next(k for k in state["model"] if k.startswith("pointnet."))]
    with pytest.raises(ValueError, match="1 parameter\\(s\\) missing from the checkpoint"):
        checkpoint.load_model_state(GEAL(run_config.model_config()), state, str(path))


def test_a_frozen_module_that_changed_is_stored_in_full(tmp_path):
    from tiny_checkpoint import tiny_run_config

    from geal.models import GEAL

    run_config = tiny_run_config(use_2d=False, use_cam=False)
    model = GEAL(run_config.model_config())
    checkpoint.remember_pristine_weights(model)
    with torch.no_grad():
        next(model.text_encoder.transformer.parameters()).mul_(0.5)
    path = tmp_path / "last.pt"
    checkpoint.save_checkpoint(path, model=model, run_config=run_config.to_dict(), stage=2, epoch=1)
    state = checkpoint.load_checkpoint(path)
    assert "text_encoder.transformer." not in state["external"]
    fresh = GEAL(run_config.model_config())
    checkpoint.load_model_state(fresh, state, str(path))
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), fresh.state_dict().values()))
