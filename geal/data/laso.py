"""LASO's real file format (Li et al., CVPR 2024), read and written.

A LASO folder holds, per split in train/val/test:

    anno_{split}.pkl     list of {"shape_id": str, "class": str, "affordance": str,
                                  "mask": float32 [N]}        one entry per object-affordance pair
    objects_{split}.pkl  dict shape_id -> float32 [N, 3]       the clouds (N = 2048 in the release)

plus one ``Affordance-Question.csv`` (see :mod:`geal.data.questions`). Corrupted copies written by
``geal corrupt`` use the same files for one split, with any N per object. The writers spell names
as the release does (classes lowercase, "wrap_grasp"), so LASO's own loader reads geal's files.
"""
import collections
import pickle
from pathlib import Path

import numpy as np

from geal.data.constants import canonical_affordance, canonical_class, check_split, laso_affordance_spelling
from geal.atomic import atomic_write
from geal.data.fileio import as_float32_array, check_cloud, check_scores


def annotation_path(root, split: str) -> Path:
    return Path(root) / f"anno_{check_split(split)}.pkl"


def objects_path(root, split: str) -> Path:
    return Path(root) / f"objects_{check_split(split)}.pkl"


def is_laso_folder(root) -> bool:
    """True when ``root`` holds at least one LASO split (an ``anno_*.pkl`` file)."""
    return any(annotation_path(root, split).is_file() for split in ("train", "val", "test"))


def _numpy_globals() -> dict:
    """The (module, name) pairs numpy's own array pickles refer to, mapped to the real objects.

    Pickles written by numpy 1.x name ``numpy.core.multiarray``, numpy 2.x ``numpy._core.multiarray``;
    both spellings map to the objects of the numpy installed here."""
    try:
        from numpy._core import multiarray, numeric
    except ImportError:  # numpy 1.x
        from numpy.core import multiarray, numeric
    allowed = {}
    for prefix in ("numpy.core", "numpy._core"):
        allowed[(f"{prefix}.multiarray", "_reconstruct")] = multiarray._reconstruct
        allowed[(f"{prefix}.multiarray", "scalar")] = multiarray.scalar  # numpy scalars (np.float32(0.5), ...)
        allowed[(f"{prefix}.numeric", "_frombuffer")] = numeric._frombuffer  # arrays in protocol 5
    allowed[("numpy", "ndarray")] = np.ndarray
    allowed[("numpy", "dtype")] = np.dtype
    return allowed


def _allowed_globals() -> dict:
    import _codecs

    allowed = _numpy_globals()
    # protocol 0-2 pickles spell bytes as _codecs.encode(str, "latin1")
    allowed[("_codecs", "encode")] = _codecs.encode
    for name, value in (("set", set), ("frozenset", frozenset), ("complex", complex), ("bytearray", bytearray)):
        allowed[("builtins", name)] = value
        allowed[("__builtin__", name)] = value  # protocol-2 pickles written by Python 2
    allowed[("collections", "OrderedDict")] = collections.OrderedDict
    return allowed


class _LasoUnpickler(pickle.Unpickler):
    """An unpickler that builds only what LASO's files hold: numpy arrays, dtypes and scalars, and
    builtin containers and scalars. Any other global (a function such as ``os.system``, a class of
    some library) is refused before anything is called, so a crafted file cannot run code."""

    _ALLOWED = None

    def __init__(self, handle, path: Path):
        super().__init__(handle)
        self._path = path
        if _LasoUnpickler._ALLOWED is None:
            _LasoUnpickler._ALLOWED = _allowed_globals()

    def find_class(self, module, name):
        found = self._ALLOWED.get((module, name))
        if found is None:
            raise UnsafePickleError(
                f"{self._path}: refused to load this pickle: it asks for {module}.{name}, which a LASO file "
                f"never holds (only numpy arrays, dtypes and scalars and builtin containers and scalars are "
                f"allowed). The file may have been crafted to run code; nothing from it was executed")
        return found

    def persistent_load(self, pid):
        raise UnsafePickleError(f"{self._path}: refused to load this pickle: it uses persistent ids, which a "
                                f"LASO file never holds")


class UnsafePickleError(ValueError):
    """A LASO pickle asked for something other than numpy arrays and builtin values."""


