"""The seven point-cloud corruptions of PIAD-C / LASO-C (SPEC §7), five severity levels each.

Every corruption takes a cloud normalised to the unit sphere (centroid at the origin, largest norm
1, the datasets' normalisation) with its per-point labels and returns the corrupted cloud with
labels that still line up point for point:

- ``scale``: each axis multiplied by U(1/S, S), then renormalised into the unit sphere
  (centroid subtracted, divided by the largest norm) — S = 1.6 … 2.0.
- ``jitter``: N(0, σ²) added to every coordinate — σ = 0.01 … 0.05. Not clipped (as PointCloud-C).
- ``rotate``: Euler angles (x, y, z), each ~ U(−θ, θ), applied as R = Rz · Ry · Rx —
  θ = π/30, π/15, π/10, π/7.5, π/6.
- ``drop_global``: shuffle, then drop the last round(N·ρ) points — ρ = 0.25 … 0.75.
- ``drop_local``: C ~ U{1..8} centres; cluster sizes are a random composition of K (each ≥ 1,
  summing to K); cluster by cluster a centre is drawn among the remaining points and its nearest
  points are dropped — K = 100 … 500 points dropped in total.
- ``add_global``: K points uniform in the unit ball appended with label 0 — K = 10 … 50.
- ``add_local``: C ~ U{1..8} centres drawn among the cloud's points, cluster sizes a random
  composition of K, each cluster's points ~ N(centre, σᵢ² I) with σᵢ ~ U(0.075, 0.125), label 0 —
  K = 100 … 500. Added points outside the unit sphere are pulled onto it by dividing by |p|
  (PointCloud-C divides by |p|², which flings far points towards the centre — a bug not repeated).

Orders: the kept points of ``drop_local`` keep their input order; ``drop_global`` returns its
shuffled order; added points are appended after the original points (in input order).

Randomness comes from ``numpy.random.default_rng((seed, kind index, level))``, so a call is
deterministic in (points, kind, level, seed) and different kinds or levels never share a stream.
``seed`` may be an int or a sequence of ints (the ``geal corrupt`` command passes
``(seed, crc32(shape_id))`` so every object gets its own stream, independent of file order).
"""
from __future__ import annotations

import math
from typing import Sequence, Union

import numpy as np

CORRUPTIONS = ("scale", "jitter", "rotate", "drop_global", "drop_local", "add_global", "add_local")
LEVELS = (1, 2, 3, 4, 5)

# Severity parameter per kind, index = level - 1 (SPEC §7).
SEVERITY = {
    "scale": (1.6, 1.7, 1.8, 1.9, 2.0),  # S: each axis x U(1/S, S)
    "jitter": (0.01, 0.02, 0.03, 0.04, 0.05),  # sigma of the added Gaussian noise
    "rotate": (math.pi / 30, math.pi / 15, math.pi / 10, math.pi / 7.5, math.pi / 6),  # theta
    "drop_global": (0.25, 0.375, 0.5, 0.625, 0.75),  # fraction of points dropped
    "drop_local": (100, 200, 300, 400, 500),  # points dropped in total
    "add_global": (10, 20, 30, 40, 50),  # points added
    "add_local": (100, 200, 300, 400, 500),  # points added
}

MAX_CLUSTERS = 8  # C ~ U{1..8} for the local corruptions
ADD_LOCAL_SIGMA = (0.075, 0.125)  # sigma_i ~ U(0.075, 0.125)
UNIT_SPHERE_TOLERANCE = 1e-3  # input clouds may exceed norm 1 by float rounding only

Seed = Union[int, Sequence[int]]


def severity(kind: str, level: int) -> float:
    """The severity parameter of ``kind`` at ``level`` (S, σ, θ, ρ or K of SPEC §7).

    Raises:
        ValueError: unknown kind or a level outside 1..5.
    """
    _check_kind_level(kind, level)
    return SEVERITY[kind][level - 1]


