"""geal-synth: build objects, label them, assign splits, write them in LASO or PIAD format.

Object ``i`` of a dataset with seed ``S`` is class ``SYNTH_CLASSES[i % C]``, instance
``j = i // C`` of that class, built from ``numpy.random.default_rng([S, i])``: the same seed gives
the same objects, and a larger dataset begins with the objects of a smaller one. Each object stands
upright (y up) and is turned about the vertical axis by a random angle.

Splits, by object instance: instance j goes to ``SPLIT_CYCLE[j % 10]`` (7 train : 1 val : 2 test;
the first instances of a class go to train, test, val so that even a tiny dataset has all three).
The unseen settings filter these (geal.data.splits): LASO-style held-out pairs, PIAD-style
held-out classes.
"""
import json
import multiprocessing
import os
import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from geal.data.constants import (LASO_UNSEEN_PAIRS, PIAD_AFFORDANCES, PIAD_UNSEEN_CLASSES,
                                 POINTS_PER_OBJECT, SPLITS)
from geal.atomic import atomic_write
from geal.data.laso import write_laso_split
from geal.data.piad import SETTING_FOLDERS, piad_file_path, write_index_file, write_piad_file
from geal.data.questions import QUESTION_CSV, template_questions, write_question_csv
from geal.data.splits import piad_keeps
from geal.data.synth.labels import AFFORDANCE_PARTS, SIGMA_FRACTION, SIGMA_OVERRIDES, soft_scores
from geal.data.synth.parts import sample_parts
from geal.data.synth.shapes import BUILDERS

SYNTH_CLASSES = tuple(BUILDERS)
SPLIT_CYCLE = ("train", "test", "val", "train", "train", "train", "test", "train", "train", "train")
FORMATS = ("laso", "piad")
MANIFEST = "geal_synth.json"


def synth_pairs() -> list:
    """All (object_class, affordance) pairs of geal-synth."""
    return [(cls, aff) for cls, table in AFFORDANCE_PARTS.items() for aff in table]


