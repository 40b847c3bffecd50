"""Reading objects for prediction (meshes and point clouds in common formats) and writing per-point
scores (.npy and a coloured .ply).

Meshes (PLY with faces, OBJ, STL, OFF, GLB/GLTF) are sampled to a fixed number of surface points
with trimesh, seeded, so that the same file always gives the same cloud. Point clouds are PLY files
without faces, NumPy arrays (.npy [N, >=3], or .npz with a "points" array), and text files: plain
``x y z`` rows (spaces or commas, extra columns ignored) or PIAD point files (``shape_id class x y z``
followed by 17 scores), whose object class is kept as a hint.

Every problem with the input is raised as a ValueError or FileNotFoundError naming the file and what
was expected, so ``geal predict`` can print it without a traceback.

Memory: text clouds are parsed in blocks of about 1 MB and .npy files are memory-mapped and read in
blocks of rows; a cloud of more than ``max_points`` points is down-sampled while it is read (each
point gets a seeded random key and the ``max_points`` smallest keys are kept), so reading any text
or .npy cloud takes memory for ``max_points`` points plus one block, whatever the file's size.
Meshes, PLY files and .npz archives are read whole by trimesh / numpy: about 10x (mesh, PLY) or 1x
(.npz) their size. Running out of memory is reported as :class:`PointsTooLargeError` (a ValueError
and a MemoryError) naming the file, its size and what to do.
"""
from __future__ import annotations

import dataclasses
import io
import os

import numpy as np

from geal.atomic import atomic_write

MESH_SUFFIXES = (".obj", ".stl", ".off", ".glb", ".gltf")
CLOUD_SUFFIXES = (".npy", ".npz", ".txt", ".xyz", ".pts", ".csv")
SUPPORTED_SUFFIXES = (".ply",) + MESH_SUFFIXES + CLOUD_SUFFIXES

MIN_POINTS = 64  # fewer points than this cannot describe an object for PointNet++'s grouping
MAX_POINTS = 100_000  # larger clouds are down-sampled (with a notice) to keep memory bounded
MESH_SAMPLES = 2048  # the point count of PIAD / LASO clouds, which the model was trained on
TEXT_BLOCK_BYTES = 1 << 20  # text clouds are parsed this many characters at a time (numpy needs ~5x)
NPY_BLOCK_ROWS = 1 << 18  # .npy clouds are read this many rows at a time


class PointsTooLargeError(MemoryError, ValueError):
    """Reading a points file ran out of memory (a ValueError too, so the CLI prints it plainly)."""


class _Subsample:
    """A seeded uniform random subset of at most ``max_points`` of a stream of points, kept while
    the points arrive: point i gets the i-th draw of ``default_rng(seed).random`` as its key, and the
    points of the ``max_points`` smallest keys are kept. The result depends only on the points, the
    seed and ``max_points``, not on how the stream was cut into blocks."""

    def __init__(self, max_points: int, seed: int):
        self.max_points = int(max_points)
        self.rng = np.random.default_rng(seed)
        self.total = 0
        self.keys = np.empty(0)
        self.index = np.empty(0, dtype=np.int64)
        self.points = np.empty((0, 3))

    def add(self, block: np.ndarray) -> None:
        count = len(block)
        keys = self.rng.random(count)
        index = np.arange(self.total, self.total + count, dtype=np.int64)
        self.total += count
        self.keys = np.concatenate([self.keys, keys])
        self.index = np.concatenate([self.index, index])
        self.points = np.concatenate([self.points, np.asarray(block, dtype=np.float64)])
        if len(self.keys) > self.max_points:
            keep = np.argpartition(self.keys, self.max_points - 1)[:self.max_points]
            self.keys, self.index, self.points = self.keys[keep], self.index[keep], self.points[keep]

    def result(self):
        """(points [M, 3] float64 in file order, kept indices into the stream or None when every
        point was kept, the stream's total count)"""
        order = np.argsort(self.index, kind="stable")
        kept = self.index[order] if self.total > self.max_points else None
        return self.points[order], kept, self.total


