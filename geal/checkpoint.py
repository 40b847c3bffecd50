"""Training checkpoints: written atomically, read back with clear errors.

A checkpoint is one ``torch.save`` file holding the model's state dict, the optimizer's and the
LR scheduler's, the RNG states of python, numpy and torch, the position in training (stage, epoch,
step within the epoch), the best validation metric so far, and the run configuration. Everything in
it is a tensor or a plain container, so it loads with ``torch.load(weights_only=True)``: reading a
checkpoint never runs code from the file.

Frozen pretrained weights that the model's constructor loads itself from an installed wheel or a
local folder (the 2D image backbone, and the transformer text encoder when it is not fine-tuned) are
not stored: the checkpoint records, per such module, where it comes from and the sha256 of its
tensors ("external"), and loading checks that the freshly built model holds exactly those tensors.
They are left out only while they are bit-identical to what the constructor loaded (a frozen module
that changed anyway is stored in full), so a checkpoint always restores the exact model. ``best.pt``
is written without optimizer and scheduler state (nothing resumes from it).
"""
from __future__ import annotations

import hashlib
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


def state_digest(state: dict) -> str:
    """sha256 over a state dict's keys, dtypes, shapes and bytes, in key order."""
    digest = hashlib.sha256()
    for key in sorted(state):
        tensor = state[key].detach().cpu().contiguous()
        digest.update(f"{key}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def _sub_state(state: dict, prefix: str) -> dict:
    return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}


def external_modules(model: torch.nn.Module) -> dict:
    """The frozen pretrained modules of a geal.models.GEAL that its constructor loads from a wheel
    or a local folder: prefix in the state dict -> (module, a description of the source).

    The 2D backbone is always frozen; the text transformer only when ``text_finetune`` is false.
    Any other model has none."""
    model = unwrap(model)
    found = {}
    backbone = getattr(model, "backbone", None)
    if isinstance(backbone, torch.nn.Module) and hasattr(backbone, "identity") \
            and not any(p.requires_grad for p in backbone.parameters()):
        found["backbone."] = (backbone, f"backbone {backbone.identity}")
    text = getattr(model, "text_encoder", None)
    transformer = getattr(text, "transformer", None)
    if isinstance(transformer, torch.nn.Module) and getattr(text, "finetune", True) is False \
            and not any(p.requires_grad for p in transformer.parameters()):
        name = getattr(getattr(model, "config", None), "text_encoder", "?")
        found["text_encoder.transformer."] = (transformer, f"text encoder {name!r} (frozen)")
    return found


def remember_pristine_weights(model: torch.nn.Module) -> dict:
    """Record the digest of each external module's weights as the constructor loaded them; call it
    right after building the model (geal.train does). :func:`save_checkpoint` leaves a module out
    only while its weights still have this digest (without a record, the first save's digest is
    taken, which is right for a model whose frozen modules were never trained).

    Returns:
        prefix -> digest.
    """
    digests = {}
    for prefix, (module, _) in external_modules(model).items():
        if getattr(module, "_geal_pristine_digest", None) is None:
            module._geal_pristine_digest = state_digest(module.state_dict())
        digests[prefix] = module._geal_pristine_digest
    return digests


def split_external(model: torch.nn.Module) -> tuple[dict, dict]:
    """The model's state dict without its unchanged external modules, and their records.

    Returns:
        (stored, external): stored is the state dict to save; external maps each left-out prefix to
        {"source": str, "sha256": digest, "tensors": count}.
    """
    model = unwrap(model)
    state = model.state_dict()
    pristine = remember_pristine_weights(model)
    external = {}
    for prefix, (module, source) in external_modules(model).items():
        sub = _sub_state(state, prefix)
        digest = state_digest(sub)
        if digest != pristine[prefix]:
            continue  # changed since it was loaded: store it in full
        external[prefix] = {"source": source, "sha256": digest, "tensors": len(sub)}
        for key in sub:
            del state[prefix + key]
    return state, external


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
    stored, external = split_external(model)
    state = {
        "format": FORMAT,
        "stage": int(stage),
        "epoch": int(epoch),
        "step": int(step),
        "model": stored,
        "external": external,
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
    """Load ``state['model']`` into ``model`` strictly, turning a key/shape mismatch into a clear error.

    Modules the checkpoint records as external are not in ``state['model']``: the freshly built
    ``model`` must already hold them (its constructor loads them from the wheel or folder), and their
    sha256 must be the one recorded, else the installed weights differ from those trained with.
    Every other parameter and buffer must be in the checkpoint, and nothing else may be."""
    model = unwrap(model)
    own = model.state_dict()
    theirs = state["model"]
    external = state.get("external") or {}
    if not isinstance(external, dict):
        raise ValueError(f"{argument}: {path!r} has a malformed 'external' record")
    for prefix, record in sorted(external.items()):
        sub = _sub_state(own, prefix)
        if not sub:
            raise ValueError(f"{argument}: {path!r} was written by a model with a frozen module {prefix!r} "
                             f"({record.get('source')}) that this model does not have")
        stored_too = sorted(prefix + k for k in sub if prefix + k in theirs)
        if stored_too:
            raise ValueError(f"{argument}: {path!r} both stores and refers to {prefix!r} "
                             f"(e.g. {stored_too[0]}); the file is inconsistent")
        digest = state_digest(sub)
        if digest != record.get("sha256") or len(sub) != record.get("tensors"):
            raise ValueError(f"{argument}: {path!r} was trained with other weights for {prefix.rstrip('.')!r} "
                             f"({record.get('source')}: sha256 {str(record.get('sha256'))[:12]}..., "
                             f"{record.get('tensors')} tensors) than the installed ones (sha256 {digest[:12]}..., "
                             f"{len(sub)} tensors); install the wheel or folder it was trained with")
    covered = {k for k in own if any(k.startswith(prefix) for prefix in external)}
    missing = sorted(set(own) - set(theirs) - covered)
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
    full = dict(theirs)
    for key in covered:
        full[key] = own[key]  # verified above: the constructor's weights are the recorded ones
    model.load_state_dict(full, strict=True)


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
