"""Reading objects for prediction (meshes and point clouds in common formats) and writing per-point
scores (.npy and a coloured .ply).

Meshes (PLY with faces, OBJ, STL, OFF, GLB/GLTF) are sampled to a fixed number of surface points
with trimesh, seeded, so that the same file always gives the same cloud. Point clouds are PLY files
without faces, NumPy arrays (.npy [N, >=3], or .npz with a "points" array), and text files: plain
``x y z`` rows (spaces or commas, extra columns ignored) or PIAD point files (``shape_id class x y z``
followed by 17 scores), whose object class is kept as a hint.

Every problem with the input is raised as a ValueError or FileNotFoundError naming the file and what
was expected, so ``geal predict`` can print it without a traceback.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from geal.atomic import atomic_write

MESH_SUFFIXES = (".obj", ".stl", ".off", ".glb", ".gltf")
CLOUD_SUFFIXES = (".npy", ".npz", ".txt", ".xyz", ".pts", ".csv")
SUPPORTED_SUFFIXES = (".ply",) + MESH_SUFFIXES + CLOUD_SUFFIXES

MIN_POINTS = 64  # fewer points than this cannot describe an object for PointNet++'s grouping
MAX_POINTS = 100_000  # larger clouds are down-sampled (with a notice) to keep memory bounded
MESH_SAMPLES = 2048  # the point count of PIAD / LASO clouds, which the model was trained on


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

    object_class = None
    notices = []
    if suffix in (".npy", ".npz"):
        points, source = _read_numpy(path), "cloud"
    elif suffix in (".txt", ".xyz", ".pts", ".csv"):
        points, object_class = _read_text(path)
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
    if len(points) < min_points:
        raise ValueError(f"--points: {path} has {len(points)} points; at least {min_points} are needed")
    extent = points.max(axis=0) - points.min(axis=0)
    if float(extent.max()) <= 0.0:
        raise ValueError(f"--points: all {len(points)} points of {path} coincide; the object has no extent")

    kept = None
    if len(points) > max_points:
        rng = np.random.default_rng(seed)
        kept = np.sort(rng.choice(len(points), size=max_points, replace=False))
        notices.append(f"the cloud has {len(points)} points, more than {max_points}: down-sampled at random "
                       f"to {max_points} (seed {seed}); scores refer to the kept points")
        points = points[kept]
    return LoadedObject(points=points, source=source, object_class=object_class, notices=notices,
                        kept_indices=kept)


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
    if not np.issubdtype(data.dtype, np.number):
        raise ValueError(f"--points: {path} holds {data.dtype} values; expected numbers")
    if data.ndim == 3 and data.shape[0] == 1:
        data = data[0]
    if data.ndim != 2 or data.shape[1] < 3:
        raise ValueError(f"--points: expected an array of shape [N, 3] (extra columns ignored) in {path}, "
                         f"got {list(data.shape)}")
    return data[:, :3].astype(np.float64)


def _read_text(path):
    """Reads a text cloud: rows of ``x y z [...]`` or PIAD rows ``shape_id class x y z s1..s17``.

    Returns:
        (points [N, 3], object class or None)
    """
    try:
        with open(path, encoding="utf-8") as handle:
            numbered = [(number, line.replace(",", " ").split()) for number, line in enumerate(handle, 1)]
    except UnicodeDecodeError:
        raise ValueError(f"--points: {path} is not a text file (use .npy or .ply for binary clouds)") from None
    except OSError as error:
        raise ValueError(f"--points: cannot read {path} ({error.strerror or error})") from None
    numbered = [(number, row) for number, row in numbered if row and not row[0].startswith("#")]
    lines, rows = [number for number, _ in numbered], [row for _, row in numbered]  # 1-based line numbers
    if not rows:
        raise ValueError(f"--points: {path} has no data rows")

    def is_number(token):
        try:
            float(token)
            return True
        except ValueError:
            return False

    # A header row (e.g. "x y z") is skipped when the rest is numeric.
    if not any(is_number(t) for t in rows[0]) and len(rows) > 1:
        rows, lines = rows[1:], lines[1:]
    first = rows[0]
    # The first numeric column starts the coordinates: 0 for plain xyz, 2 for PIAD rows.
    start = next((i for i, token in enumerate(first) if is_number(token)), None)
    if start is None or len(first) < start + 3:
        raise ValueError(f"--points: cannot find x y z columns in the first row of {path}: {' '.join(first)!r}")
    object_class = first[1] if start == 2 else None
    try:
        points = np.array([[float(v) for v in row[start:start + 3]] for row in rows], dtype=np.float64)
    except (ValueError, IndexError):
        bad = next(i for i, row in enumerate(rows)
                   if len(row) < start + 3 or not all(is_number(v) for v in row[start:start + 3]))
        raise ValueError(f"--points: line {lines[bad]} of {path} has no numeric x y z in columns "
                         f"{start + 1}-{start + 3}") from None
    bad_rows = ~np.isfinite(points).all(axis=1)
    if bad_rows.any():
        raise ValueError(f"--points: {path} has {int(bad_rows.sum())} point(s) with NaN or infinite "
                         f"coordinates (first on line {lines[int(np.argmax(bad_rows))]}); remove them and retry")
    return points, object_class


def _read_with_trimesh(path, suffix, num_samples, seed):
    """Reads PLY/OBJ/STL/OFF/GLB/GLTF with trimesh: surfaces are sampled, face-less PLYs are clouds."""
    import trimesh

    try:
        loaded = trimesh.load(path, force=None)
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


def write_scores(out_dir, stem: str, points: np.ndarray, scores: np.ndarray) -> dict:
    """Writes per-point scores as ``{stem}_scores.npy`` and ``{stem}_scores.ply`` (points coloured by
    score with geal.pictures' heat-on-grey colours, as in the PNGs), atomically.

    Args:
        out_dir: destination folder (created).
        stem: file-name stem.
        points: [N, 3] coordinates to store in the PLY.
        scores: [N] in [0, 1].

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
    npy_path = os.path.join(out_dir, f"{stem}_scores.npy")
    ply_path = os.path.join(out_dir, f"{stem}_scores.ply")
    buffer = io.BytesIO()
    np.save(buffer, scores)
    atomic_write_bytes(npy_path, buffer.getvalue())
    rgb = np.clip(np.round(score_colors(np.clip(scores, 0.0, 1.0)) * 255.0), 0, 255).astype(np.uint8)
    cloud = trimesh.PointCloud(points, colors=np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1))
    atomic_write_bytes(ply_path, cloud.export(file_type="ply"))
    return {"npy": npy_path, "ply": ply_path}
