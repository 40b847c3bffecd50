"""Training checkpoints: written atomically, read back with clear errors.

A checkpoint is one ``torch.save`` file holding the model's state dict, the optimizer's and the
LR scheduler's, the RNG states of python, numpy and torch, the position in training (stage, epoch,
step within the epoch), the best validation metric so far, and the run configuration. Everything in
it is a tensor or a plain container, so it loads with ``torch.load(weights_only=True)``: reading a
checkpoint never runs code from the file.
"""
from __future__ import annotations

import os
import random
from typing import Any

import numpy as np
import torch

from geal.atomic import atomic_save

FORMAT = "geal-checkpoint-v1"


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temp file in the destination folder, then ``os.replace``: a reader (or a
    kill mid-write) never sees a half-written file."""
    atomic_save(path, lambda tmp: torch.save(obj, tmp))


def rng_state() -> dict:
    """RNG states of python, numpy and torch (CPU, and CUDA when present) as tensors/plain values."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned."""
    python = state["python"]
    # weights_only loading returns lists where tuples were saved; random.setstate wants tuples.
    random.setstate((python[0], tuple(python[1]), python[2]))
    numpy = state["numpy"]
    np.random.set_state((numpy["kind"], numpy["keys"].numpy().astype(np.uint32), numpy["pos"],
                         numpy["has_gauss"], numpy["cached"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The module inside a DistributedDataParallel wrapper (or the module itself)."""
    return model.module if hasattr(model, "module") and isinstance(
        model, torch.nn.parallel.DistributedDataParallel) else model


def save_checkpoint(path: str | os.PathLike, *, model: torch.nn.Module, run_config: dict, stage: int,
                    epoch: int, step: int = 0, optimizer=None, scheduler=None, best_metric: float | None = None,
                    best_epoch: int | None = None, model_hash: str | None = None, extra: dict | None = None) -> None:
    """Write a training checkpoint atomically.

    Args:
        path: destination file.
        model: the model (a DDP wrapper is unwrapped).
        run_config: RunConfig.to_dict() of the run.
        stage: 1 or 2.
        epoch: number of epochs completed (with step == 0), or the epoch in progress (step > 0).
        step: optimisation steps done in the epoch in progress (0 at an epoch boundary).
        optimizer: torch optimizer whose state is saved.
        scheduler: LR scheduler whose state is saved.
        best_metric: best validation metric so far.
        best_epoch: epoch that reached it.
        model_hash: hash of the full model configuration (RunConfig.model_hash()).
        extra: anything else (plain values / tensors).
    """
    state = {
        "format": FORMAT,
        "stage": int(stage),
        "epoch": int(epoch),
        "step": int(step),
        "model": unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "rng": rng_state(),
        "best_metric": best_metric,
        "best_epoch": best_epoch,
        "config": run_config,
        "model_hash": model_hash,
        "extra": extra or {},
    }
    atomic_torch_save(state, path)


def load_checkpoint(path: str | os.PathLike, argument: str = "checkpoint") -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Args:
        path: the file.
        argument: name of the option that gave it, for error messages (``--resume``, ``--init``).

    Returns:
        The checkpoint dict.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is unreadable or not a geal checkpoint.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{argument}: no such checkpoint file {path!r}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for truncated / foreign files
        raise ValueError(f"{argument}: cannot read {path!r} as a geal checkpoint ({type(error).__name__}: "
                         f"{str(error).splitlines()[0] if str(error) else ''})") from error
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{argument}: {path!r} is not a geal checkpoint (expected format {FORMAT!r})")
    return state


def load_model_state(model: torch.nn.Module, state: dict, path: str, argument: str = "checkpoint") -> None:
    """Load ``state['model']`` into ``model`` strictly, turning a key/shape mismatch into a clear error."""
    model = unwrap(model)
    own = model.state_dict()
    theirs = state["model"]
    missing = sorted(set(own) - set(theirs))
    unexpected = sorted(set(theirs) - set(own))
    mismatched = sorted(k for k in set(own) & set(theirs) if tuple(own[k].shape) != tuple(theirs[k].shape))
    if missing or unexpected or mismatched:
        def preview(keys):
            return ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")
        parts = []
        if missing:
            parts.append(f"{len(missing)} parameter(s) missing from the checkpoint ({preview(missing)})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected parameter(s) ({preview(unexpected)})")
        if mismatched:
            parts.append(f"{len(mismatched)} shape mismatch(es) ({preview(mismatched)})")
        raise ValueError(f"{argument}: {path!r} was written by a model of another configuration: "
                         + "; ".join(parts))
    model.load_state_dict(theirs, strict=True)


def check_same_model(state: dict, model_section: dict, path: str, argument: str = "checkpoint") -> None:
    """Raise a clear error when the checkpoint's model configuration differs from the run's.

    Args:
        state: a checkpoint dict.
        model_section: the run's model section (RunConfig.model).
        path: the checkpoint's path, for the message.
        argument: the option that gave it, for the message.
    """
    try:
        diff = model_config_difference(state, model_section)
    except (TypeError, ValueError, KeyError, AttributeError) as error:
        raise ValueError(f"{argument}: {path!r} holds a model configuration this run cannot read ({error})") from error
    if diff:
        raise ValueError(f"{argument}: {path!r} comes from another model configuration "
                         f"(differing model fields: {', '.join(diff)})")


def model_config_difference(state: dict, model_section: dict) -> list[str]:
    """Names of the model fields whose values differ between a checkpoint and a model section."""
    from geal.config import model_config_dict

    theirs = model_config_dict(state["config"].get("model", {}))
    mine = model_config_dict(model_section)
    return sorted(k for k in set(theirs) | set(mine) if theirs.get(k) != mine.get(k))


def load_for_inference(path: str | os.PathLike, device: str | torch.device = "cpu"):
    """Build the model a checkpoint was trained with and load its weights, in eval mode.

    Args:
        path: a checkpoint (best.pt / last.pt of `geal train`).
        device: where to put the model.

    Returns:
        (model, run_config): the geal.models.GEAL in eval mode, and the geal.config.RunConfig.

    Raises:
        FileNotFoundError: no such file.
        ValueError: unreadable file, not a geal checkpoint, or weights that do not fit the model its
            configuration builds (a checkpoint from another configuration or code version).
    """
    from geal.config import from_dict
    from geal.models import GEAL

    path = os.fspath(path)
    state = load_checkpoint(path, "--checkpoint")
    try:
        run_config = from_dict(state["config"], source=f"configuration stored in {path}")
    except ValueError as error:
        raise ValueError(f"--checkpoint: {path!r} holds a configuration this version of geal does not "
                         f"accept: {error}") from error
    model = GEAL(run_config.model_config())
    load_model_state(model, state, path, "--checkpoint")
    model.to(device)
    model.eval()
    return model, run_config
