"""PIAD's real point-file format (Yang et al., ICCV 2023), read and written, and its folder layout.

A PIAD point file is text, one line per point (2,048 in the release)::

    shape_id class x y z s_grasp s_contain ... s_stab        (5 + 17 columns, whitespace separated)

with the 17 soft scores in :data:`PIAD_AFFORDANCES` order; coordinates are not normalised. File
names look like ``Point_Test_Bag_1.txt``.

Folder layout (mirrors the release's ``Data/`` folder; the reader only relies on file names)::

    ROOT/
      Seen/
        Point_Train.txt  Point_Val.txt  Point_Test.txt     list files, one point file per line
        Point/Train/<Class>/Point_Train_<Class>_<k>.txt
        Point/Val/<Class>/Point_Val_<Class>_<k>.txt        (geal addition, see below)
        Point/Test/<Class>/Point_Test_<Class>_<k>.txt
      Unseen/
        Point/Train/...   classes Bed, Dishwasher, Microwave, Scissors, Vase, Laptop absent
        Point/Val/...     same classes as Unseen/Train
        Point/Test/...    only those six classes

The reader finds ``Point_<Split>_*.txt`` anywhere below ``ROOT/Seen`` (or ``ROOT/Unseen``; a ROOT
without those folders is used for both settings; a ROOT with Seen/ only derives the unseen setting
from it by the class filter, with a warning). The release has no validation split: when no
``Point_Val_*`` file exists, geal takes every tenth training object (sorted by file name) as the
validation split and trains on the rest, so model selection never touches the test split.
"""
import warnings
from pathlib import Path

import numpy as np

from geal.data.constants import (PIAD_AFFORDANCES, PIAD_CLASS_NAMES, canonical_class, check_setting,
                                 check_split)
from geal.atomic import atomic_write
from geal.data.fileio import check_cloud, check_scores

NUM_COLUMNS = 5 + len(PIAD_AFFORDANCES)
SPLIT_WORDS = {"train": "Train", "val": "Val", "test": "Test"}
SETTING_FOLDERS = {"seen": "Seen", "unseen": "Unseen"}
VAL_EVERY = 10  # carve val from train as every 10th object when a PIAD folder has no Point_Val files


