"""open_dataset / collate_samples: the sample contract, format detection, splits, question rules."""
import functools

import numpy as np
import pytest
import torch

from geal.data import (LASO_UNSEEN_PAIRS, PIAD_UNSEEN_CLASSES, collate_samples, detect_format,
                       open_dataset, read_question_csv, write_laso_split)
from geal.data.synth import generate

NUM_OBJECTS = 53  # two instances of each of the 23 classes (train, test), a third (val) of the first seven


@functools.lru_cache(maxsize=None)
def cached(root, split, setting="seen"):
    """An evaluation dataset of a fixture folder, read once (reading is the slow part); only for
    tests that neither change the folder nor the dataset."""
    return open_dataset(root, split, setting)


@pytest.fixture(scope="module")
def laso_root(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("laso"), NUM_OBJECTS, seed=5, fmt="laso", progress=False)


@pytest.fixture(scope="module")
def piad_root(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("piad"), NUM_OBJECTS, seed=5, fmt="piad", progress=False)


def test_sample_contract(laso_root, piad_root):
    for root in (laso_root, piad_root):
        dataset = cached(root, "train")
        sample = dataset[0]
        assert set(sample) == {"points", "mask", "question", "object_class", "affordance", "shape_id"}
        points, mask = sample["points"], sample["mask"]
        assert points.dtype == torch.float32 and points.shape == (2048, 3)
        assert mask.dtype == torch.float32 and mask.shape == (2048,)
        assert 0.0 <= float(mask.min()) and float(mask.max()) <= 1.0 and float(mask.max()) > 0.0
        # unit sphere: centroid at the origin, largest norm 1
        assert torch.allclose(points.mean(dim=0), torch.zeros(3), atol=1e-5)
        assert float(points.norm(dim=1).max()) == pytest.approx(1.0, abs=1e-5)
        assert all(isinstance(sample[k], str) and sample[k] for k in ("question", "object_class",
                                                                      "affordance", "shape_id"))
        assert sample["object_class"] == sample["object_class"].lower()
        original_points, original_mask = points.clone(), mask.clone()
        points.mul_(0.0)  # editing a sample in place leaves the dataset intact
        mask.fill_(0.5)
        assert torch.equal(dataset[0]["points"], original_points) and torch.equal(dataset[0]["mask"], original_mask)


def test_laso_and_piad_copies_give_the_same_samples(laso_root, piad_root):
    assert detect_format(laso_root) == "laso" and detect_format(piad_root) == "piad"
    for split in ("train", "val", "test"):
        laso, piad = cached(laso_root, split), cached(piad_root, split)
        key = lambda d: {(s[0], s[1], s[2]): s[3] for s in d.entries}  # noqa: E731
        laso_entries, piad_entries = key(laso), key(piad)
        assert set(laso_entries) == set(piad_entries)
        for pair, mask in laso_entries.items():
            np.testing.assert_allclose(piad_entries[pair], mask, atol=1e-5)
            # PIAD text keeps 6 decimals of metres: ~1e-5 of a 10 cm object's radius
            np.testing.assert_allclose(piad.clouds[pair[0]], laso.clouds[pair[0]], atol=1e-4)


def test_collate(laso_root):
    dataset = cached(laso_root, "test")
    batch = collate_samples([dataset[i] for i in range(4)])
    assert batch["points"].shape == (4, 2048, 3) and batch["mask"].shape == (4, 2048)
    assert batch["question"] == [dataset[i]["question"] for i in range(4)]
    assert len(batch["shape_id"]) == len(batch["object_class"]) == len(batch["affordance"]) == 4
    short = dict(dataset[0], points=dataset[0]["points"][:100], mask=dataset[0]["mask"][:100])
    with pytest.raises(ValueError, match="batch_size=1"):
        collate_samples([dataset[1], short])
    loader = torch.utils.data.DataLoader(dataset, batch_size=3, collate_fn=collate_samples)
    assert next(iter(loader))["points"].shape == (3, 2048, 3)


def test_question_rules(laso_root):
    table = read_question_csv(laso_root / "Affordance-Question.csv")
    evaluation = cached(laso_root, "train")
    training = open_dataset(laso_root, "train", training=True, seed=1)
    drawn = set()
    for index in range(len(training)):
        pair = (training.entries[index][1], training.entries[index][2])
        assert evaluation[index]["question"] == table[pair][0]  # evaluation: Question0
        question = training[index]["question"]
        assert question in table[pair][1:]  # training: Question1..14, never Question0
        assert question == training[index]["question"]  # seeded per sample: repeatable
        drawn.add(table[pair].index(question))
    assert len(drawn) >= 5  # actually random over the 14
    same_seed = open_dataset(laso_root, "train", training=True, seed=1)
    other_seed = open_dataset(laso_root, "train", training=True, seed=2)
    questions = [training[i]["question"] for i in range(len(training))]
    assert questions == [same_seed[i]["question"] for i in range(len(training))]
    assert questions != [other_seed[i]["question"] for i in range(len(training))]
    training.set_epoch(1)
    assert questions != [training[i]["question"] for i in range(len(training))]


