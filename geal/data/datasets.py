"""PyTorch datasets over LASO and PIAD folders (real or geal-synth), and their collate function.

Every sample is a dict::

    points        float32 Tensor [N, 3]  centroid subtracted, divided by the max norm (unit sphere)
    mask          float32 Tensor [N]     soft ground-truth affordance score in [0, 1]
    question      str                    Question0 in evaluation, one of Question1..14 in training
    object_class  str                    canonical lowercase class ("trashcan")
    affordance    str                    canonical affordance ("wrapgrasp")
    shape_id      str
"""
import warnings
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from geal.data import laso, piad
from geal.data.constants import PIAD_AFFORDANCES, check_setting, check_split
from geal.data.fileio import normalize_to_unit_sphere
from geal.data.questions import QUESTION_CSV, QuestionBank, read_question_csv
from geal.data.splits import laso_keeps, piad_keeps


class AffordanceDataset(torch.utils.data.Dataset):
    """(cloud, question) -> per-point score samples held in memory.

    Args:
        clouds: dict shape_id -> float32 [N, 3], already normalised to the unit sphere.
        entries: list of (shape_id, object_class, affordance, mask float32 [N]).
        questions: the :class:`QuestionBank` to ask from.
        training: draw Question1..14 at random (seeded per sample and epoch) instead of Question0.
        seed: seed of the question draws.
        description: what the dataset is (format, root, split, setting) for messages.
    """

    def __init__(self, clouds, entries, questions, training=False, seed=0, description=""):
        self.clouds = clouds
        self.entries = entries
        self.questions = questions
        self.training = bool(training)
        self.seed = int(seed)
        self.epoch = 0
        self.description = description

    def set_epoch(self, epoch: int) -> None:
        """Change the question draws for a new epoch (training only; like DistributedSampler)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.entries)

    def question_of(self, index: int) -> str:
        """The question sample `index` asks in the current epoch, without loading its cloud."""
        if not 0 <= index < len(self.entries):
            raise IndexError(f"index {index} out of range for a dataset of {len(self.entries)} samples")
        _, object_class, affordance, _ = self.entries[index]
        rng = np.random.default_rng([self.seed, self.epoch, index]) if self.training else None
        return self.questions.pick(object_class, affordance, self.training, rng)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self.entries):
            raise IndexError(f"index {index} out of range for a dataset of {len(self.entries)} samples")
        shape_id, object_class, affordance, mask = self.entries[index]
        return {
            # copies: a caller editing a sample in place must not change the dataset
            "points": torch.from_numpy(self.clouds[shape_id].copy()),
            "mask": torch.from_numpy(mask.copy()),
            "question": self.question_of(index),
            "object_class": object_class,
            "affordance": affordance,
            "shape_id": shape_id,
        }

    @property
    def object_classes(self) -> list:
        """Object class of every sample, in order."""
        return [entry[1] for entry in self.entries]

    @property
    def affordances(self) -> list:
        """Affordance of every sample, in order."""
        return [entry[2] for entry in self.entries]

    def __repr__(self) -> str:
        return f"AffordanceDataset({self.description}, {len(self)} samples, {len(self.clouds)} objects)"


def collate_samples(samples) -> dict:
    """Batch sample dicts: "points" [B, N, 3], "mask" [B, N], lists for the strings.

    Raises:
        ValueError: the clouds differ in point count (corrupted sets: use batch size 1).
    """
    if not samples:
        raise ValueError("collate_samples needs at least one sample")
    counts = sorted({int(sample["points"].shape[0]) for sample in samples})
    if len(counts) > 1:
        raise ValueError(f"clouds in one batch must share a point count, got {counts}; "
                         "use batch_size=1 for sets of varying size (corrupted drop/add sets)")
    batch = {"points": torch.stack([sample["points"] for sample in samples]),
             "mask": torch.stack([sample["mask"] for sample in samples])}
    for key in ("question", "object_class", "affordance", "shape_id"):
        batch[key] = [sample[key] for sample in samples]
    return batch


def _question_bank(root: Path, required: bool) -> QuestionBank:
    path = root / QUESTION_CSV
    if path.is_file():
        return QuestionBank(read_question_csv(path))
    if required:
        warnings.warn(f"{path} not found: using geal's built-in question templates", stacklevel=3)
    return QuestionBank()


def _normalized(points, where: str):
    try:
        return normalize_to_unit_sphere(points)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None


def detect_format(root) -> str:
    """"laso" or "piad", from the files in ``root``.

    Raises:
        FileNotFoundError: the folder is missing or holds neither format.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset folder not found: {root}")
    if laso.is_laso_folder(root):
        return "laso"
    if piad.is_piad_folder(root):
        return "piad"
    raise FileNotFoundError(f"{root} holds neither LASO files (anno_<split>.pkl, objects_<split>.pkl) "
                            "nor PIAD point files (Point_<Split>_<Class>_<k>.txt)")


def open_dataset(root, split: str, setting: str = "seen", training: bool = False, seed: int = 0):
    """Open one split of a LASO or PIAD folder (real or geal-synth) as a torch Dataset.

    Args:
        root: dataset folder; its format is detected from the files in it.
        split: train, val or test.
        setting: seen, or unseen (LASO: held-out pairs; PIAD: held-out classes; see geal.data.splits).
        training: draw Question1..14 at random (seeded by ``seed``, sample index and epoch);
            False asks Question0.
        seed: seed of the question draws.

    Returns:
        :class:`AffordanceDataset`.

    Raises:
        FileNotFoundError: missing folder or files. ValueError: malformed files, or no sample left.
    """
    root = Path(root)
    check_split(split)
    check_setting(setting)
    fmt = detect_format(root)
    if fmt == "laso":
        annotations, objects = laso.read_laso_split(root, split)
        questions = _question_bank(root, required=True)
        entries = [(a["shape_id"], a["object_class"], a["affordance"], a["mask"]) for a in annotations
                   if laso_keeps(a["object_class"], a["affordance"], split, setting)]
        used = {entry[0] for entry in entries}
        clouds = {shape_id: _normalized(points, f"{laso.objects_path(root, split)}: shape {shape_id!r}")
                  for shape_id, points in objects.items() if shape_id in used}
    else:
        files = piad.list_piad_files(root, split, setting)
        questions = _question_bank(root, required=False)
        clouds, entries = {}, []
        for path in tqdm(files, desc=f"reading PIAD {split}", unit="file", disable=len(files) < 200):
            record = piad.read_piad_file(path)
            if not piad_keeps(record["object_class"], split, setting):
                continue
            shape_id = record["shape_id"]
            if shape_id in clouds:  # PIAD ids repeat across classes; keep them unique per file
                shape_id = f"{shape_id}:{path.stem}"
            clouds[shape_id] = _normalized(record["points"], str(path))
            for column, affordance in enumerate(PIAD_AFFORDANCES):
                mask = np.ascontiguousarray(record["scores"][:, column])
                if mask.max() > 0.0:
                    entries.append((shape_id, record["object_class"], affordance, mask))
    description = f"{fmt} {root} split={split} setting={setting}"
    if not entries:
        raise ValueError(f"no samples in {description}")
    return AffordanceDataset(clouds, entries, questions, training=training, seed=seed,
                             description=description)