def read_piad_file(path) -> dict:
    """Read one PIAD point file.

    Args:
        path: a ``Point_<Split>_<Class>_<k>.txt`` file.

    Returns:
        dict with shape_id (str), object_class (canonical, e.g. "bag"), points float32 [N, 3]
        (as stored, not normalised), scores float32 [N, 17], affordances (the 17 names, column order).

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: wrong column count, non-numeric or NaN values, scores outside [0, 1], an unknown
            class, lines disagreeing on shape id or class, or fewer than 2 points; the message names
            the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PIAD point file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text (UTF-8) point file") from None
    parsed = _parse_fast(text)
    if parsed is None:  # something is wrong: the slow path finds the line and says what
        parsed = _parse_checked(path, text)
    shape_id, class_name, values, numbers = parsed
    try:
        object_class = canonical_class(class_name)
    except ValueError as error:
        raise ValueError(f"{path}:{numbers(0)}: {error}") from None
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        raise ValueError(f"{path}:{numbers(int(np.flatnonzero(~finite)[0]))}: NaN or inf value")
    scores = values[:, 3:]
    outside = ((scores < 0.0) | (scores > 1.0)).any(axis=1)
    if outside.any():
        raise ValueError(f"{path}:{numbers(int(np.flatnonzero(outside)[0]))}: affordance score outside [0, 1]")
    return {"shape_id": shape_id, "object_class": object_class,
            "points": np.ascontiguousarray(values[:, :3]), "scores": np.ascontiguousarray(scores),
            "affordances": PIAD_AFFORDANCES}


def _line_numbers(text: str):
    """row index -> 1-based line number in the file, skipping blank lines (computed on demand)."""
    def number(row: int) -> int:
        return [n for n, line in enumerate(text.splitlines(), start=1) if line.strip()][row]
    return number


def _parse_fast(text: str):
    """Parse a well-formed file with numpy's C parser; None when anything looks wrong.

    Every line has exactly 22 columns iff the token total is 22 x lines and loadtxt finds column 22
    on every line; shape id and class are then every 22nd token.
    """
    tokens = text.split()
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) < 2 or len(tokens) != NUM_COLUMNS * len(lines):
        return None
    heads = set(zip(tokens[0::NUM_COLUMNS], tokens[1::NUM_COLUMNS]))
    if len(heads) != 1:
        return None
    try:
        values = np.loadtxt(lines, usecols=range(2, NUM_COLUMNS), dtype=np.float32, comments=None, ndmin=2)
    except ValueError:
        return None
    shape_id, class_name = heads.pop()
    return shape_id, class_name, values, _line_numbers(text)


def _parse_checked(path: Path, text: str):
    """Line-by-line parse that names the first offending line (slow; only for broken files)."""
    numbered = [(number, line.split()) for number, line in enumerate(text.splitlines(), start=1)
                if line.strip()]
    if len(numbered) < 2:
        raise ValueError(f"{path}: a point file needs at least 2 points, got {len(numbered)}")
    for number, cells in numbered:
        if len(cells) != NUM_COLUMNS:
            raise ValueError(f"{path}:{number}: expected {NUM_COLUMNS} columns "
                             f"(shape_id class x y z + 17 scores), got {len(cells)}")
    first_number, first = numbered[0]
    shape_id, class_name = first[0], first[1]
    for number, cells in numbered:
        if cells[0] != shape_id or cells[1] != class_name:
            raise ValueError(f"{path}:{number}: shape id/class {cells[0]} {cells[1]} differ from "
                             f"line {first_number}'s {shape_id} {class_name}")
    rows = []
    for number, cells in numbered:
        try:
            rows.append([float(cell) for cell in cells[2:]])
        except ValueError:
            raise ValueError(f"{path}:{number}: non-numeric value in {' '.join(cells[2:])!r}") from None
    return shape_id, class_name, np.array(rows, dtype=np.float32), lambda row: numbered[row][0]


def write_piad_file(path, shape_id: str, object_class: str, points, scores) -> Path:
    """Write one PIAD point file atomically (any point count N >= 2).

    Args:
        path: destination file.
        shape_id: written in the first column; must not contain whitespace.
        object_class: any spelling of one of the 23 classes; written as PIAD spells it ("TrashCan").
        points: float [N, 3].
        scores: float [N, 17] in [0, 1], columns in :data:`PIAD_AFFORDANCES` order.
    """
    path = Path(path)
    shape_id = str(shape_id)
    if not shape_id or any(ch.isspace() for ch in shape_id):
        raise ValueError(f"shape_id must be a non-empty string without whitespace, got {shape_id!r}")
    class_name = PIAD_CLASS_NAMES[canonical_class(object_class)]
    points = check_cloud(points, f"points for {path.name}")
    scores = check_scores(scores, len(points), f"scores for {path.name}", width=len(PIAD_AFFORDANCES))
    text = _format_rows(f"{shape_id} {class_name}", points, scores)
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path


def _format_rows(prefix: str, points: np.ndarray, scores: np.ndarray) -> str:
    """The file's text: coordinates with 6 decimals, scores with 5.

    An object carries few of the 17 affordances: the all-zero columns are written as a constant
    in a per-file row template, so only the coordinates and the used columns are formatted per row
    (twice as fast as formatting all 20 numbers, for the same text).
    """
    used = set(np.flatnonzero(scores.any(axis=0)).tolist())
    template = " ".join([prefix, "%.6f %.6f %.6f"] +
                        ["%.5f" if column in used else "0.00000" for column in range(scores.shape[1])])
    data = np.concatenate([points.astype(np.float64), scores[:, sorted(used)].astype(np.float64)], axis=1)
    return "\n".join([template % tuple(row) for row in data.tolist()]) + "\n"


def piad_file_path(root, split: str, object_class: str, index: int, setting: str = "seen") -> Path:
    """Where the layout puts object ``index`` of a class: ROOT/Seen/Point/Test/Bag/Point_Test_Bag_1.txt."""
    word = SPLIT_WORDS[check_split(split)]
    class_name = PIAD_CLASS_NAMES[canonical_class(object_class)]
    return (Path(root) / SETTING_FOLDERS[check_setting(setting)] / "Point" / word / class_name
            / f"Point_{word}_{class_name}_{index}.txt")


def write_piad_split(root, split: str, records, setting: str = "seen") -> list:
    """Write many objects of one split in the PIAD layout (clouds may have any point count).

    Args:
        root: dataset folder.
        split: train, val or test.
        records: iterable of dicts with shape_id, object_class, points [N, 3], scores [N, 17].
        setting: seen or unseen (which top folder).

    Returns:
        The written paths; objects are numbered 1, 2, ... per class in the order given.
    """
    counters, paths = {}, []
    for record in records:
        object_class = canonical_class(record["object_class"])
        counters[object_class] = counters.get(object_class, 0) + 1
        path = piad_file_path(root, split, object_class, counters[object_class], setting)
        paths.append(write_piad_file(path, record["shape_id"], object_class, record["points"],
                                     record["scores"]))
    return paths


def _setting_folder(root: Path, setting: str) -> Path:
    wanted = SETTING_FOLDERS[check_setting(setting)].lower()
    folders = {child.name.lower(): child for child in root.iterdir() if child.is_dir()} if root.is_dir() else {}
    if wanted in folders:
        return folders[wanted]
    if wanted == "unseen" and "seen" in folders:
        # The class filter of geal.data.splits turns Seen/ into an unseen-class split (its own
        # partition, not the release's Unseen/ one): usable, but say so.
        warnings.warn(f"{root} has no Unseen/ folder: deriving PIAD-Unseen from Seen/ by holding out "
                      "the unseen classes", stacklevel=3)
        return folders["seen"]
    if "seen" in folders or "unseen" in folders:
        raise FileNotFoundError(f"PIAD folder {root} has no {SETTING_FOLDERS[setting]}/ sub-folder")
    return root  # a flat folder (e.g. one corrupted split) serves both settings


def index_file(folder: Path, split: str) -> Path:
    """The release's list file of a split: ``<Setting>/Point_Train.txt``, one point file per line."""
    return Path(folder) / f"Point_{SPLIT_WORDS[split]}.txt"


