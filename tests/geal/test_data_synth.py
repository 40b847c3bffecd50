"""geal-synth: coverage, non-trivial soft labels on the right parts, determinism, the CLI."""
import pickle

import numpy as np
import pytest

from geal.cli import main
from geal.data import LASO_UNSEEN_PAIRS, OBJECT_CLASSES, PIAD_AFFORDANCES, PIAD_UNSEEN_CLASSES, open_dataset
from geal.data.synth import AFFORDANCE_PARTS, SYNTH_CLASSES, generate, make_object, object_split, synth_pairs
from geal.data.synth.generate import piad_number
from geal.data.synth.labels import soft_scores


def test_coverage():
    assert len(SYNTH_CLASSES) >= 12 and set(SYNTH_CLASSES) <= set(OBJECT_CLASSES)
    pairs = synth_pairs()
    assert len(pairs) >= 30 and len(set(pairs)) == len(pairs)
    assert len({affordance for _, affordance in pairs}) >= 14
    assert {affordance for _, affordance in pairs} <= set(PIAD_AFFORDANCES)
    # the unseen settings have something to test on
    assert len(LASO_UNSEEN_PAIRS & set(pairs)) >= 10
    assert len(set(PIAD_UNSEEN_CLASSES) & set(SYNTH_CLASSES)) >= 4


@pytest.fixture(scope="module")
def one_of_each():
    return [make_object(index, seed=11) for index in range(len(SYNTH_CLASSES))]


def test_labels_are_soft_and_non_trivial(one_of_each):
    for obj in one_of_each:
        assert obj["points"].shape == (2048, 3) and obj["points"].dtype == np.float32
        assert set(obj["masks"]) == set(AFFORDANCE_PARTS[obj["object_class"]])
        for affordance, mask in obj["masks"].items():
            where = f"{obj['object_class']}/{affordance}"
            assert mask.shape == (2048,) and mask.dtype == np.float32
            assert 0.0 <= mask.min() and mask.max() == 1.0, where
            positive = float((mask >= 0.5).mean())
            assert 0.004 <= positive <= 0.9, f"{where}: positive fraction {positive}"
            soft = float(((mask > 0.05) & (mask < 0.95)).mean())
            assert soft > 0.002, f"{where}: labels should fall off smoothly, not be binary"


def test_affordances_sit_on_their_parts(one_of_each):
    for obj in one_of_each:
        names = np.array(obj["part_names"])[obj["point_part"]]
        for affordance, mask in obj["masks"].items():
            parts = AFFORDANCE_PARTS[obj["object_class"]][affordance]
            on = np.isin(names, parts)
            assert on.any() and (mask[on] == 1.0).all()
            # points far from the parts get nothing
            assert mask[~on].mean() < 0.5
        masks = list(obj["masks"].items())
        for i in range(len(masks)):
            for j in range(i + 1, len(masks)):
                a, b = masks[i][1] >= 0.5, masks[j][1] >= 0.5
                iou = (a & b).sum() / max((a | b).sum(), 1)
                assert iou < 0.6, f"{obj['object_class']}: {masks[i][0]} and {masks[j][0]} overlap (IoU {iou:.2f})"


def test_labels_do_not_leak_through_thin_walls(one_of_each):
    mug = next(obj for obj in one_of_each if obj["object_class"] == "mug")
    names = np.array(mug["part_names"])[mug["point_part"]]
    # the outside wall is 3-6 mm from the inside, far less than the label fall-off, yet no point of
    # one side is positive (>= 0.5) for the other side's affordance
    for affordance, other_side in (("contain", "body"), ("wrapgrasp", "interior")):
        leaked = mug["masks"][affordance][names == other_side]
        assert leaked.max() < 0.5 and leaked.mean() < 0.05, affordance


def test_soft_scores_fall_off_with_distance():
    points = np.stack([np.linspace(0.0, 1.0, 101), np.zeros(101), np.zeros(101)], axis=1)
    normals = np.tile([0.0, 1.0, 0.0], (101, 1))
    part = (np.arange(101) < 10).astype(int)  # the first ten points (x < 0.1) are the part
    scores = soft_scores(points, normals, ["rest", "handle"], part, ("handle",), sigma_fraction=0.1)
    assert (scores[:10] == 1.0).all()
    assert np.all(np.diff(scores[9:]) <= 0) and scores[-1] == 0.0
    sigma = 0.1 * 0.5  # radius of the cloud is 0.5 (centroid at x = 0.5)
    np.testing.assert_allclose(scores[14], np.exp(-0.05 ** 2 / (2 * sigma ** 2)), rtol=1e-5)
    with pytest.raises(ValueError, match="no sampled point lies on parts"):
        soft_scores(points, normals, ["rest", "handle"], part, ("lid",))


