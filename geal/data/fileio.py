"""The checks every reader applies to a point cloud."""
import numpy as np


def as_float32_array(value, where: str) -> np.ndarray:
    """``np.asarray(value, float32)``, with ragged or non-numeric content (lists of rows of different
    lengths, strings, objects) reported as a ValueError naming ``where`` instead of numpy's message."""
    try:
        return np.asarray(value, dtype=np.float32)
    except (ValueError, TypeError) as error:
        raise ValueError(f"{where}: expected a numeric array, got ragged or non-numeric data "
                         f"({type(value).__name__}: {str(error).splitlines()[0]})") from None


def check_cloud(points, where: str, min_points: int = 2) -> np.ndarray:
    """Validate a point cloud and return it as float32 [N, 3].

    Args:
        points: array-like [N, 3].
        where: what to name in error messages (a file, a shape id, an argument).
        min_points: clouds with fewer points are rejected (one point cannot be normalised).

    Raises:
        ValueError: ragged or non-numeric data, wrong shape, too few points, or non-finite coordinates
            (with the first bad row).
    """
    array = as_float32_array(points, where)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{where}: points must have shape [N, 3], got {list(array.shape)}")
    if array.shape[0] < min_points:
        raise ValueError(f"{where}: a cloud needs at least {min_points} points, got {array.shape[0]}")
    finite = np.isfinite(array).all(axis=1)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{where}: non-finite coordinate (NaN or inf) in point {row}")
    return array


def check_scores(scores, num_points: int, where: str, width=None) -> np.ndarray:
    """Validate per-point scores (shape [N] or [N, width], finite, within [0, 1]) as float32."""
    array = as_float32_array(scores, where)
    expected = (num_points,) if width is None else (num_points, width)
    if array.shape != expected:
        raise ValueError(f"{where}: scores must have shape {list(expected)}, got {list(array.shape)}")
    if not np.isfinite(array).all():
        raise ValueError(f"{where}: scores contain NaN or inf")
    if array.size and (array.min() < 0.0 or array.max() > 1.0):
        raise ValueError(f"{where}: scores must lie in [0, 1], got range "
                         f"[{array.min():.3g}, {array.max():.3g}]")
    return array


def normalize_to_unit_sphere(points: np.ndarray) -> np.ndarray:
    """Subtract the centroid and divide by the largest norm: the cloud fits the unit sphere.

    Args:
        points: float array [N, 3].

    Returns:
        float32 [N, 3] with max norm 1.

    Raises:
        ValueError: all points coincide (nothing to scale).
    """
    centred = points - points.mean(axis=0, keepdims=True)
    radius = float(np.linalg.norm(centred, axis=1).max())
    if not radius > 0.0:
        raise ValueError("cannot normalise a cloud whose points all coincide")
    return (centred / radius).astype(np.float32)