@dataclasses.dataclass
class LoadedObject:
    """An object read from disk, ready for prediction.

    Attributes:
        points: float32 array [N, 3], in the file's own coordinates (not normalised).
        source: "mesh" when sampled from a surface, "cloud" when read as points.
        object_class: a class name found in the file (PIAD files), else None.
        notices: human-readable remarks about what was done to the input (sampling, down-sampling).
        kept_indices: int64 [N] indices into the file's points when a cloud was down-sampled, else None.
    """

    points: np.ndarray
    source: str
    object_class: str | None = None
    notices: list = dataclasses.field(default_factory=list)
    kept_indices: np.ndarray | None = None


def load_object(path, num_samples: int = MESH_SAMPLES, seed: int = 0, max_points: int = MAX_POINTS,
                min_points: int = MIN_POINTS) -> LoadedObject:
    """Reads a mesh or a point cloud and checks it is usable.

    Args:
        path: file to read (see the module docstring for the formats).
        num_samples: surface points drawn from a mesh.
        seed: seed of the mesh sampling and of the down-sampling of large clouds.
        max_points: clouds with more points are down-sampled at random to this many, with a notice.
        min_points: clouds with fewer points are refused.

    Returns:
        LoadedObject with points [N, 3] float32.

    Raises:
        FileNotFoundError: when the path does not exist.
        ValueError: unsupported suffix, unreadable content, too few points, NaN/Inf coordinates.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"--points: no such file: {path}")
    if os.path.isdir(path):
        raise ValueError(f"--points: {path} is a folder; expected a mesh or point-cloud file")
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise ValueError(f"--points: unsupported file type {suffix or '(none)'!r} for {path}; expected one of "
                         + ", ".join(SUPPORTED_SUFFIXES))
    if os.path.getsize(path) == 0:
        raise ValueError(f"--points: {path} is empty")

    try:
        return _load(path, suffix, num_samples, seed, max_points, min_points)
    except MemoryError as error:
        if isinstance(error, PointsTooLargeError):
            raise
        size = os.path.getsize(path)
        raise PointsTooLargeError(
            f"--points: ran out of memory reading {path} ({size / 1e6:.0f} MB). Text (.txt .xyz .pts .csv) and "
            f".npy clouds are read in blocks and down-sampled to {max_points} points while reading; meshes, "
            f".ply and .npz files are read whole (about 10x their size for meshes and PLY): convert the cloud "
            f"to .npy, or sample it down first") from None


def _load(path, suffix, num_samples, seed, max_points, min_points) -> LoadedObject:
    object_class = None
    notices = []
    kept, total = None, None
    if suffix == ".npy":
        points, kept, total = _read_npy(path, max_points, seed)
        source = "cloud"
    elif suffix == ".npz":
        points, source = _read_numpy(path), "cloud"
    elif suffix in (".txt", ".xyz", ".pts", ".csv"):
        points, kept, total, object_class = _read_text(path, max_points, seed)
        source = "cloud"
    else:
        points, source = _read_with_trimesh(path, suffix, num_samples, seed)
        if source == "mesh":
            notices.append(f"sampled {len(points)} surface points from the mesh (seed {seed})")

    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"--points: expected points of shape [N, 3] in {path}, got {list(points.shape)}")
    bad_rows = ~np.isfinite(points).all(axis=1)
    if bad_rows.any():
        raise ValueError(f"--points: {path} has {int(bad_rows.sum())} point(s) with NaN or infinite "
                         f"coordinates (first at row {int(np.argmax(bad_rows)) + 1}, counting from 1); remove "
                         f"them and retry")
    points = points.astype(np.float32)
    total = len(points) if total is None else total
    if total < min_points:
        raise ValueError(f"--points: {path} has {total} points; at least {min_points} are needed")
    extent = points.max(axis=0) - points.min(axis=0)
    if float(extent.max()) <= 0.0:
        raise ValueError(f"--points: all {len(points)} points of {path} coincide; the object has no extent")

    if kept is None and len(points) > max_points:  # read whole (PLY, .npz): the same rule as the streams
        subset = _Subsample(max_points, seed)
        for start in range(0, len(points), NPY_BLOCK_ROWS):
            subset.add(points[start:start + NPY_BLOCK_ROWS])
        points, kept, _ = subset.result()
        points = points.astype(np.float32)
    if kept is not None:
        notices.append(f"the cloud has {total} points, more than {max_points}: down-sampled at random "
                       f"to {max_points} (seed {seed}) while reading; scores refer to the kept points")
    return LoadedObject(points=points, source=source, object_class=object_class, notices=notices,
                        kept_indices=kept)


def _coordinate_array(data, path):
    """``data`` as [N, >=3] numbers ([1, N, >=3] squeezed), or a ValueError naming ``path``."""
    if not np.issubdtype(data.dtype, np.number):
        raise ValueError(f"--points: {path} holds {data.dtype} values; expected numbers")
    if data.ndim == 3 and data.shape[0] == 1:
        data = data[0]
    if data.ndim != 2 or data.shape[1] < 3:
        raise ValueError(f"--points: expected an array of shape [N, 3] (extra columns ignored) in {path}, "
                         f"got {list(data.shape)}")
    return data


def _read_npy(path, max_points: int, seed: int):
    """Reads [N, >=3] (or [1, N, >=3]) coordinates from a .npy file, memory-mapped, in blocks of rows.

    Returns:
        (points [M, 3] float64, kept indices or None, N)
    """
    try:
        data = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as error:  # numpy raises several types for corrupt files
        raise ValueError(f"--points: cannot read {path} as a NumPy file ({error})") from None
    data = _coordinate_array(data, path)
    subset = _Subsample(max_points, seed)
    bad_count, first_bad = 0, None
    for start in range(0, data.shape[0], NPY_BLOCK_ROWS):
        block = np.asarray(data[start:start + NPY_BLOCK_ROWS, :3], dtype=np.float64)
        bad = ~np.isfinite(block).all(axis=1)
        if bad.any():
            bad_count += int(bad.sum())
            first_bad = start + int(np.argmax(bad)) if first_bad is None else first_bad
            continue  # counted, never kept: the error below is raised once the file is read
        subset.add(block)
    if bad_count:
        raise ValueError(f"--points: {path} has {bad_count} point(s) with NaN or infinite coordinates (first at "
                         f"row {first_bad + 1}, counting from 1); remove them and retry")
    return subset.result()


def _read_numpy(path) -> np.ndarray:
    """Reads [N, >=3] (or [1, N, >=3]) coordinates from .npy, or the "points" array of an .npz."""
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as error:  # numpy raises several types for corrupt files
        raise ValueError(f"--points: cannot read {path} as a NumPy file ({error})") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        names = list(data.keys())
        key = "points" if "points" in names else (names[0] if len(names) == 1 else None)
        if key is None:
            raise ValueError(f"--points: {path} holds arrays {names}; expected one named 'points'")
        data = data[key]
    data = _coordinate_array(data, path)
    return data[:, :3].astype(np.float64)


def _is_number(token) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _read_text(path, max_points: int = MAX_POINTS, seed: int = 0):
    """Reads a text cloud: rows of ``x y z [...]`` (spaces or commas) or PIAD rows
    ``shape_id class x y z s1..s17``, in blocks of TEXT_BLOCK_BYTES characters cut at line ends,
    each parsed by numpy's C reader and down-sampled while reading.

    Returns:
        (points [M, 3] float64, kept indices or None, number of points in the file, object class or None)
    """
    try:
        handle = open(path, encoding="utf-8")
    except OSError as error:
        raise ValueError(f"--points: cannot read {path} ({error.strerror or error})") from None
    subset = _Subsample(max_points, seed)
    lines_before = 0  # lines of the file before the current block
    columns = object_class = None
    bad_count, first_bad = 0, None
    rest = ""
    try:
        with handle:
            while True:
                try:
                    data = handle.read(TEXT_BLOCK_BYTES)
                except UnicodeDecodeError:
                    raise ValueError(f"--points: {path} is not a text file (use .npy or .ply for binary "
                                     f"clouds)") from None
                if data:
                    text = rest + data
                    cut = text.rfind("\n")
                    if cut < 0:
                        rest = text
                        continue
                    text, rest = text[:cut + 1], text[cut + 1:]
                else:
                    text, rest = rest, ""
                    if not text:
                        break
                first_line = lines_before + 1
                lines_before += text.count("\n")
                if "," in text:
                    text = text.replace(",", " ")
                if columns is None:
                    columns, object_class, skip = _text_layout(path, text, first_line)
                    if columns is None:
                        continue  # only blank lines and comments so far
                    text = _drop_lines(text, skip)
                    first_line += skip
                block = _parse_block(path, text, columns, first_line)
                bad = ~np.isfinite(block).all(axis=1)
                if bad.any():
                    bad_count += int(bad.sum())
                    if first_bad is None:
                        first_bad = _data_line(text, int(np.argmax(bad))) + first_line
                    continue  # counted; the error is raised once the whole file is read
                subset.add(block)
                if not data:
                    break
    except OSError as error:
        raise ValueError(f"--points: cannot read {path} ({error.strerror or error})") from None
    if bad_count:
        raise ValueError(f"--points: {path} has {bad_count} point(s) with NaN or infinite coordinates (first on "
                         f"line {first_bad}); remove them and retry")
    if columns is None or subset.total == 0:
        raise ValueError(f"--points: {path} has no data rows")
    points, kept, total = subset.result()
    return points, kept, total, object_class


def _drop_lines(text: str, count: int) -> str:
    position = 0
    for _ in range(count):
        position = text.index("\n", position) + 1
    return text[position:]


def _data_rows(text: str):
    """(offset of the line in ``text``, tokens) of each data line (blank lines and comments are not rows)."""
    for offset, line in enumerate(io.StringIO(text)):
        tokens = line.split()
        if tokens and not tokens[0].startswith("#"):
            yield offset, tokens


def _data_line(text: str, row: int) -> int:
    """Offset within ``text`` of the line of its row-th data row."""
    for index, (offset, _) in enumerate(_data_rows(text)):
        if index == row:
            return offset
    return text.count("\n")


def _text_layout(path, text: str, first_line: int):
    """Finds the x y z columns from the first data row (a header row such as ``x y z`` is skipped).

    Returns:
        (columns, object class or None, lines to skip) or (None, None, 0) when ``text`` holds no data row.
    """
    data = []  # the first two data rows (a header and the first row, or two rows)
    for row in _data_rows(text):
        data.append(row)
        if len(data) == 2:
            break
    if not data:
        return None, None, 0
    offset, first = data[0]
    if not any(_is_number(t) for t in first) and len(data) > 1:
        offset, first = data[1]  # a header row
    # The first numeric column starts the coordinates: 0 for plain xyz, 2 for PIAD rows.
    start = next((i for i, token in enumerate(first) if _is_number(token)), None)
    if start is None or len(first) < start + 3:
        raise ValueError(f"--points: cannot find x y z columns in the first row of {path} (line "
                         f"{first_line + offset}): {' '.join(first)!r}")
    object_class = first[1] if start == 2 else None
    return (start, start + 1, start + 2), object_class, offset


def _parse_block(path, text: str, columns, first_line) -> np.ndarray:
    """x y z of a block of lines as float64 [K, 3] (numpy's C reader; blank lines and # comments skipped)."""
    try:
        return np.loadtxt(io.StringIO(text), usecols=columns, comments="#", ndmin=2,
                          dtype=np.float64).reshape(-1, 3)
    except ValueError:
        pass
    for offset, tokens in _data_rows(text):  # find the row numpy refused, to name its line
        values = tokens[columns[0]:columns[-1] + 1]
        if len(values) < 3 or not all(_is_number(v) for v in values):
            raise ValueError(f"--points: line {first_line + offset} of {path} has no numeric x y z in columns "
                             f"{columns[0] + 1}-{columns[-1] + 1}") from None
    raise ValueError(f"--points: cannot parse the x y z columns of {path} near line {first_line}") from None


def _read_with_trimesh(path, suffix, num_samples, seed):
    """Reads PLY/OBJ/STL/OFF/GLB/GLTF with trimesh: surfaces are sampled, face-less PLYs are clouds."""
    import trimesh

    try:
        loaded = trimesh.load(path, force=None)
    except MemoryError:
        raise  # load_object names the file and the way out
    except Exception as error:  # trimesh raises many types for malformed files
        raise ValueError(f"--points: cannot read {path} with trimesh ({type(error).__name__}: {error})") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = list(loaded.dump()) if loaded.geometry else []
        meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        clouds = [g for g in geometries if isinstance(g, trimesh.PointCloud)]
        if meshes:
            loaded = trimesh.util.concatenate(meshes)
        elif clouds:
            loaded = trimesh.PointCloud(np.concatenate([c.vertices for c in clouds]))
        else:
            raise ValueError(f"--points: {path} contains no mesh or point geometry")
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) > 0:
        if not np.isfinite(loaded.vertices).all():
            raise ValueError(f"--points: the mesh in {path} has NaN or infinite vertex coordinates")
        if float(loaded.area) <= 0.0:
            raise ValueError(f"--points: the mesh in {path} has zero surface area; cannot sample points")
        samples, _ = trimesh.sample.sample_surface(loaded, num_samples, seed=seed)
        return np.asarray(samples, dtype=np.float64), "mesh"
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if len(vertices) == 0:
        raise ValueError(f"--points: {path} holds no points or faces")
    return vertices, "cloud"


