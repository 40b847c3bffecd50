"""PIAD point files, LASO pickles and the question CSV: round trips and bad-input errors."""
import pickle

import numpy as np
import pytest

from geal.data import (LASO_AFFORDANCES, PIAD_AFFORDANCES, canonical_affordance, canonical_class,
                       read_laso_split, read_piad_file, read_question_csv, template_questions,
                       write_laso_split, write_piad_file, write_question_csv)
from geal.data.piad import list_piad_files, piad_file_path, write_index_file, write_piad_split


def _cloud(rng, count=64):
    return (rng.normal(size=(count, 3)) * [0.3, 0.5, 0.2] + [1.0, 2.0, -3.0]).astype(np.float32)


def test_names_and_canonical_spellings():
    assert PIAD_AFFORDANCES[:3] == ("grasp", "contain", "lift") and PIAD_AFFORDANCES[-1] == "stab"
    assert len(PIAD_AFFORDANCES) == 17 and len(LASO_AFFORDANCES) == 18
    assert set(LASO_AFFORDANCES) - set(PIAD_AFFORDANCES) == {"pull"}
    assert canonical_class("Bag") == canonical_class("bag") == "bag"
    assert canonical_class("TrashCan") == canonical_class("trash_can") == "trashcan"
    assert canonical_affordance("wrap_grasp") == canonical_affordance("WrapGrasp") == "wrapgrasp"
    with pytest.raises(ValueError, match="unknown object class 'spaceship'"):
        canonical_class("spaceship")
    with pytest.raises(ValueError, match="unknown affordance 'fly'"):
        canonical_affordance("fly")


def test_piad_file_round_trip_any_point_count(tmp_path):
    rng = np.random.default_rng(0)
    for count in (2048, 1500, 37):  # corrupted clouds have N != 2048
        points = _cloud(rng, count)
        scores = rng.uniform(size=(count, 17)).astype(np.float32)
        scores[:, 5:] = 0.0
        path = write_piad_file(tmp_path / f"Point_Test_TrashCan_{count}.txt", "4521", "trashcan", points, scores)
        record = read_piad_file(path)
        assert record["shape_id"] == "4521" and record["object_class"] == "trashcan"
        assert record["affordances"] == PIAD_AFFORDANCES
        assert record["points"].dtype == np.float32 and record["points"].shape == (count, 3)
        assert record["scores"].dtype == np.float32 and record["scores"].shape == (count, 17)
        np.testing.assert_allclose(record["points"], points, atol=1e-6)  # not normalised
        np.testing.assert_allclose(record["scores"], scores, atol=1e-5)
        first = path.read_text().splitlines()[0].split()
        assert first[:2] == ["4521", "TrashCan"] and len(first) == 22  # PIAD's own spelling and columns


def _write_lines(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def test_piad_bad_input_names_file_and_line(tmp_path):
    good = "7 Bag 0.1 0.2 0.3 " + " ".join(["0.5"] * 17)
    with pytest.raises(FileNotFoundError, match="Point_Test_Bag_9.txt"):
        read_piad_file(tmp_path / "Point_Test_Bag_9.txt")
    short = _write_lines(tmp_path / "short.txt", [good, good, "7 Bag 0.1 0.2 0.3 0.5"])
    with pytest.raises(ValueError, match=r"short\.txt:3: expected 22 columns"):
        read_piad_file(short)
    nan = _write_lines(tmp_path / "nan.txt", [good, "7 Bag nan 0.2 0.3 " + " ".join(["0.5"] * 17), good])
    with pytest.raises(ValueError, match=r"nan\.txt:2: NaN"):
        read_piad_file(nan)
    text = _write_lines(tmp_path / "text.txt", [good, good, "7 Bag 0.1 abc 0.3 " + " ".join(["0.5"] * 17)])
    with pytest.raises(ValueError, match=r"text\.txt:3: non-numeric"):
        read_piad_file(text)
    unknown = _write_lines(tmp_path / "unknown.txt", [good.replace("Bag", "Toaster")] * 3)
    with pytest.raises(ValueError, match=r"unknown\.txt:1: unknown object class 'Toaster'"):
        read_piad_file(unknown)
    mixed = _write_lines(tmp_path / "mixed.txt", [good, good.replace("Bag", "Mug")])
    with pytest.raises(ValueError, match=r"mixed\.txt:2: shape id/class"):
        read_piad_file(mixed)
    one = _write_lines(tmp_path / "one.txt", [good])
    with pytest.raises(ValueError, match=r"one\.txt: a point file needs at least 2 points, got 1"):
        read_piad_file(one)
    empty = _write_lines(tmp_path / "empty.txt", [])
    with pytest.raises(ValueError, match=r"empty\.txt: a point file needs at least 2 points, got 0"):
        read_piad_file(empty)
    extra = _write_lines(tmp_path / "extra.txt", [good, good + " 0.5", good.rsplit(" ", 1)[0]])
    with pytest.raises(ValueError, match=r"extra\.txt:2: expected 22 columns"):  # totals still 22 x 3
        read_piad_file(extra)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match=r"binary\.txt: not a text"):
        read_piad_file(binary)
    gap = _write_lines(tmp_path / "gap.txt", [good, "", "7 Bag inf 0.2 0.3 " + " ".join(["0.5"] * 17)])
    with pytest.raises(ValueError, match=r"gap\.txt:3: NaN or inf"):  # line numbers count blank lines
        read_piad_file(gap)
    big = _write_lines(tmp_path / "big.txt", [good, good.replace(" 0.5", " 1.5", 1)])
    with pytest.raises(ValueError, match=r"big\.txt:2: affordance score outside"):
        read_piad_file(big)


