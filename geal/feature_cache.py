"""On-disk cache of the frozen 2D backbone's features.

The 2D backbone is frozen in both training stages and its input (the depth renders of a cloud)
depends on the points only, so its multi-level features are a pure function of (backbone and
rendering configuration, points). The first epoch computes them and writes one file per cloud;
later epochs (and later runs, and stage 2 after stage 1) read them back and skip rendering and the
backbone.

Layout: ``<folder>/<model.cache_key()>-<dataset identity hash>/<sha1 of the points>.pt``. The
points' own hash names each entry, so a stale entry can never be served for other points; the model
key changes with anything that changes the features (backbone, weights, rendering), and the dataset
hash keeps the folders of different datasets apart so that they can be deleted separately. Entries
are written atomically (temp file + os.replace), so concurrent writers (DDP ranks) and kills are safe.

Features may be a tensor, or a list/tuple/dict of tensors, whose first dimension is the batch
(``[B, ...]``) or the batch times the views (``[B*12, ...]``): both split into B equal chunks.
"""
from __future__ import annotations

import hashlib
import os
from typing import Any, Callable

import torch

from geal.checkpoint import atomic_torch_save


def dataset_identity(root: str, split: str, setting: str) -> str:
    """A short hash naming a dataset split: its folder, split, setting and the names, sizes and
    modification times of its files (so regenerating the data gives a new folder)."""
    digest = hashlib.sha1()
    root = os.path.realpath(root)
    digest.update(f"{root}|{split}|{setting}".encode())
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        # the cache may live inside the data folder; never hash it
        dirs[:] = [d for d in dirs if not d.startswith(".") and d != "feature_cache"]
        for name in sorted(files):
            full = os.path.join(folder, name)
            try:
                info = os.stat(full)
            except OSError:
                continue
            digest.update(f"{os.path.relpath(full, root)}|{info.st_size}|{info.st_mtime_ns}".encode())
    return digest.hexdigest()[:16]


def points_key(points: torch.Tensor) -> str:
    """sha1 of one cloud's float32 coordinates and shape.

    Args:
        points: Tensor [N, 3].
    """
    array = points.detach().to("cpu", torch.float32).contiguous().numpy()
    digest = hashlib.sha1(str(tuple(array.shape)).encode())
    digest.update(array.tobytes())
    return digest.hexdigest()


def _split(features: Any, count: int) -> list:
    """Split nested features along dim 0 into ``count`` equal per-sample parts."""
    if isinstance(features, torch.Tensor):
        if features.shape[0] % count:
            raise ValueError(f"backbone features of shape {tuple(features.shape)} do not split into {count} samples")
        # clone: a chunk is a view, and torch.save of a view would write the whole batch's storage
        return [c.clone() for c in features.detach().to("cpu").chunk(count, dim=0)]
    if isinstance(features, (list, tuple)):
        parts = [_split(f, count) for f in features]
        return [type(features)(p[i] for p in parts) if isinstance(features, tuple) else [p[i] for p in parts]
                for i in range(count)]
    if isinstance(features, dict):
        parts = {k: _split(v, count) for k, v in features.items()}
        return [{k: parts[k][i] for k in features} for i in range(count)]
    raise TypeError(f"backbone features must be tensors or lists/tuples/dicts of tensors, got {type(features).__name__}")


def _join(samples: list, device) -> Any:
    """Concatenate per-sample parts (as produced by _split) along dim 0."""
    first = samples[0]
    if isinstance(first, torch.Tensor):
        return torch.cat(samples, dim=0).to(device)
    if isinstance(first, (list, tuple)):
        joined = [_join([s[i] for s in samples], device) for i in range(len(first))]
        return tuple(joined) if isinstance(first, tuple) else joined
    if isinstance(first, dict):
        return {k: _join([s[k] for s in samples], device) for k in first}
    raise TypeError(f"unexpected cached feature type {type(first).__name__}")


