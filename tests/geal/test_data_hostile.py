"""Hostile and malformed data files: LASO pickles that try to run code, ragged arrays, question
CSVs with bad bytes or a byte-order mark. Every failure names the file."""
import os
import pickle

import numpy as np
import pytest

from geal.data import read_laso_split
from geal.data.laso import UnsafePickleError
from geal.data.questions import read_question_csv, template_questions, write_question_csv


class _CreatesFile:
    """Unpickling this calls os.system, which would create ``path``."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return os.system, (f"touch {self.path}",)


class _Evaluates:
    """Unpickling this calls builtins.exec on a string that would create ``path``."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return exec, (f"open({self.path!r}, 'w').close()",)


def _dump(path, value, protocol=pickle.HIGHEST_PROTOCOL):
    with open(path, "wb") as handle:
        pickle.dump(value, handle, protocol=protocol)


def _good_split(root, points=50):
    cloud = np.random.default_rng(0).normal(size=(points, 3)).astype(np.float32)
    _dump(root / "objects_test.pkl", {"a": cloud})
    _dump(root / "anno_test.pkl", [{"shape_id": "a", "class": "mug", "affordance": "grasp",
                                    "mask": np.zeros(points, np.float32)}])
    return cloud


@pytest.mark.parametrize("payload", [_CreatesFile, _Evaluates])
@pytest.mark.parametrize("which", ["objects_test.pkl", "anno_test.pkl"])
def test_a_pickle_that_would_run_code_is_refused_and_runs_nothing(tmp_path, payload, which):
    data = tmp_path / "laso"
    data.mkdir()
    _good_split(data)
    marker = tmp_path / "pwned"
    # the payload sits inside an otherwise valid structure, as it would in a crafted release
    if which == "objects_test.pkl":
        value = {"a": np.zeros((50, 3), np.float32), "b": payload(marker)}
    else:
        value = [{"shape_id": "a", "class": "mug", "affordance": "grasp", "mask": payload(marker)}]
    _dump(data / which, value)
    with pytest.raises(UnsafePickleError, match=rf"{which}: refused to load this pickle: it asks for "
                                                rf"(posix|os|builtins)\.(system|exec)") as error:
        read_laso_split(data, "test")
    assert isinstance(error.value, ValueError)  # the CLI prints ValueErrors without a traceback
    assert not marker.exists(), "the pickle's code ran"


def test_the_payload_really_creates_the_file_under_plain_pickle(tmp_path):
    # the control: the same bytes do run code under pickle.load, so the test above means something
    marker = tmp_path / "pwned"
    pickle.loads(pickle.dumps(_Evaluates(marker)))
    assert marker.exists()


def test_numpy_arrays_scalars_and_builtin_containers_still_load(tmp_path):
    data = tmp_path / "laso"
    data.mkdir()
    cloud = np.random.default_rng(1).normal(size=(40, 3)).astype(np.float32)
    for protocol in (2, 4, 5):
        _dump(data / "objects_test.pkl", {"a": cloud, "b": cloud.astype(np.float64)}, protocol)
        mask = [np.float32(0.5)] * 40  # a list of numpy scalars
        _dump(data / "anno_test.pkl", ({"shape_id": "a", "class": "mug", "affordance": "grasp", "mask": mask},
                                       {"shape_id": "b", "class": "mug", "affordance": "grasp",
                                        "mask": np.linspace(0, 1, 40)}), protocol)
        annotations, objects = read_laso_split(data, "test")
        np.testing.assert_array_equal(objects["a"], cloud)
        assert annotations[0]["mask"].tolist() == [0.5] * 40
        assert annotations[1]["mask"].dtype == np.float32


def test_pickles_written_by_numpy_1_load(tmp_path):
    # numpy 1.x names its reconstructor numpy.core.multiarray; numpy 2 numpy._core.multiarray
    data = tmp_path / "laso"
    data.mkdir()
    cloud = _good_split(data)
    raw = pickle.dumps({"a": cloud}, protocol=2)
    old = raw.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    assert old != raw
    (data / "objects_test.pkl").write_bytes(old)
    _, objects = read_laso_split(data, "test")
    np.testing.assert_array_equal(objects["a"], cloud)


def test_ragged_laso_arrays_name_the_file_and_entry(tmp_path):
    data = tmp_path / "laso"
    data.mkdir()
    _good_split(data, points=3)
    _dump(data / "objects_test.pkl", {"a": [[0.0, 0.0, 0.0], [1.0, 2.0], [1.0, 1.0, 1.0]]})
    with pytest.raises(ValueError, match=r"objects_test\.pkl: shape 'a': expected a numeric array, got ragged"):
        read_laso_split(data, "test")
    _good_split(data, points=3)
    _dump(data / "anno_test.pkl", [{"shape_id": "a", "class": "mug", "affordance": "grasp",
                                    "mask": [0.0, [1.0, 0.5], 0.0]}])
    with pytest.raises(ValueError, match=r"anno_test\.pkl: entry 0: mask: expected a numeric array, got ragged"):
        read_laso_split(data, "test")


def _question_rows():
    return {("mug", "grasp"): template_questions("mug", "grasp")}


def test_question_csv_with_a_bom_reads(tmp_path):
    path = write_question_csv(tmp_path / "q.csv", _question_rows())
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert read_question_csv(path) == _question_rows()


def test_question_csv_with_bad_bytes_names_the_file_and_line(tmp_path):
    path = write_question_csv(tmp_path / "q.csv", _question_rows())
    lines = path.read_bytes().split(b"\n")
    lines[1] = lines[1].replace(b"grasp this", b"grasp \xff\xfe this", 1)
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match=r"q\.csv:2: not UTF-8 text \(byte 0xff"):
        read_question_csv(path)