def object_split(index: int) -> str:
    """The seen split (train/val/test) of object ``index``."""
    return SPLIT_CYCLE[(index // len(SYNTH_CLASSES)) % len(SPLIT_CYCLE)]


def make_object(index: int, seed: int = 0, num_points: int = POINTS_PER_OBJECT) -> dict:
    """Build, sample and label object ``index`` of the dataset with ``seed``.

    Returns:
        dict with shape_id, object_class, split, points float32 [num_points, 3] (metres, y up),
        normals float32 [num_points, 3], masks {affordance: float32 [num_points]}, part_names list,
        point_part int [num_points].
    """
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    object_class = SYNTH_CLASSES[index % len(SYNTH_CLASSES)]
    instance = index // len(SYNTH_CLASSES)
    rng = np.random.default_rng([int(seed), int(index)])
    builder = BUILDERS[object_class](rng)
    points, normals, part_names, point_part = sample_parts(builder, num_points, rng)
    # Objects stand upright (as in PIAD and LASO) but face any direction: a fixed front would let a
    # model find a mug's handle by its x coordinate instead of its shape.
    turn = _rotation_about_y(rng.uniform(0.0, 2.0 * np.pi))
    points, normals = (points @ turn.T).astype(np.float32), (normals @ turn.T).astype(np.float32)
    masks = {affordance: soft_scores(points, normals, part_names, point_part, parts,
                                     SIGMA_OVERRIDES.get((object_class, affordance), SIGMA_FRACTION))
             for affordance, parts in AFFORDANCE_PARTS[object_class].items()}
    return {"shape_id": f"synth_{object_class}_{instance:05d}", "object_class": object_class,
            "split": object_split(index), "points": points, "normals": normals, "masks": masks,
            "part_names": part_names, "point_part": point_part}


def _rotation_about_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _piad_record(obj: dict) -> dict:
    scores = np.zeros((len(obj["points"]), len(PIAD_AFFORDANCES)), dtype=np.float32)
    for affordance, mask in obj["masks"].items():
        scores[:, PIAD_AFFORDANCES.index(affordance)] = mask
    return {"shape_id": obj["shape_id"], "object_class": obj["object_class"],
            "points": obj["points"], "scores": scores}


def piad_number(index: int) -> int:
    """1-based file number of object ``index`` among the objects of its class and split.

    Computed from the index alone (the split cycle is fixed), so workers can name files
    independently and a Seen/ file and its Unseen/ twin share the number.
    """
    instance = index // len(SYNTH_CLASSES)
    split = SPLIT_CYCLE[instance % len(SPLIT_CYCLE)]
    full_cycles, position = divmod(instance, len(SPLIT_CYCLE))
    return 1 + full_cycles * SPLIT_CYCLE.count(split) + SPLIT_CYCLE[:position].count(split)


def _write_piad_object(out_dir: Path, index: int, obj: dict) -> None:
    """Seen/ gets every object; Unseen/ the same files minus the held-out classes in train/val and
    only them in test. An Unseen/ file is exactly its Seen/ twin, so it is hard-linked (copied where
    links fail) instead of formatted twice."""
    split, object_class, number = obj["split"], obj["object_class"], piad_number(index)
    seen_path = piad_file_path(out_dir, split, object_class, number, "seen")
    record = _piad_record(obj)
    write_piad_file(seen_path, record["shape_id"], object_class, record["points"], record["scores"])
    if piad_keeps(object_class, split, "unseen"):
        _link_or_copy(seen_path, piad_file_path(out_dir, split, object_class, number, "unseen"))


def _link_or_copy(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.name}.link")
    if temporary.exists():
        temporary.unlink()
    try:
        os.link(source, temporary)
    except OSError:
        shutil.copyfile(source, temporary)
    os.replace(temporary, target)


def _build(job):
    """Worker: build object ``index``; in PIAD format also write its files and return only what the
    manifest needs (sending 2,048 x 20 floats back would cost more than the writing)."""
    index, seed, fmt, out_dir = job
    obj = make_object(index, seed)
    if fmt == "piad":
        _write_piad_object(Path(out_dir), index, obj)
        return {key: obj[key] for key in ("shape_id", "object_class", "split")} | {
            "index": index, "masks": dict.fromkeys(obj["masks"])}
    return {key: obj[key] for key in ("shape_id", "object_class", "split", "points", "masks")}


def _clear_previous(out_dir: Path) -> None:
    """Remove the outputs of an earlier geal-synth run (a smaller run must not leave extra files);
    refuse to write into a non-empty folder that geal-synth did not make."""
    entries = [entry for entry in out_dir.iterdir() if not entry.name.startswith(".")]
    if not entries:
        return
    if not (out_dir / MANIFEST).is_file():
        raise ValueError(f"--out {out_dir} is not empty and holds no {MANIFEST}: choose an empty or new "
                         "folder (geal-synth replaces only folders it wrote)")
    for entry in entries:
        if entry.name in ("Seen", "Unseen"):
            shutil.rmtree(entry)
        elif entry.name.startswith(("anno_", "objects_")) and entry.suffix == ".pkl":
            entry.unlink()
    (out_dir / MANIFEST).unlink()


def generate(out_dir, num_objects: int, seed: int = 0, fmt: str = "laso", progress: bool = True,
             workers=None) -> Path:
    """Write geal-synth to ``out_dir`` in LASO or PIAD format (readable by geal.data.open_dataset).

    Args:
        out_dir: destination folder: new, empty, or an earlier geal-synth folder (replaced).
        num_objects: number of objects (>= 1); split by instance into train/val/test.
        seed: everything is a function of (seed, object index).
        fmt: "laso" (anno_/objects_ pickles + Affordance-Question.csv) or "piad" (Seen/ and Unseen/
            folders of point files + the question CSV).
        progress: show tqdm bars.
        workers: processes building objects; None = one per CPU (at most 4) from 200 objects on,
            else 1. The output does not depend on it.

    Returns:
        ``out_dir`` as a Path.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {', '.join(FORMATS)}, got {fmt!r}")
    num_objects = int(num_objects)
    if num_objects < 1:
        raise ValueError(f"num_objects must be >= 1, got {num_objects}")
    if workers is None:
        workers = min(os.cpu_count() or 1, 4) if num_objects >= 200 else 1
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _clear_previous(out_dir)

    jobs = [(index, int(seed), fmt, str(out_dir)) for index in range(num_objects)]
    objects = {split: [] for split in SPLITS}
    description = "geal-synth objects" + (" (writing PIAD files)" if fmt == "piad" else "")
    with tqdm(total=num_objects, desc=description, unit="obj", disable=not progress) as bar:
        if workers == 1:
            results = map(_build, jobs)
            for obj in results:
                objects[obj["split"]].append(obj)
                bar.update(1)
        else:
            with multiprocessing.get_context("fork" if os.name == "posix" else "spawn").Pool(workers) as pool:
                for obj in pool.imap(_build, jobs, chunksize=8):  # ordered: same output as 1 worker
                    objects[obj["split"]].append(obj)
                    bar.update(1)

    counts = {split: {"objects": len(objs), "samples": sum(len(o["masks"]) for o in objs)}
              for split, objs in objects.items()}
    if fmt == "piad":
        for setting in ("seen", "unseen"):
            for split in SPLITS:
                paths = [piad_file_path(out_dir, split, o["object_class"], piad_number(o["index"]), setting)
                         for o in objects[split] if setting == "seen"
                         or piad_keeps(o["object_class"], split, "unseen")]
                write_index_file(out_dir / SETTING_FOLDERS[setting], split, paths)
    if fmt == "laso":
        for split in tqdm(SPLITS, desc="writing LASO pickles", disable=not progress):
            annotations = [{"shape_id": o["shape_id"], "object_class": o["object_class"],
                            "affordance": affordance, "mask": mask}
                           for o in objects[split] for affordance, mask in o["masks"].items()]
            write_laso_split(out_dir, split, annotations, {o["shape_id"]: o["points"] for o in objects[split]})
    write_question_csv(out_dir / QUESTION_CSV, {pair: template_questions(*pair) for pair in synth_pairs()})
    manifest = {"dataset": "geal-synth", "format": fmt, "seed": int(seed), "num_objects": int(num_objects),
                "points_per_object": POINTS_PER_OBJECT, "classes": list(SYNTH_CLASSES),
                "pairs": [list(pair) for pair in synth_pairs()], "splits": counts,
                "laso_unseen_pairs_present": sorted([list(p) for p in LASO_UNSEEN_PAIRS
                                                     if p in set(synth_pairs())]),
                "piad_unseen_classes_present": [c for c in PIAD_UNSEEN_CLASSES if c in SYNTH_CLASSES]}
    with atomic_write(out_dir / MANIFEST, "w", encoding="utf-8") as handle:
        json.dump(manifest, handle, indent=2)
    return out_dir
