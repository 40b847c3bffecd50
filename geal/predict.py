"""Prediction on any object: a trained GEAL model answers a question about a point cloud or a mesh.

Inference runs the 3D branch (SPEC §4): it needs only the points and the question. The object class
is optional and only fills the 2D branch's prompt ("This is a depth map of a {object} ...") when the
2D branch is asked for (``mode="2d"``), so objects of classes never seen in training work as well.

The model sees clouds like the ones it was trained on: normalised to the unit sphere and resampled to
the configuration's ``num_points`` (2,048 for PIAD/LASO). A larger cloud is scored on a seeded random
subset and the scores are carried to every point by 3-NN inverse-distance interpolation (PointNet++'s
feature-propagation rule); a smaller cloud is padded with repeats of its own points, whose scores are
those of the points they repeat.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from geal.data.fileio import normalize_to_unit_sphere
from geal.pointcloud_io import MIN_POINTS


@dataclasses.dataclass
class LoadedModel:
    """A model restored from a checkpoint, with what the checkpoint says about its training.

    Attributes:
        model: geal.models.GEAL in eval mode.
        run_config: geal.config.RunConfig of the run that wrote the checkpoint.
        stage: training stage of the checkpoint (1: 2D branch only trained, 2: 3D branch trained).
        epoch: epochs completed.
        path: the checkpoint file.
    """

    model: torch.nn.Module
    run_config: object
    stage: int
    epoch: int
    path: str


def load_model(path, device: str = "cpu") -> LoadedModel:
    """Builds the model a checkpoint was trained with and loads its weights strictly.

    Args:
        path: a checkpoint written by ``geal train`` (best.pt / last.pt).
        device: torch device for the model.

    Returns:
        LoadedModel.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a geal checkpoint, unreadable, or weights of another model configuration.
    """
    from geal.checkpoint import load_checkpoint, load_model_state
    from geal.config import from_dict
    from geal.models import GEAL

    path = os.fspath(path)
    state = load_checkpoint(path, "--checkpoint")
    try:
        run_config = from_dict(state["config"], source=f"configuration stored in {path}")
    except (ValueError, TypeError, KeyError) as error:
        raise ValueError(f"--checkpoint: {path!r} holds a configuration this version of geal does not accept: "
                         f"{error}") from None
    try:
        model = GEAL(run_config.model_config())
    except (ValueError, TypeError) as error:
        raise ValueError(f"--checkpoint: cannot build the model {path!r} describes: {error}") from None
    load_model_state(model, state, path, "--checkpoint")
    model.to(device)
    model.eval()
    return LoadedModel(model=model, run_config=run_config, stage=int(state.get("stage", 2)),
                       epoch=int(state.get("epoch", 0)), path=path)


def check_mode(loaded: LoadedModel, mode: str) -> list:
    """Checks that the checkpoint can answer in ``mode`` and returns notices about its training.

    Raises:
        ValueError: mode "2d" on a model without a 2D branch, or an unknown mode.
    """
    notices = []
    config = loaded.model.config
    if mode not in ("3d", "2d"):
        raise ValueError(f"--mode: expected 3d or 2d, got {mode!r}")
    if mode == "2d" and not getattr(config, "use_2d", True):
        raise ValueError(f"--mode 2d: the checkpoint {loaded.path!r} was trained without a 2D branch (use_2d=False)")
    if mode == "3d" and loaded.stage == 1 and getattr(config, "use_2d", True):
        notices.append(f"{loaded.path} is a stage-1 checkpoint: only its 2D branch is trained, so the 3D scores "
                       "come from an untrained branch (use a stage-2 checkpoint, or --mode 2d)")
    return notices


def check_question(question) -> str:
    """Returns the stripped question; raises ValueError when it is missing or empty."""
    if not isinstance(question, str) or not question.strip():
        raise ValueError("--question: expected a non-empty question such as \"Where would you grasp this mug?\"")
    return " ".join(question.split())


def working_indices(num_points: int, target: int, seed: int = 0) -> np.ndarray:
    """Indices of the cloud the model sees: ``target`` points drawn from ``num_points``.

    A larger cloud gives a random subset (no repeats); a smaller one gives every point once, then
    random repeats up to ``target``.

    Returns:
        int64 [target]
    """
    rng = np.random.default_rng(seed)
    if num_points >= target:
        return np.sort(rng.choice(num_points, size=target, replace=False)).astype(np.int64)
    extra = rng.choice(num_points, size=target - num_points, replace=True)
    return np.concatenate([np.arange(num_points), extra]).astype(np.int64)


def spread_scores(points: np.ndarray, indices: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Scores of every point from the scores of the working subset.

    Points of the subset keep their own score; the others get the inverse-distance weighted mean of
    their 3 nearest subset points (scipy's cKDTree).

    Args:
        points: [N, 3] the whole cloud.
        indices: [M] indices of the working points into ``points``.
        scores: [M] their scores.

    Returns:
        [N] float32 scores.
    """
    from scipy.spatial import cKDTree

    result = np.empty(len(points), dtype=np.float32)
    covered = np.zeros(len(points), dtype=bool)
    result[indices] = scores
    covered[indices] = True
    if covered.all():
        return result
    unique, first = np.unique(indices, return_index=True)
    tree = cKDTree(points[unique])
    k = min(3, len(unique))
    distances, neighbours = tree.query(points[~covered], k=k)
    distances, neighbours = distances.reshape(-1, k), neighbours.reshape(-1, k)
    weights = 1.0 / np.maximum(distances, 1e-10)
    weights /= weights.sum(axis=1, keepdims=True)
    result[~covered] = (weights * scores[first][neighbours]).sum(axis=1)
    return result