def corrupt(points, labels, kind: str, level: int, seed: Seed = 0):
    """Apply one corruption at one severity level.

    Args:
        points: float array or Tensor [N, 3], normalised to the unit sphere (largest norm ≤ 1).
        labels: array or Tensor [N] or [N, K] of per-point labels (soft scores), or None.
        kind: one of ``CORRUPTIONS``.
        level: severity 1..5.
        seed: int or sequence of non-negative ints seeding the random draws.

    Returns:
        (points [M, 3] float32, labels [M] / [M, K] in the input's dtype, or None) of the same type
        as the input (numpy in, numpy out; torch in, torch out on the input's device). M = N except
        for the drop_* (M < N) and add_* (M > N) kinds; added points have label 0.

    Raises:
        ValueError: unknown kind or level, a points array that is not [N, 3], empty, non-finite or
            not inside the unit sphere, labels whose first dimension is not N, or a cloud too small
            for the requested drop.
    """
    _check_kind_level(kind, level)
    as_torch = _is_tensor(points)
    device = points.device if as_torch else None
    label_dtype = None
    pts = _to_numpy(points, "points").astype(np.float64)
    _check_points(pts)
    lab = None
    if labels is not None:
        if as_torch and _is_tensor(labels):
            label_dtype = labels.dtype
        lab = _to_numpy(labels, "labels")
        if lab.ndim not in (1, 2) or lab.shape[0] != pts.shape[0]:
            raise ValueError(
                f"labels must have shape [N] or [N, K] with N = {pts.shape[0]} (the number of points), "
                f"got {tuple(lab.shape)}"
            )
    rng = np.random.default_rng(_seed_entropy(seed) + [CORRUPTIONS.index(kind), int(level)])
    param = SEVERITY[kind][level - 1]
    new_pts, new_lab = _APPLY[kind](pts, lab, param, rng)
    new_pts = new_pts.astype(np.float32)
    if not as_torch:
        return new_pts, new_lab
    import torch

    out_pts = torch.from_numpy(new_pts).to(device)
    out_lab = None
    if new_lab is not None:
        out_lab = torch.from_numpy(np.ascontiguousarray(new_lab))
        out_lab = out_lab.to(device=device, dtype=label_dtype if label_dtype is not None else out_lab.dtype)
    return out_pts, out_lab


def normalize_unit_sphere(points: np.ndarray) -> np.ndarray:
    """Subtract the centroid and divide by the largest norm (the datasets' normalisation).

    Args:
        points: float array [N, 3].

    Returns:
        float array [N, 3] with centroid 0 and largest norm 1 (a one-point cloud becomes the origin).
    """
    centred = points - points.mean(axis=0, keepdims=True)
    radius = np.linalg.norm(centred, axis=1).max()
    return centred / radius if radius > 0 else centred


# ---------------------------------------------------------------------------------------------
# The corruptions. Each takes (points float64 [N, 3], labels [N] / [N, K] or None, parameter, rng).


def _scale(points, labels, s, rng):
    factors = rng.uniform(1.0 / s, s, size=(1, 3))
    return normalize_unit_sphere(points * factors), labels


def _jitter(points, labels, sigma, rng):
    return points + rng.normal(0.0, sigma, size=points.shape), labels


def euler_rotation(angles: np.ndarray) -> np.ndarray:
    """Rotation matrix R = Rz(c) · Ry(b) · Rx(a) for Euler angles (a, b, c) in radians.

    Args:
        angles: float array [3] — rotations about x, y and z.

    Returns:
        float array [3, 3].
    """
    a, b, c = angles
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _rotate(points, labels, theta, rng):
    rotation = euler_rotation(rng.uniform(-theta, theta, size=3))
    # Row vectors: p' = R p  <=>  P' = P R^T.
    return points @ rotation.T, labels


def _drop_global(points, labels, rho, rng):
    n = points.shape[0]
    n_drop = int(round(n * rho))
    if n - n_drop < 1:
        raise ValueError(f"drop_global at rate {rho} would leave no point of a {n}-point cloud")
    order = rng.permutation(n)[: n - n_drop]
    return points[order], None if labels is None else labels[order]


def _composition(total: int, parts: int, rng) -> np.ndarray:
    """A random composition of ``total`` into ``parts`` positive integers (sizes summing to total)."""
    parts = min(parts, total)
    cuts = np.sort(rng.choice(np.arange(1, total), size=parts - 1, replace=False)) if parts > 1 else []
    edges = np.concatenate([[0], cuts, [total]]).astype(np.int64)
    return np.diff(edges)


