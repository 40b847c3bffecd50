"""Baselines that learn no shape and read no question, reported beside every GEAL table.

A GEAL figure means something only when it beats what a trivial rule scores on the same samples.
Each baseline is a predictor with the signature of :data:`geal.question_sensitivity.Predictor`:
``(points [B, N, 3], questions, object_classes, affordances) -> scores [B, N]`` in [0, 1].

- ``random``: uniform noise, seeded by the cloud's content (the same sample always gets the same
  draw). AUC 50 by construction; its aIoU/SIM/MAE show what the metrics give for no information.
- ``height``: the point's height (y, the up axis of PIAD, LASO and geal-synth) rescaled to [0, 1]
  within its cloud. No learning, no question: "higher is more likely".
- ``class_height_prior``: fitted on the training split, knows the object class but not the question:
  the mean training label of the class (over all its affordances) as a function of the normalised
  height, in 20 bins. A class never seen in training falls back to the profile over every class.
- ``height_profile_prior``: fitted on the training split, knows the question's affordance but no
  shape: the mean training label of that affordance as a function of the normalised height, in 20
  bins. An affordance never seen in training falls back to the profile over every affordance.
"""
from __future__ import annotations

import hashlib
from collections import defaultdict

import numpy as np
import torch

HEIGHT_AXIS = 1  # y up (SPEC §3: PIAD and LASO clouds are y-up; geal-synth is built y-up)
PROFILE_BINS = 20
BASELINES = ("random", "height", "class_height_prior", "height_profile_prior")


def normalized_height(points: torch.Tensor) -> torch.Tensor:
    """Each point's height rescaled to [0, 1] within its cloud.

    Args:
        points: Tensor  # [B, N, 3]

    Returns:
        Tensor  # [B, N] float32 (0.5 everywhere for a flat cloud)
    """
    y = points[..., HEIGHT_AXIS].double()
    low, high = y.min(dim=1, keepdim=True).values, y.max(dim=1, keepdim=True).values
    span = high - low
    height = torch.where(span > 1e-12, (y - low) / span.clamp_min(1e-12), torch.full_like(y, 0.5))
    return height.float()


def _bins(height: torch.Tensor) -> torch.Tensor:
    return (height * PROFILE_BINS).long().clamp_(0, PROFILE_BINS - 1)


class RandomBaseline:
    """Uniform scores seeded by each cloud's bytes (deterministic per sample)."""

    name = "random"

    def __call__(self, points, questions, object_classes, affordances):
        out = []
        for b in range(points.shape[0]):
            cloud = points[b].detach().cpu().contiguous().numpy()
            key = hashlib.sha256(cloud.tobytes() + str(affordances[b]).encode()).digest()[:8]
            rng = np.random.default_rng(int.from_bytes(key, "little"))
            out.append(torch.from_numpy(rng.random(points.shape[1], dtype=np.float32)))
        return torch.stack(out)


class HeightBaseline:
    """Score = the point's normalised height."""

    name = "height"

    def __call__(self, points, questions, object_classes, affordances):
        return normalized_height(points)


class HeightProfilePrior:
    """Mean training label per height bin, keyed by the affordance or by the object class.

    Args:
        key: "affordance" (the height-profile prior) or "object_class" (the class-height prior).
    """

    def __init__(self, key: str = "affordance"):
        if key not in ("affordance", "object_class"):
            raise ValueError(f"key must be 'affordance' or 'object_class', got {key!r}")
        self.key = key
        self.name = "height_profile_prior" if key == "affordance" else "class_height_prior"
        self.profiles: dict = {}
        self.fallback = None

    def fit(self, dataset) -> "HeightProfilePrior":
        """Fit the profiles on a training dataset (geal.data contract: points, mask, affordance,
        object_class per sample).

        Raises:
            ValueError: the dataset is empty.
        """
        if len(dataset) == 0:
            raise ValueError("HeightProfilePrior.fit needs a non-empty training dataset")
        sums = defaultdict(lambda: np.zeros(PROFILE_BINS))
        counts = defaultdict(lambda: np.zeros(PROFILE_BINS))
        for index in range(len(dataset)):
            sample = dataset[index]
            bins = _bins(normalized_height(sample["points"][None]))[0].numpy()
            mask = sample["mask"].numpy().astype(np.float64)
            for key in (sample[self.key], None):  # None: the profile over every key
                np.add.at(sums[key], bins, mask)
                np.add.at(counts[key], bins, 1.0)
        table = {key: np.where(counts[key] > 0, sums[key] / np.maximum(counts[key], 1.0), 0.0) for key in sums}
        self.fallback = torch.from_numpy(table.pop(None)).float()
        self.profiles = {key: torch.from_numpy(value).float() for key, value in table.items()}
        return self

    def __call__(self, points, questions, object_classes, affordances):
        if self.fallback is None:
            raise RuntimeError(f"{self.name}: call fit(train_dataset) first")
        keys = affordances if self.key == "affordance" else object_classes
        bins = _bins(normalized_height(points))
        return torch.stack([self.profiles.get(k, self.fallback)[bins[b]] for b, k in enumerate(keys)])


def fitted_baselines(train_dataset) -> dict:
    """{name: predictor} of every baseline, the priors fitted on ``train_dataset``."""
    return {
        "random": RandomBaseline(),
        "height": HeightBaseline(),
        "class_height_prior": HeightProfilePrior("object_class").fit(train_dataset),
        "height_profile_prior": HeightProfilePrior("affordance").fit(train_dataset),
    }