@dataclasses.dataclass
class Prediction:
    """Scores of one object.

    Attributes:
        scores: float32 [N], one per input point, in [0, 1].
        normalized_points: float32 [N, 3], the input in the unit sphere (what the model saw).
        question: the question asked.
        object_class: the class given for the prompt (or None).
        mode: "3d" or "2d".
    """

    scores: np.ndarray
    normalized_points: np.ndarray
    question: str
    object_class: str | None
    mode: str


def predict_points(model, points, question: str, object_class: str | None = None, mode: str = "3d",
                   seed: int = 0) -> Prediction:
    """Per-point affordance scores of one object.

    Args:
        model: geal.models.GEAL (its config's num_points sets the working cloud size).
        points: array [N, 3] (any scale or position), N >= 64, finite.
        question: the affordance question.
        object_class: optional class name, used only by the 2D branch's prompt.
        mode: "3d" (the model's inference path) or "2d" (2D branch mapped back to the points).
        seed: seed of the working-subset draw.

    Returns:
        Prediction with scores [N].
    """
    from geal.evaluate import predict_batch

    question = check_question(question)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape [N, 3], got {list(points.shape)}")
    if not np.isfinite(points).all():
        raise ValueError("points: contains NaN or infinite coordinates")
    if len(points) < MIN_POINTS:
        raise ValueError(f"points: {len(points)} points given; at least {MIN_POINTS} are needed")
    normalized = normalize_to_unit_sphere(points)
    target = int(getattr(model.config, "num_points", 2048))
    indices = working_indices(len(points), target, seed)
    batch = torch.from_numpy(normalized[indices]).unsqueeze(0)  # [1, target, 3]
    prompt_class = (object_class or "object").strip() or "object"
    scores = predict_batch(model, batch, [question], [prompt_class], mode)[0].cpu().numpy()
    return Prediction(scores=spread_scores(normalized, indices, scores), normalized_points=normalized,
                      question=question, object_class=object_class, mode=mode)


# --------------------------------------------------------------------------------------------------
# which way is up

