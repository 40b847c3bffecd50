"""Negative questions (geal.data.negatives): which affordances count as absent, and the added samples."""
import numpy as np
import pytest

from geal.data import LASO_UNSEEN_PAIRS, open_dataset
from geal.data.constants import LASO_AFFORDANCES
from geal.data.negatives import absent_affordances, add_negative_questions
from geal.data.synth import generate


@pytest.fixture(scope="module")
def laso_root(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("laso"), 46, seed=3, fmt="laso", progress=False)


def test_absent_affordances_exclude_trained_and_held_out_pairs():
    trained = {("earphone", "listen"), ("mug", "grasp")}
    absent = absent_affordances(trained, "earphone")
    assert "listen" not in absent  # trained
    assert "grasp" not in absent  # earphone/grasp is a held-out pair: the class does afford it
    assert "sit" in absent and "grasp" in absent_affordances(set(), "bed")
    assert set(absent) < set(LASO_AFFORDANCES)


def test_negatives_are_absent_pairs_with_zero_masks(laso_root):
    dataset = open_dataset(laso_root, "train", setting="unseen", training=True, seed=0)
    before = list(dataset.entries)
    trained = {(e[1], e[2]) for e in before}
    objects = {e[0] for e in before}
    added = add_negative_questions(dataset, 2, seed=0)
    assert added == 2 * len(objects) == len(dataset) - len(before)
    assert dataset.entries[:len(before)] == before  # the positives are untouched, in order
    negatives = dataset.entries[len(before):]
    per_object = {}
    for shape_id, object_class, affordance, mask in negatives:
        assert (object_class, affordance) not in trained
        assert (object_class, affordance) not in LASO_UNSEEN_PAIRS
        assert mask.dtype == np.float32 and mask.shape == (2048,) and not mask.any()
        per_object.setdefault(shape_id, []).append(affordance)
    assert all(len(set(a)) == 2 for a in per_object.values())  # drawn without replacement
    index = len(before)
    sample = dataset[index]
    assert sample["affordance"] == negatives[0][2] and float(sample["mask"].max()) == 0.0
    assert sample["question"]  # a question of that (class, affordance) pair


def test_negatives_are_reproducible_and_zero_adds_none(laso_root):
    draws = []
    for _ in range(2):
        dataset = open_dataset(laso_root, "train", setting="unseen", training=True, seed=0)
        add_negative_questions(dataset, 3, seed=7)
        draws.append([(e[0], e[2]) for e in dataset.entries])
    assert draws[0] == draws[1]
    dataset = open_dataset(laso_root, "train", setting="unseen", training=True, seed=0)
    n = len(dataset)
    assert add_negative_questions(dataset, 0, seed=7) == 0 and len(dataset) == n
    with pytest.raises(ValueError, match="per_object"):
        add_negative_questions(dataset, -1, seed=7)
    with pytest.raises(ValueError, match="per_object"):
        add_negative_questions(dataset, 1.5, seed=7)