def _drop_local(points, labels, k, rng):
    n = points.shape[0]
    if n <= k:
        raise ValueError(f"drop_local drops {k} points but the cloud has only {n}: it needs more than {k}")
    clusters = int(rng.integers(1, MAX_CLUSTERS + 1))
    keep = np.arange(n)  # indices of the points still present, in input order
    for size in _composition(k, clusters, rng):
        centre = points[keep[rng.integers(len(keep))]]
        dist = np.linalg.norm(points[keep] - centre, axis=1)
        nearest = np.argpartition(dist, size - 1)[:size]  # the centre's `size` nearest points
        mask = np.ones(len(keep), dtype=bool)
        mask[nearest] = False
        keep = keep[mask]
    return points[keep], None if labels is None else labels[keep]


def _append_zero_labels(labels, count: int):
    if labels is None:
        return None
    zeros = np.zeros((count,) + labels.shape[1:], dtype=labels.dtype)
    return np.concatenate([labels, zeros], axis=0)


def _uniform_ball(count: int, rng) -> np.ndarray:
    """``count`` points uniform in the unit ball: a uniform direction times radius u^(1/3)."""
    direction = rng.normal(size=(count, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    radius = rng.uniform(0.0, 1.0, size=(count, 1)) ** (1.0 / 3.0)
    return direction * radius


def _add_global(points, labels, k, rng):
    added = _uniform_ball(k, rng)
    return np.concatenate([points, added], axis=0), _append_zero_labels(labels, k)


def _add_local(points, labels, k, rng):
    clusters = int(rng.integers(1, MAX_CLUSTERS + 1))
    sizes = _composition(k, clusters, rng)
    centres = points[rng.integers(points.shape[0], size=len(sizes))]
    sigmas = rng.uniform(*ADD_LOCAL_SIGMA, size=len(sizes))
    added = np.concatenate(
        [rng.normal(centre, sigma, size=(size, 3)) for centre, sigma, size in zip(centres, sigmas, sizes)]
    )
    # Pull points outside the unit sphere onto it: divide by |p| (not |p|^2, PointCloud-C's bug).
    norm = np.linalg.norm(added, axis=1, keepdims=True)
    added = added / np.maximum(norm, 1.0)
    return np.concatenate([points, added], axis=0), _append_zero_labels(labels, k)


_APPLY = {
    "scale": _scale,
    "jitter": _jitter,
    "rotate": _rotate,
    "drop_global": _drop_global,
    "drop_local": _drop_local,
    "add_global": _add_global,
    "add_local": _add_local,
}


# ---------------------------------------------------------------------------------------------
# Checks and conversions.


def _check_kind_level(kind, level):
    if kind not in CORRUPTIONS:
        raise ValueError(f"unknown corruption kind {kind!r}: expected one of {', '.join(CORRUPTIONS)}")
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or level not in LEVELS:
        raise ValueError(f"corruption level must be an int in 1..5, got {level!r}")


def _check_points(points: np.ndarray):
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape [N, 3], got {tuple(points.shape)}")
    if points.shape[0] == 0:
        raise ValueError("points is an empty cloud (N = 0): nothing to corrupt")
    if not np.isfinite(points).all():
        bad = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        raise ValueError(f"points contains NaN or Inf coordinates (first at point {bad})")
    radius = float(np.linalg.norm(points, axis=1).max())
    if radius > 1.0 + UNIT_SPHERE_TOLERANCE:
        raise ValueError(
            f"points must be normalised to the unit sphere (largest norm <= 1), got largest norm {radius:.4g}; "
            "normalise with geal.corrupt.normalize_unit_sphere first"
        )


def _is_tensor(x) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "detach")


def _to_numpy(x, name: str) -> np.ndarray:
    if _is_tensor(x):
        return x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except Exception as error:  # e.g. ragged lists
        raise ValueError(f"{name} must be an array of numbers: {error}") from error


def _seed_entropy(seed) -> list:
    values = [seed] if isinstance(seed, (int, np.integer)) else list(seed)
    for value in values:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"seed must be a non-negative int or a sequence of them, got {seed!r}")
    return [int(v) for v in values]