UP_CHOICES = ("auto", "y", "z")
# Up axis a format's files use by convention: glTF says +Y up; STL comes from CAD and 3D printing,
# where +Z is up (the build direction). The other formats have no convention; PIAD and LASO are y-up.
FORMAT_UP = {".glb": "y", ".gltf": "y", ".stl": "z"}
SUPPORT_SLAB = 0.02  # the lowest 2% of the object's extent along a candidate up axis
SUPPORT_MIN = 0.3  # a support base covers at least 30% of the object's footprint...
SUPPORT_RATIO = 1.4  # ...and 1.4 times what the other axis' bottom covers


def support_score(points: np.ndarray, axis: int) -> float:
    """How well the object could stand on its lowest ``axis`` (1 = y, 2 = z): the area of the convex
    hull of the points in the lowest ``SUPPORT_SLAB`` of the extent, over the area of the object's
    bounding box, both seen along ``axis``.

    A base the object stands on covers most of its footprint (a bottle's disk: pi/4 of its bounding
    square; a chair's four feet: the rectangle between them); a curved side lying on the ground
    touches it along a thin strip (the same bottle on its side: about 0.2).
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, dtype=np.float64)
    values = points[:, axis]
    low, high = float(values.min()), float(values.max())
    plane = [i for i in range(3) if i != axis]
    flat = points[:, plane]
    box = float(np.prod(flat.max(axis=0) - flat.min(axis=0)))
    if high <= low or box <= 0:
        return 0.0
    base = flat[values <= low + SUPPORT_SLAB * (high - low)]
    if len(base) < 3:
        return 0.0
    try:
        return float(ConvexHull(base).volume) / box  # a 2D hull's "volume" is its area
    except QhullError:  # collinear: a line, no area
        return 0.0


def detect_up_axis(points: np.ndarray, suffix: str = "") -> tuple:
    """The likely up axis of an object file, ``"y"`` or ``"z"``, and why.

    The rule: start from the format's convention (glTF/GLB: y; STL: z; every other format: y, the
    PIAD / LASO convention), then look for the base the object stands on (:func:`support_score`).
    When the bottom of one axis covers at least 30% of the object's footprint and 1.4 times what the
    other axis' bottom covers, that axis is up, whatever the format says. Otherwise (a box, a
    sphere, a capsule: no axis stands out) the convention stands.

    Args:
        points: float array [N, 3], surface samples (or a cloud) in the file's coordinates.
        suffix: the file's suffix (``".stl"``), for the format's convention.

    Returns:
        (axis, reason): the axis and a sentence for the user.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points: expected shape [N, 3] with N > 0, got {list(points.shape)}")
    suffix = suffix.lower()
    prior = FORMAT_UP.get(suffix, "y")
    convention = (f"{suffix} files are {prior}-up by convention" if suffix in FORMAT_UP
                  else f"{suffix or 'this'} files have no up convention; y-up as in PIAD / LASO")
    share = {"y": support_score(points, 1), "z": support_score(points, 2)}
    for axis, other in (("y", "z"), ("z", "y")):
        if share[axis] >= SUPPORT_MIN and share[axis] >= SUPPORT_RATIO * share[other]:
            if axis == prior:
                return axis, f"{convention}, and it stands on a base at its lowest {axis}"
            return axis, (f"it stands on a base at its lowest {axis} (covering {100 * share[axis]:.0f}% of its "
                          f"footprint vs {100 * share[other]:.0f}% at its lowest {other}), although {convention}")
    return prior, f"{convention} (no clear base to stand on at the lowest y or z)"


def to_y_up(points: np.ndarray, up: str) -> np.ndarray:
    """Points turned so that ``up`` (``"y"`` or ``"z"``) becomes +y, the orientation GEAL is trained on.

    z-up: (x, y, z) -> (x, z, -y), a -90 degree turn about x (right-handed, no mirror).
    """
    if up not in ("y", "z"):
        raise ValueError(f"--up: expected y or z, got {up!r}")
    points = np.asarray(points)
    if up == "y":
        return points
    return np.stack([points[:, 0], points[:, 2], -points[:, 1]], axis=1)