def test_objects_are_y_up(one_of_each):
    for obj in one_of_each:
        if obj["object_class"] in ("knife", "scissors", "keyboard"):
            continue  # lie flat
        assert obj["points"][:, 1].min() > -0.02, obj["object_class"]  # standing on y = 0
    for name in ("bottle", "chair", "door", "vase"):
        obj = next(o for o in one_of_each if o["object_class"] == name)
        extent = np.ptp(obj["points"], axis=0)
        assert extent[1] > extent[0] and extent[1] > extent[2], name  # tall things are tall along y
    chair = next(o for o in one_of_each if o["object_class"] == "chair")
    seat = chair["points"][chair["masks"]["sit"] == 1.0]
    back = chair["points"][chair["masks"]["support"] == 1.0]
    assert back[:, 1].mean() > seat[:, 1].mean()


def test_determinism_by_seed():
    a, b, c = make_object(3, seed=7), make_object(3, seed=7), make_object(3, seed=8)
    np.testing.assert_array_equal(a["points"], b["points"])
    for affordance in a["masks"]:
        np.testing.assert_array_equal(a["masks"][affordance], b["masks"][affordance])
    assert not np.allclose(a["points"], c["points"])


def test_generate_is_deterministic_and_split_by_instance(tmp_path):
    first, second = generate(tmp_path / "a", 24, seed=4, progress=False), generate(tmp_path / "b", 24, seed=4, progress=False)
    for split in ("train", "val", "test"):
        for name in (f"anno_{split}.pkl", f"objects_{split}.pkl"):
            with open(first / name, "rb") as x, open(second / name, "rb") as y:
                left, right = pickle.load(x), pickle.load(y)
            if isinstance(left, dict):
                assert left.keys() == right.keys()
                assert all(np.array_equal(left[k], right[k]) for k in left)
            else:
                assert [e["shape_id"] for e in left] == [e["shape_id"] for e in right]
                assert all(np.array_equal(p["mask"], q["mask"]) for p, q in zip(left, right))
    # 7 : 1 : 2 by instance, and the first three instances of a class cover all splits
    cycle = [object_split(i * len(SYNTH_CLASSES)) for i in range(10)]
    assert cycle.count("train") == 7 and cycle.count("val") == 1 and cycle.count("test") == 2
    assert set(cycle[:3]) == {"train", "val", "test"}
    # worker processes change nothing
    parallel = generate(tmp_path / "p", 24, seed=4, progress=False, workers=2)
    for name in ("anno_test.pkl", "objects_test.pkl", "anno_train.pkl"):
        assert (parallel / name).read_bytes() == (first / name).read_bytes()
    # a smaller run into the same folder replaces the old one; a foreign folder is refused
    generate(first, 5, seed=4, progress=False)
    assert len(open_dataset(first, "train").clouds) == 5
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        generate(tmp_path / "foreign", 3, progress=False)
    with pytest.raises(ValueError, match="fmt must be one of"):
        generate(tmp_path / "c", 3, fmt="ply")
    with pytest.raises(ValueError, match="num_objects must be >= 1"):
        generate(tmp_path / "c", 0)


def test_piad_numbering_matches_sequential_order():
    seen = {}
    for index in range(200):
        key = (SYNTH_CLASSES[index % len(SYNTH_CLASSES)], object_split(index))
        seen[key] = seen.get(key, 0) + 1
        assert piad_number(index) == seen[key]


def test_cli_synth_and_info(tmp_path, capsys):
    assert main(["data", "synth", "--out", str(tmp_path / "piad"), "--objects", "20", "--seed", "2",
                 "--format", "piad", "--no-progress", "--workers", "2"]) == 0
    assert sorted(p.name for p in (tmp_path / "piad").iterdir()) == ["Affordance-Question.csv", "Seen",
                                                                      "Unseen", "geal_synth.json"]
    assert len(open_dataset(tmp_path / "piad", "train")) > 0
    assert main(["data", "info", str(tmp_path / "piad"), "--setting", "seen"]) == 0
    out = capsys.readouterr().out
    assert "piad format" in out and "[seen / train]" in out and "per affordance:" in out
    png = tmp_path / "preview.png"
    assert main(["data", "preview", str(tmp_path / "piad"), "--out", str(png), "--split", "train", "--count", "3"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert main(["data", "info", str(tmp_path / "nothing")]) == 2
    assert "dataset folder not found" in capsys.readouterr().err


def test_trained_part_analogues_of_held_out_pairs():
    from geal.data.synth import trained_part_analogues
    # mug/grasp is the handle; knife and bag train "grasp" on a handle, scissors/grasp is held out too
    assert trained_part_analogues("mug", "grasp") == ["bag", "knife"]
    assert trained_part_analogues("mug", "grasp", held_out=set()) == ["bag", "knife", "scissors"]
    assert trained_part_analogues("hat", "grasp") == []  # the brim: no trained "grasp" is a brim
    assert trained_part_analogues("keyboard", "press") == ["laptop"]
    assert trained_part_analogues("chair", "support") == []  # the backrest; the table's top is trained
    assert "mug" not in trained_part_analogues("bowl", "contain")  # mug/contain is held out
    # one role under two names: the door's "handle" and the appliances' "door_handle"/"drawer_handle"
    assert trained_part_analogues("door", "open") == ["dishwasher", "refrigerator", "storagefurniture"]
    assert trained_part_analogues("display", "display") == ["clock"]  # screen and dial: a display face
    with pytest.raises(KeyError, match="not a geal-synth pair"):
        trained_part_analogues("mug", "cut")