# ---------------------------------------------------------------------------------------------
# Corrupted suites on disk (PIAD-C, LASO-C, geal-synth-C), written by `geal corrupt`.

MANIFEST = "manifest.json"
SUBSET_INFO = "corruption.json"  # per sub-folder record; its presence marks the sub-folder complete


def subset_name(kind: str, level: int) -> str:
    """Sub-folder of one corrupted set inside a suite: ``{kind}_{level}``."""
    _check_kind_level(kind, level)
    return f"{kind}_{level}"


def object_seed(seed: int, key: str) -> tuple:
    """The per-object seed of a suite: (seed, crc32(key)) — independent of the order of objects."""
    import zlib

    return (int(seed), zlib.crc32(str(key).encode("utf-8")))


def write_suite(data, out, split: str = "test", setting: str = "seen", seed: int = 0,
                kinds=CORRUPTIONS, levels=LEVELS, source: str = None, progress: bool = True) -> dict:
    """Write every (kind, level) corruption of one split of a LASO or PIAD folder.

    Each set goes to ``out/{kind}_{level}/`` in the input's format (openable by
    ``geal.data.open_dataset(subdir, split)``); clouds are normalised to the unit sphere first, as
    the datasets normalise them, and every object gets its own random stream ``object_seed(seed,
    shape)``, so all its affordance masks are corrupted with the same points. A set is written into
    a hidden temporary folder and renamed when complete, with a ``corruption.json`` record; a rerun
    skips sets already complete with the same seed and source (interrupted runs resume).
    ``out/manifest.json`` lists the counts per kind and level.

    Args:
        data: the source dataset folder (LASO pickles or PIAD point files).
        out: destination folder of the suite.
        split: which split to corrupt (the benchmarks use test).
        setting: seen or unseen: only the samples ``open_dataset(data, split, setting)`` yields.
        seed: base seed.
        kinds, levels: subsets of CORRUPTIONS and 1..5 to write.
        source: how to describe the source in the manifest (default: the folder path).
        progress: show tqdm progress bars.

    Returns:
        The manifest dict.
    """
    import json
    import shutil
    from pathlib import Path

    from tqdm import tqdm

    from geal.data import constants, datasets
    from geal.atomic import atomic_write

    data, out = Path(data), Path(out)
    constants.check_split(split)
    constants.check_setting(setting)
    for kind in kinds:
        for level in levels:
            _check_kind_level(kind, level)
    fmt = datasets.detect_format(data)
    objects = read_source(data, fmt, split, setting)
    if not objects:
        raise ValueError(f"no samples in {fmt} folder {data} split={split} setting={setting}")
    source = str(source if source is not None else data.resolve())
    out.mkdir(parents=True, exist_ok=True)
    question_csv = data / "Affordance-Question.csv"

    records = {}
    jobs = [(kind, level) for kind in kinds for level in levels]
    bar = tqdm(jobs, desc="corrupting", unit="set", disable=not progress)
    for kind, level in bar:
        name = subset_name(kind, level)
        bar.set_postfix_str(name)
        final = out / name
        info_path = final / SUBSET_INFO
        if info_path.is_file():
            try:
                info = json.loads(info_path.read_text())
            except ValueError:
                info = {}
            if info.get("seed") == seed and info.get("source") == source and info.get("setting") == setting \
                    and info.get("split") == split and info.get("format") == fmt:
                records[name] = info
                continue
        staging = out / f".{name}.tmp"
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir(parents=True)
        corrupted = []
        for obj in objects:
            points, labels = corrupt(obj["points"], obj["labels"], kind, level, seed=object_seed(seed, obj["key"]))
            item = dict(obj, points=points, labels=labels)
            if fmt == "piad":  # open_dataset yields the affordance columns that are not all zero
                item["num_samples"] = int((labels.max(axis=0) > 0).sum())
            corrupted.append(item)
        _write_subset(staging, fmt, split, setting, corrupted)
        if question_csv.is_file():
            shutil.copyfile(question_csv, staging / question_csv.name)
        counts = [len(o["points"]) for o in corrupted]
        info = {
            "kind": kind, "level": level, "severity": SEVERITY[kind][level - 1], "seed": seed,
            "source": source, "format": fmt, "split": split, "setting": setting,
            "objects": len(corrupted), "samples": sum(o["num_samples"] for o in corrupted),
            "points_min": int(min(counts)), "points_max": int(max(counts)),
            "points_mean": float(np.mean(counts)),
        }
        with atomic_write(staging / SUBSET_INFO, "w") as handle:
            json.dump(info, handle, indent=2)
        if final.exists():
            shutil.rmtree(final)
        staging.rename(final)
        records[name] = info

    manifest = {
        "source": source, "format": fmt, "split": split, "setting": setting, "seed": seed,
        "kinds": list(kinds), "levels": list(levels),
        "clean": {"objects": len(objects), "samples": sum(o["num_samples"] for o in objects)},
        "sets": {name: {k: records[name][k] for k in ("kind", "level", "severity", "objects", "samples",
                                                       "points_min", "points_max", "points_mean")}
                 for name in sorted(records, key=lambda n: (CORRUPTIONS.index(records[n]["kind"]), records[n]["level"]))},
    }
    with atomic_write(out / MANIFEST, "w") as handle:
        json.dump(manifest, handle, indent=2)
    return manifest