def _load_pickle(path: Path):
    if not path.is_file():
        raise FileNotFoundError(f"LASO file not found: {path}")
    try:
        with open(path, "rb") as handle:
            return _LasoUnpickler(handle, path).load()
    except UnsafePickleError:
        raise
    except MemoryError:
        raise MemoryError(f"{path}: not enough memory to read this pickle ({path.stat().st_size} bytes)") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError, TypeError, IndexError,
            KeyError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not a readable pickle ({type(error).__name__}: {error})") from None


def read_laso_split(root, split: str):
    """Read one LASO split.

    Args:
        root: the LASO folder.
        split: train, val or test.

    Returns:
        (annotations, objects): annotations is a list of dicts with keys shape_id (str),
        object_class and affordance (canonical names), mask (float32 [N]); objects is a dict
        shape_id -> float32 [N, 3] (coordinates as stored, not normalised).

    Raises:
        FileNotFoundError: a file of the split is missing.
        ValueError: malformed content; the message names the file and entry index.
    """
    anno_file, objects_file = annotation_path(root, split), objects_path(root, split)
    raw_objects = _load_pickle(objects_file)
    if not isinstance(raw_objects, dict):
        raise ValueError(f"{objects_file}: expected a dict shape_id -> [N, 3] array, "
                         f"got {type(raw_objects).__name__}")
    objects = {}
    for shape_id, points in raw_objects.items():
        objects[str(shape_id)] = check_cloud(points, f"{objects_file}: shape {shape_id!r}")

    raw_annotations = _load_pickle(anno_file)
    if not isinstance(raw_annotations, (list, tuple)):
        raise ValueError(f"{anno_file}: expected a list of annotation dicts, got {type(raw_annotations).__name__}")
    annotations = []
    for index, entry in enumerate(raw_annotations):
        where = f"{anno_file}: entry {index}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected a dict, got {type(entry).__name__}")
        missing = [key for key in ("shape_id", "class", "affordance", "mask") if key not in entry]
        if missing:
            raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
        shape_id = str(entry["shape_id"])
        if shape_id not in objects:
            raise ValueError(f"{where}: shape_id {shape_id!r} is not in {objects_file}")
        try:
            object_class = canonical_class(entry["class"])
            affordance = canonical_affordance(entry["affordance"])
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None
        mask = as_float32_array(entry["mask"], f"{where}: mask").reshape(-1)
        mask = check_scores(mask, len(objects[shape_id]), where)
        annotations.append({"shape_id": shape_id, "object_class": object_class,
                            "affordance": affordance, "mask": mask})
    return annotations, objects


def write_laso_split(root, split: str, annotations, objects) -> Path:
    """Write one LASO split (both pickles, atomically). Clouds may have any point count.

    Args:
        root: destination folder (created if missing).
        split: train, val or test.
        annotations: iterable of dicts with shape_id, object_class (or class), affordance,
            mask float [N] in [0, 1].
        objects: dict shape_id -> float [N, 3].

    Returns:
        The folder written to.
    """
    root = Path(root)
    anno_file = annotation_path(root, split)
    stored_objects = {}
    for shape_id, points in objects.items():
        stored_objects[str(shape_id)] = check_cloud(points, f"objects[{shape_id!r}]")
    stored = []
    for index, entry in enumerate(annotations):
        shape_id = str(entry["shape_id"])
        if shape_id not in stored_objects:
            raise ValueError(f"annotations[{index}]: shape_id {shape_id!r} has no cloud in objects")
        object_class = canonical_class(entry.get("object_class", entry.get("class")))
        mask = check_scores(np.asarray(entry["mask"]).reshape(-1), len(stored_objects[shape_id]),
                            f"annotations[{index}] ({shape_id})")
        stored.append({"shape_id": shape_id, "class": object_class,
                       "affordance": laso_affordance_spelling(entry["affordance"]), "mask": mask})
    with atomic_write(objects_path(root, split), "wb") as handle:
        pickle.dump(stored_objects, handle, protocol=pickle.HIGHEST_PROTOCOL)
    with atomic_write(anno_file, "wb") as handle:
        pickle.dump(stored, handle, protocol=pickle.HIGHEST_PROTOCOL)
    return root