def test_piad_questions_reuse_the_pair_questions(piad_root):
    table = read_question_csv(piad_root / "Affordance-Question.csv")
    dataset = open_dataset(piad_root, "test")
    for index in range(len(dataset)):
        sample = dataset[index]
        assert sample["question"] == table[(sample["object_class"], sample["affordance"])][0]
    # without a CSV, the built-in templates of the same pair are used
    (piad_root / "Affordance-Question.csv").rename(piad_root / "moved.csv")
    try:
        sample = open_dataset(piad_root, "test")[0]
        assert sample["question"] == table[(sample["object_class"], sample["affordance"])][0]
    finally:
        (piad_root / "moved.csv").rename(piad_root / "Affordance-Question.csv")


def _pairs(dataset):
    return {(entry[1], entry[2]) for entry in dataset.entries}


def test_laso_unseen_split(laso_root):
    seen_test = cached(laso_root, "test")
    for split in ("train", "val"):
        pairs = _pairs(cached(laso_root, split, "unseen"))
        assert pairs and not pairs & LASO_UNSEEN_PAIRS
        assert _pairs(cached(laso_root, split)) & LASO_UNSEEN_PAIRS  # only the filter removed them
    unseen_test = cached(laso_root, "test", "unseen")
    assert _pairs(unseen_test) <= LASO_UNSEEN_PAIRS
    assert len(unseen_test) == sum((e[1], e[2]) in LASO_UNSEEN_PAIRS for e in seen_test.entries)


def test_piad_unseen_split(piad_root):
    for split in ("train", "val"):
        classes = set(cached(piad_root, split, "unseen").object_classes)
        assert classes and not classes & set(PIAD_UNSEEN_CLASSES)
    test_classes = set(cached(piad_root, "test", "unseen").object_classes)
    assert test_classes and test_classes <= set(PIAD_UNSEEN_CLASSES)


def test_instances_disjoint_across_splits(laso_root, piad_root):
    for root in (laso_root, piad_root):
        ids = {split: set(cached(root, split).clouds) for split in ("train", "val", "test")}
        assert ids["train"] and ids["val"] and ids["test"]
        assert not ids["train"] & ids["val"] and not ids["train"] & ids["test"] and not ids["val"] & ids["test"]


@pytest.mark.filterwarnings("ignore:.*built-in question templates")
def test_variable_point_counts_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    objects = {"a": rng.normal(size=(700, 3)) * 5 + 3, "b": rng.normal(size=(1234, 3))}
    annotations = [{"shape_id": "a", "object_class": "Bag", "affordance": "grasp", "mask": rng.uniform(size=700)},
                   {"shape_id": "b", "object_class": "bag", "affordance": "lift", "mask": rng.uniform(size=1234)}]
    write_laso_split(tmp_path, "test", annotations, objects)
    with pytest.warns(UserWarning, match="built-in question templates"):
        dataset = open_dataset(tmp_path, "test")
    assert [dataset[i]["points"].shape[0] for i in range(2)] == [700, 1234]
    assert float(dataset[0]["points"].norm(dim=1).max()) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(FileNotFoundError, match="_train.pkl"):
        open_dataset(tmp_path, "train")
    with pytest.raises(ValueError, match="setting must be one of"):
        open_dataset(tmp_path, "test", setting="zero-shot")
    with pytest.raises(ValueError, match="no samples"):  # neither pair is held out
        open_dataset(tmp_path, "test", setting="unseen")
    with pytest.raises(IndexError):
        dataset[2]
    with pytest.raises(FileNotFoundError, match="neither LASO files"):
        open_dataset(_empty(tmp_path), "test")
    with pytest.raises(FileNotFoundError, match="dataset folder not found"):
        open_dataset(tmp_path / "missing", "test")
    flat = {"a": np.ones((700, 3)), "b": objects["b"]}  # all points of "a" coincide
    write_laso_split(tmp_path / "flat", "test", annotations, flat)
    with pytest.raises(ValueError, match="objects_test.pkl: shape 'a': cannot normalise"):
        open_dataset(tmp_path / "flat", "test")


def _empty(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    return folder