def _nbytes(features: Any) -> int:
    if isinstance(features, torch.Tensor):
        return features.element_size() * features.numel()
    if isinstance(features, (list, tuple)):
        return sum(_nbytes(f) for f in features)
    if isinstance(features, dict):
        return sum(_nbytes(f) for f in features.values())
    return 0


class FeatureCache:
    """Disk (plus bounded memory) cache of per-cloud backbone features.

    Args:
        folder: where cache folders live.
        model_key: ``model.cache_key()`` (backbone + rendering configuration).
        dataset_key: :func:`dataset_identity` of the data (or any name).
        memory_bytes: keep up to this many bytes of features in memory as well (0 = disk only).

    Attributes:
        hits: samples served from the cache (or from another sample of the same batch).
        misses: distinct entries computed.
    """

    def __init__(self, folder: str, model_key: str, dataset_key: str, memory_bytes: int = 1 << 30):
        if not model_key or not isinstance(model_key, str):
            raise ValueError(f"model_key: expected a non-empty string, got {model_key!r}")
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in f"{model_key}-{dataset_key}")
        self.folder = os.path.join(folder, safe)
        os.makedirs(self.folder, exist_ok=True)
        self.memory_bytes = int(memory_bytes)
        self._memory: dict[str, Any] = {}
        self._memory_used = 0
        self.hits = 0
        self.misses = 0

    def _path(self, key: str) -> str:
        return os.path.join(self.folder, f"{key}.pt")

    def _remember(self, key: str, features: Any) -> None:
        size = _nbytes(features)
        if self._memory_used + size <= self.memory_bytes:
            self._memory[key] = features
            self._memory_used += size

    def _lookup(self, key: str):
        if key in self._memory:
            return self._memory[key]
        path = self._path(key)
        if not os.path.exists(path):
            return None
        try:
            features = torch.load(path, map_location="cpu", weights_only=True)
        except Exception:  # a corrupt entry (disk full, foreign file): recompute it
            return None
        self._remember(key, features)
        return features

    def get(self, points: torch.Tensor, compute: Callable[..., Any], values: torch.Tensor | None = None) -> Any:
        """Features of a batch, from the cache where present, computed (and stored) otherwise.

        Args:
            points: Tensor [B, N, 3].
            compute: the backbone, ``compute(points[subset]) -> features`` (e.g. model.backbone_features),
                or ``compute(points[subset], values[subset])`` when ``values`` is given; called under
                torch.no_grad() for the missing clouds only.
            values: optional per-point values [B, N, ...] the result also depends on (e.g. the
                ground-truth mask of a rendered 2D target); they become part of each entry's key.

        Returns:
            The features of the whole batch, on ``points.device``, in the layout ``compute`` returns.
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected a Tensor [B, N, 3], got shape {tuple(points.shape)}")
        if values is not None and values.shape[:2] != points.shape[:2]:
            raise ValueError(f"values: expected shape [B, N, ...] = {tuple(points.shape[:2])}, got {tuple(values.shape)}")
        keys = [points_key(p) if values is None else points_key(p) + "-" + points_key(v.reshape(v.shape[0], -1))
                for p, v in zip(points, values if values is not None else points)]
        found = {k: self._lookup(k) for k in dict.fromkeys(keys)}
        # one computation per distinct missing entry (a batch may hold one cloud several times:
        # the same object asked about several affordances)
        missing = [k for k, f in found.items() if f is None]
        if missing:
            first = [keys.index(k) for k in missing]
            with torch.no_grad():
                computed = compute(points[first]) if values is None else compute(points[first], values[first])
            for key, part in zip(missing, _split(computed, len(missing))):
                found[key] = part
                atomic_torch_save(part, self._path(key))
                self._remember(key, part)
        self.hits += len(keys) - len(missing)
        self.misses += len(missing)
        return _join([found[k] for k in keys], points.device)