def test_piad_writer_rejects_bad_arrays_and_leaves_no_file(tmp_path):
    points = np.zeros((10, 3), np.float32)
    points[:, 0] = np.arange(10)
    scores = np.zeros((10, 17), np.float32)
    target = tmp_path / "Point_Test_Mug_1.txt"
    bad_points = points.copy()
    bad_points[4, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite coordinate .* point 4"):
        write_piad_file(target, "1", "Mug", bad_points, scores)
    with pytest.raises(ValueError, match=r"scores must have shape \[10, 17\]"):
        write_piad_file(target, "1", "Mug", points, scores[:, :16])
    with pytest.raises(ValueError, match="at least 2 points"):
        write_piad_file(target, "1", "Mug", points[:1], scores[:1])
    with pytest.raises(ValueError, match="unknown object class"):
        write_piad_file(target, "1", "Teapot", points, scores)
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_piad_layout_and_val_carved_from_train(tmp_path):
    rng = np.random.default_rng(1)
    records = [{"shape_id": str(k), "object_class": "Bag", "points": _cloud(rng, 8),
                "scores": np.full((8, 17), 0.2, np.float32)} for k in range(12)]
    paths = write_piad_split(tmp_path, "train", records, setting="seen")
    assert paths[0] == piad_file_path(tmp_path, "train", "bag", 1) == \
        tmp_path / "Seen" / "Point" / "Train" / "Bag" / "Point_Train_Bag_1.txt"
    # the release has no val split: every 10th training file becomes val, disjoint from train
    train, val = list_piad_files(tmp_path, "train"), list_piad_files(tmp_path, "val")
    assert len(train) + len(val) == 12 and len(val) == 2 and not set(train) & set(val)
    with pytest.raises(FileNotFoundError, match="Point_Test"):
        list_piad_files(tmp_path, "test")
    with pytest.warns(UserWarning, match="deriving PIAD-Unseen from Seen"):
        assert list_piad_files(tmp_path, "train", setting="unseen") == train  # filtered by class later
    with pytest.raises(ValueError, match="split must be one of"):
        list_piad_files(tmp_path, "dev")


def test_piad_list_files_define_the_split(tmp_path):
    rng = np.random.default_rng(4)
    records = [{"shape_id": str(k), "object_class": "Mug", "points": _cloud(rng, 8),
                "scores": np.full((8, 17), 0.3, np.float32)} for k in range(4)]
    paths = write_piad_split(tmp_path, "test", records)
    seen = tmp_path / "Seen"
    # the release's list files carry paths from its authors' machines: matched by file name
    (seen / "Point_Test.txt").write_text(f"Data/Seen/Point/Test/Mug/{paths[2].name}\n\n{paths[0].name}\n")
    assert list_piad_files(tmp_path, "test") == [paths[2], paths[0]]
    write_index_file(seen, "test", paths[1:])
    assert (seen / "Point_Test.txt").read_text().splitlines()[0] == "Point/Test/Mug/Point_Test_Mug_2.txt"
    assert list_piad_files(tmp_path, "test") == paths[1:]
    (seen / "Point_Test.txt").write_text("Point/Test/Mug/Point_Test_Mug_1.txt\nPoint_Test_Mug_9.txt\n")
    with pytest.raises(FileNotFoundError, match=r"Point_Test\.txt:2: point file Point_Test_Mug_9\.txt not found"):
        list_piad_files(tmp_path, "test")


def _laso_objects(rng, counts=(2048, 300)):
    objects = {f"shape{k}": _cloud(rng, n) for k, n in enumerate(counts)}
    annotations = [{"shape_id": "shape0", "object_class": "mug", "affordance": "grasp",
                    "mask": rng.uniform(size=counts[0]).astype(np.float32)},
                   {"shape_id": "shape0", "object_class": "mug", "affordance": "wrap_grasp",
                    "mask": rng.uniform(size=counts[0]).astype(np.float32)},
                   {"shape_id": "shape1", "object_class": "TrashCan", "affordance": "pull",
                    "mask": rng.uniform(size=counts[1]).astype(np.float32)}]
    return annotations, objects


def test_laso_round_trip(tmp_path):
    annotations, objects = _laso_objects(np.random.default_rng(2))
    write_laso_split(tmp_path, "val", annotations, objects)
    assert (tmp_path / "anno_val.pkl").is_file() and (tmp_path / "objects_val.pkl").is_file()
    with open(tmp_path / "anno_val.pkl", "rb") as handle:  # the real format's keys
        raw = pickle.load(handle)
    assert set(raw[0]) == {"shape_id", "class", "affordance", "mask"} and raw[0]["mask"].dtype == np.float32
    # spelled as the release spells them, so LASO's own loader reads these files
    assert [(e["class"], e["affordance"]) for e in raw] == [("mug", "grasp"), ("mug", "wrap_grasp"), ("trashcan", "pull")]
    read_annotations, read_objects = read_laso_split(tmp_path, "val")
    assert [(a["shape_id"], a["object_class"], a["affordance"]) for a in read_annotations] == [
        ("shape0", "mug", "grasp"), ("shape0", "mug", "wrapgrasp"), ("shape1", "trashcan", "pull")]
    for read, original in zip(read_annotations, annotations):
        np.testing.assert_array_equal(read["mask"], original["mask"])
    for shape_id, points in objects.items():
        assert read_objects[shape_id].dtype == np.float32
        np.testing.assert_array_equal(read_objects[shape_id], points)


def _dump(path, value):
    with open(path, "wb") as handle:
        pickle.dump(value, handle)


def test_laso_bad_input_names_file_and_entry(tmp_path):
    rng = np.random.default_rng(3)
    with pytest.raises(FileNotFoundError, match="objects_test.pkl"):
        read_laso_split(tmp_path, "test")
    points = _cloud(rng, 50)
    _dump(tmp_path / "objects_test.pkl", {"a": points})
    with pytest.raises(FileNotFoundError, match="anno_test.pkl"):
        read_laso_split(tmp_path, "test")
    cases = [
        ({"shape_id": "a", "class": "mug", "affordance": "grasp", "mask": np.zeros(49)}, r"entry 1: scores must have shape \[50\]"),
        ({"shape_id": "a", "class": "mug", "affordance": "juggle", "mask": np.zeros(50)}, "entry 1: unknown affordance 'juggle'"),
        ({"shape_id": "a", "class": "robot", "affordance": "grasp", "mask": np.zeros(50)}, "entry 1: unknown object class 'robot'"),
        ({"shape_id": "b", "class": "mug", "affordance": "grasp", "mask": np.zeros(50)}, "entry 1: shape_id 'b' is not in"),
        ({"shape_id": "a", "class": "mug", "mask": np.zeros(50)}, "entry 1: missing key.*affordance"),
        ({"shape_id": "a", "class": "mug", "affordance": "grasp", "mask": np.full(50, np.nan)}, "entry 1: scores contain NaN"),
    ]
    good = {"shape_id": "a", "class": "mug", "affordance": "grasp", "mask": np.zeros(50)}
    for bad, message in cases:
        _dump(tmp_path / "anno_test.pkl", [good, bad])
        with pytest.raises(ValueError, match=message) as error:
            read_laso_split(tmp_path, "test")
        assert "anno_test.pkl" in str(error.value)
    bad_points = points.copy()
    bad_points[7] = np.nan
    for cloud, message in ((bad_points, "shape 'a'.*point 7"), (points[:1], "shape 'a'.*at least 2 points"),
                           (points[:, :2], r"shape 'a'.*\[N, 3\]")):
        _dump(tmp_path / "objects_test.pkl", {"a": cloud})
        with pytest.raises(ValueError, match=message) as error:
            read_laso_split(tmp_path, "test")
        assert "objects_test.pkl" in str(error.value)
    (tmp_path / "anno_test.pkl").write_bytes(b"not a pickle")
    _dump(tmp_path / "objects_test.pkl", {"a": points})
    with pytest.raises(ValueError, match="anno_test.pkl: not a readable pickle"):
        read_laso_split(tmp_path, "test")


def test_question_csv_round_trip_and_errors(tmp_path):
    table = {("mug", "grasp"): template_questions("mug", "grasp"),
             ("trashcan", "wrapgrasp"): template_questions("TrashCan", "wrap_grasp")}
    path = write_question_csv(tmp_path / "Affordance-Question.csv", table)
    header = path.read_text().splitlines()[0].split(",")
    assert header == ["Object", "Affordance"] + [f"Question{k}" for k in range(15)]
    assert read_question_csv(path) == table
    assert "trashcan,wrap_grasp," in path.read_text()
    assert "trash can" in table[("trashcan", "wrapgrasp")][0]
    lines = path.read_text().splitlines()
    (tmp_path / "cols.csv").write_text("\n".join([lines[0], lines[1], "mug,grasp,only one"]) + "\n")
    with pytest.raises(ValueError, match=r"cols\.csv:3: expected 17 cells, got 3"):
        read_question_csv(tmp_path / "cols.csv")
    (tmp_path / "aff.csv").write_text("\n".join([lines[0], lines[1].replace("grasp", "levitate", 1)]) + "\n")
    with pytest.raises(ValueError, match=r"aff\.csv:2: unknown affordance 'levitate'"):
        read_question_csv(tmp_path / "aff.csv")
    (tmp_path / "head.csv").write_text("Object,Affordance,Question0\nmug,grasp,Where?\n")
    with pytest.raises(ValueError, match=r"head\.csv:1: missing column\(s\) Question1"):
        read_question_csv(tmp_path / "head.csv")
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        read_question_csv(tmp_path / "nope.csv")