def read_source(data, fmt: str, split: str, setting: str) -> list:
    """The objects of one split as ``write_suite`` corrupts them.

    Args:
        data: LASO or PIAD folder. fmt: "laso" or "piad". split, setting: as in open_dataset.

    Returns:
        list of dicts with key (shape id / file path), points float32 [N, 3] (unit sphere),
        labels float32 [N, K] (LASO: one column per annotated affordance; PIAD: the 17 scores),
        num_samples, and what the writer needs to write the object back.
    """
    from pathlib import Path

    from geal.data import laso, piad
    from geal.data.fileio import normalize_to_unit_sphere
    from geal.data.splits import laso_keeps, piad_keeps

    objects = []
    if fmt == "laso":
        annotations, clouds = laso.read_laso_split(data, split)
        by_shape = {}
        for entry in annotations:
            if laso_keeps(entry["object_class"], entry["affordance"], split, setting):
                by_shape.setdefault(entry["shape_id"], []).append(entry)
        for shape_id, entries in by_shape.items():
            objects.append({
                "key": shape_id, "points": normalize_to_unit_sphere(clouds[shape_id]),
                "labels": np.stack([e["mask"] for e in entries], axis=1),  # [N, K]: one column per pair
                "entries": [{k: e[k] for k in ("shape_id", "object_class", "affordance")} for e in entries],
                "num_samples": len(entries),
            })
    else:
        for path in piad.list_piad_files(data, split, setting):
            record = piad.read_piad_file(path)
            if not piad_keeps(record["object_class"], split, setting):
                continue
            relative = path.relative_to(data)
            if len(relative.parts) > 1 and relative.parts[0].lower() in ("seen", "unseen"):
                # Write flat (no Seen/Unseen level): such a folder serves both settings when opened.
                relative = Path(*relative.parts[1:])
            objects.append({
                "key": relative.as_posix(), "points": normalize_to_unit_sphere(record["points"]),
                "labels": record["scores"], "relative": relative, "shape_id": record["shape_id"],
                "object_class": record["object_class"],
                "num_samples": int((record["scores"].max(axis=0) > 0).sum()),  # pairs open_dataset yields
            })
    return objects


def _write_subset(folder, fmt: str, split: str, setting: str, objects: list) -> None:
    from geal.data import laso, piad

    if fmt == "laso":
        annotations, clouds = [], {}
        for obj in objects:
            clouds[obj["key"]] = obj["points"]
            for column, entry in enumerate(obj["entries"]):
                annotations.append(dict(entry, mask=np.ascontiguousarray(obj["labels"][:, column])))
        laso.write_laso_split(folder, split, annotations, clouds)
    else:
        for obj in objects:
            # Keep the source's layout and file names so a corrupted file maps back to its origin.
            piad.write_piad_file(folder / obj["relative"], obj["shape_id"], obj["object_class"],
                                 obj["points"], obj["labels"])