def atomic_write_bytes(path, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (geal.atomic), so a reader never sees a half-written file."""
    with atomic_write(path, "wb") as stream:
        stream.write(data)


OUTPUT_LOCK = ".geal-predict.lock"


class _FolderLock:
    """An exclusive flock on ``<folder>/.geal-predict.lock``, released by :meth:`release`, on leaving
    a ``with`` block, or when the object is dropped (the descriptor closes)."""

    def __init__(self, handle):
        self._handle = handle

    def release(self) -> None:
        if self._handle is not None:
            self._handle.close()  # closing the descriptor drops the flock
            self._handle = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def __del__(self):
        self.release()


def lock_output_folder(out_dir, timeout: float = 600.0) -> _FolderLock:
    """Take the output folder of ``geal predict`` for this run: two runs into one folder then write
    one after the other, each its whole set of files, never a mix of both.

    Args:
        out_dir: the folder (created if missing).
        timeout: seconds to wait for another run to finish writing.

    Raises:
        RuntimeError: another run held the folder for ``timeout`` seconds (the message names it).
    """
    import time

    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, OUTPUT_LOCK)
    handle = open(path, "a+b")
    try:
        import fcntl
    except ImportError:  # not POSIX: no locking
        return _FolderLock(handle)
    deadline = time.monotonic() + timeout
    while True:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            return _FolderLock(handle)
        except BlockingIOError:
            if time.monotonic() >= deadline:
                handle.close()
                raise RuntimeError(f"--out: another geal predict has been writing into {out_dir} for "
                                   f"{timeout:.0f} s (it holds {path}); wait for it or choose another --out") from None
            time.sleep(0.05)


def write_scores(out_dir, stem: str, points: np.ndarray, scores: np.ndarray) -> dict:
    """Writes per-point scores as ``{stem}_scores.npy`` and ``{stem}_scores.ply`` (points coloured by
    score with geal.pictures' heat-on-grey colours, as in the PNGs), atomically.

    Args:
        out_dir: destination folder (created).
        stem: file-name stem.
        points: [N, 3] coordinates to store in the PLY.
        scores: [N] in [0, 1].

    A run's set of files starts here: the stem's optional files of an earlier run
    (``{stem}_kept_indices.npy``, ``{stem}_views.png``) are removed, and written again by the caller
    when this run makes them. Hold :func:`lock_output_folder` around the whole set.

    Returns:
        {"npy": path, "ply": path}
    """
    import io

    import trimesh

    from geal.pictures import score_colors

    points = np.asarray(points, dtype=np.float32)
    scores = np.asarray(scores, dtype=np.float32)
    if points.shape != (len(scores), 3):
        raise ValueError(f"write_scores: points {list(points.shape)} and scores {list(scores.shape)} disagree")
    for optional in (f"{stem}_kept_indices.npy", f"{stem}_views.png"):
        try:
            os.unlink(os.path.join(out_dir, optional))
        except FileNotFoundError:
            pass
    npy_path = os.path.join(out_dir, f"{stem}_scores.npy")
    ply_path = os.path.join(out_dir, f"{stem}_scores.ply")
    buffer = io.BytesIO()
    np.save(buffer, scores)
    atomic_write_bytes(npy_path, buffer.getvalue())
    rgb = np.clip(np.round(score_colors(np.clip(scores, 0.0, 1.0)) * 255.0), 0, 255).astype(np.uint8)
    cloud = trimesh.PointCloud(points, colors=np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1))
    atomic_write_bytes(ply_path, cloud.export(file_type="ply"))
    return {"npy": npy_path, "ply": ply_path}