def _split_files(folder: Path, split: str) -> list:
    """A split's point files: from its list file when there is one, else every matching file name."""
    found = sorted(folder.rglob(f"Point_{SPLIT_WORDS[split]}_*.txt"), key=lambda p: (p.name, str(p)))
    index = index_file(folder, split)
    if not index.is_file():
        return found
    # The release's list files hold paths relative to wherever its authors ran (Data/Seen/Point/...):
    # match them by file name, which is unique (split, class and number are in it).
    list_names = {index_file(folder, other).name for other in SPLIT_WORDS}
    by_name = {path.name: path for path in folder.rglob("*.txt") if path.name not in list_names}
    files = []
    for number, line in enumerate(index.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        name = Path(line.strip().replace("\\", "/")).name
        if name not in by_name:
            raise FileNotFoundError(f"{index}:{number}: point file {name} not found below {folder}")
        files.append(by_name[name])
    return files


def write_index_file(folder, split: str, paths) -> Path:
    """Write a split's list file (paths relative to ``folder``), as the release ships them."""
    folder = Path(folder)
    lines = [Path(path).relative_to(folder).as_posix() for path in paths]
    with atomic_write(index_file(folder, split), "w", encoding="utf-8") as handle:
        handle.write("".join(f"{line}\n" for line in lines))
    return index_file(folder, split)


def is_piad_folder(root) -> bool:
    """True when any ``Point_<Split>_*.txt`` file lies below ``root``."""
    root = Path(root)
    return root.is_dir() and next(iter(root.rglob("Point_*_*.txt")), None) is not None


def list_piad_files(root, split: str, setting: str = "seen") -> list:
    """The point files of one split and setting: those its list file names (``Point_Train.txt``),
    or where there is none every ``Point_<Split>_*.txt`` below the setting's folder, sorted by name.

    When the folder has no ``Point_Val_*`` files, val is every tenth training file and train the
    rest (see the module docstring).

    Raises:
        FileNotFoundError: the folder or split holds no file.
    """
    root = Path(root)
    check_split(split)
    if not root.is_dir():
        raise FileNotFoundError(f"PIAD folder not found: {root}")
    folder = _setting_folder(root, setting)
    files = _split_files(folder, split)
    if split in ("train", "val") and not _split_files(folder, "val"):
        training = _split_files(folder, "train")
        if split == "val":
            files = training[::VAL_EVERY]
        else:
            files = [path for position, path in enumerate(training) if position % VAL_EVERY]
    if not files:
        raise FileNotFoundError(f"no Point_{SPLIT_WORDS[split]}_*.txt files below {folder}")
    return files
