"""geal.corrupt: the seven corruptions at five levels (SPEC §7) and the on-disk suites."""
import json
import math

import numpy as np
import pytest
import torch

from geal import corrupt as C
from geal.data import laso, piad
from geal.data.datasets import open_dataset
from geal.data.questions import template_questions, write_question_csv

N = 1024


def unit_cloud(n=N, seed=0):
    """A lumpy cloud normalised to the unit sphere (centroid 0, largest norm 1)."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * np.array([1.0, 0.6, 0.3])
    return C.normalize_unit_sphere(pts).astype(np.float32)


def index_labels(n=N):
    """Labels that remember each point's original index, so alignment can be checked."""
    return np.stack([np.arange(n, dtype=np.float32), np.full(n, 0.5, dtype=np.float32)], axis=1)


@pytest.mark.parametrize("kind", C.CORRUPTIONS)
@pytest.mark.parametrize("level", C.LEVELS)
def test_point_counts_and_label_alignment(kind, level):
    pts, lab = unit_cloud(), index_labels()
    out, out_lab = C.corrupt(pts, lab, kind, level, seed=7)
    assert out.dtype == np.float32 and out.shape[1] == 3 and np.isfinite(out).all()
    assert out_lab.shape == (len(out), 2)
    param = C.SEVERITY[kind][level - 1]
    expected = {
        "drop_global": N - round(N * param), "drop_local": N - param,
        "add_global": N + param, "add_local": N + param,
    }.get(kind, N)
    assert len(out) == expected
    if kind.startswith("drop"):
        # Dropped points take their labels along: each kept point is the original point of its label.
        idx = out_lab[:, 0].astype(int)
        assert len(np.unique(idx)) == len(idx)
        np.testing.assert_array_equal(out, pts[idx])
    if kind.startswith("add"):
        np.testing.assert_array_equal(out[:N], pts)  # originals untouched, in order
        np.testing.assert_array_equal(out_lab[:N], lab)
        assert (out_lab[N:] == 0).all()  # added points are labelled 0
        assert np.linalg.norm(out[N:], axis=1).max() <= 1 + 1e-6  # and stay in the unit sphere
    if kind in ("scale", "jitter", "rotate"):
        np.testing.assert_array_equal(out_lab, lab)


@pytest.mark.parametrize("level", C.LEVELS)
def test_jitter_standard_deviation(level):
    pts = unit_cloud()
    out, _ = C.corrupt(pts, None, "jitter", level, seed=1)
    noise = out.astype(np.float64) - pts
    sigma = C.SEVERITY["jitter"][level - 1]
    assert sigma == pytest.approx(0.01 * level)
    assert noise.std() == pytest.approx(sigma, rel=0.05)
    assert abs(noise.mean()) < 3 * sigma / math.sqrt(noise.size) * 2


def _euler_from_matrix(r):
    """Angles (a, b, c) of R = Rz(c) Ry(b) Rx(a)."""
    return np.array([math.atan2(r[2, 1], r[2, 2]), -math.asin(r[2, 0]), math.atan2(r[1, 0], r[0, 0])])


@pytest.mark.parametrize("level", C.LEVELS)
def test_rotation_angles_within_range(level):
    pts = unit_cloud().astype(np.float64)
    theta = C.SEVERITY["rotate"][level - 1]
    assert theta == pytest.approx([math.pi / 30, math.pi / 15, math.pi / 10, math.pi / 7.5, math.pi / 6][level - 1])
    largest = 0.0
    for seed in range(20):
        out, _ = C.corrupt(pts, None, "rotate", level, seed=seed)
        # Recover R from the two clouds (least squares; out = pts R^T), then its Euler angles.
        r_t, *_ = np.linalg.lstsq(pts, out.astype(np.float64), rcond=None)
        r = r_t.T
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-4)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-4)
        angles = _euler_from_matrix(r)
        np.testing.assert_allclose(C.euler_rotation(angles), r, atol=1e-4)
        assert np.abs(angles).max() <= theta + 1e-4
        largest = max(largest, np.abs(angles).max())
    assert largest > 0.5 * theta  # the draws actually use the range


@pytest.mark.parametrize("level", C.LEVELS)
def test_scale_is_renormalised_and_anisotropic(level):
    pts = unit_cloud().astype(np.float64)
    s = C.SEVERITY["scale"][level - 1]
    for seed in range(5):
        out, _ = C.corrupt(pts, None, "scale", level, seed=seed)
        out = out.astype(np.float64)
        np.testing.assert_allclose(out.mean(axis=0), 0, atol=1e-5)
        assert np.linalg.norm(out, axis=1).max() == pytest.approx(1.0, abs=1e-5)
        # Per-axis factor up to one common factor: the ratios of two axes lie in [1/S^2, S^2].
        factors = out.std(axis=0) / pts.std(axis=0)
        ratios = factors[:, None] / factors[None, :]
        assert ratios.max() <= s * s + 1e-4 and ratios.min() >= 1 / (s * s) - 1e-4
        assert ratios.max() > 1.001  # not a uniform scaling


def test_add_local_projects_with_norm_not_norm_squared():
    # Points on the unit sphere: about half of each added cluster falls outside and must land on
    # the sphere (|p| = 1); PointCloud-C's division by |p|^2 would leave them strictly inside.
    rng = np.random.default_rng(3)
    d = rng.normal(size=(N, 3))
    sphere = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    out, _ = C.corrupt(sphere, None, "add_local", 5, seed=0)
    added = np.linalg.norm(out[N:].astype(np.float64), axis=1)
    on_sphere = np.abs(added - 1) < 1e-5
    assert 0.2 < on_sphere.mean() < 0.8
    assert added.max() <= 1 + 1e-6
    # Clusters stay local: every added point lies near the cloud (sigma <= 0.125).
    dist = np.linalg.norm(out[N:, None, :] - sphere[None, ::4, :], axis=2).min(axis=1)
    assert dist.max() < 0.8


def test_add_global_fills_the_ball_uniformly():
    pts = unit_cloud()
    radii = []
    for seed in range(40):
        out, _ = C.corrupt(pts, None, "add_global", 5, seed=seed)
        radii.append(np.linalg.norm(out[N:], axis=1))
    radii = np.concatenate(radii)
    assert radii.max() <= 1.0
    # Uniform in the ball: P(r <= 0.5) = 1/8.
    assert (radii <= 0.5).mean() == pytest.approx(1 / 8, abs=0.04)


def test_drop_local_removes_compact_clusters():
    pts = unit_cloud()
    out, lab = C.corrupt(pts, index_labels(), "drop_local", 3, seed=11)
    dropped = np.setdiff1d(np.arange(N), lab[:, 0].astype(int))
    assert len(dropped) == 300
    # Dropped points lie in at most 8 compact groups: much closer to each other than random points.
    def mean_nn(sel):
        d = np.linalg.norm(pts[sel, None] - pts[None, sel], axis=2)
        np.fill_diagonal(d, np.inf)
        return d.min(axis=1).mean()
    random_sel = np.random.default_rng(0).choice(N, 300, replace=False)
    assert mean_nn(dropped) < mean_nn(random_sel)


@pytest.mark.parametrize("kind", C.CORRUPTIONS)
def test_deterministic_by_seed_and_torch_round_trip(kind):
    pts, lab = unit_cloud(), index_labels()
    a, la = C.corrupt(pts, lab, kind, 3, seed=5)
    b, lb = C.corrupt(pts, lab, kind, 3, seed=5)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(la, lb)
    c, _ = C.corrupt(pts, lab, kind, 3, seed=6)
    assert a.shape != c.shape or not np.array_equal(a, c)
    t, tl = C.corrupt(torch.from_numpy(pts), torch.from_numpy(lab), kind, 3, seed=5)
    assert isinstance(t, torch.Tensor) and isinstance(tl, torch.Tensor) and tl.dtype == torch.float32
    np.testing.assert_array_equal(t.numpy(), a)
    np.testing.assert_array_equal(tl.numpy(), la)


def test_one_dimensional_labels():
    pts = unit_cloud()
    out, lab = C.corrupt(pts, np.ones(N, dtype=np.float32), "add_global", 1)
    assert lab.shape == (N + 10,) and lab[:N].sum() == N and lab[N:].sum() == 0


@pytest.mark.parametrize(
    "points, kind, level, message",
    [
        (unit_cloud(), "blur", 1, "unknown corruption kind"),
        (unit_cloud(), "jitter", 0, "level must be an int in 1..5"),
        (unit_cloud(), "jitter", 6, "level must be an int in 1..5"),
        (unit_cloud(), "jitter", "2", "level must be an int in 1..5"),
        (np.zeros((0, 3), np.float32), "jitter", 1, "empty cloud"),
        (np.zeros((5, 2), np.float32), "jitter", 1, r"shape \[N, 3\]"),
        (np.array([[0, 0, 0], [np.nan, 0, 0]], np.float32), "jitter", 1, "NaN or Inf"),
        (unit_cloud() * 10, "jitter", 1, "unit sphere"),
        (unit_cloud(300), "drop_local", 3, "needs more than 300"),
    ],
)
def test_bad_input_raises_clear_errors(points, kind, level, message):
    with pytest.raises(ValueError, match=message):
        C.corrupt(points, None, kind, level)


def test_labels_must_match_points():
    with pytest.raises(ValueError, match="labels must have shape"):
        C.corrupt(unit_cloud(), np.zeros(N - 1), "jitter", 1)
    with pytest.raises(ValueError, match="seed"):
        C.corrupt(unit_cloud(), None, "jitter", 1, seed=-1)


# ---------------------------------------------------------------------------------------------
# Suites on disk.

PAIRS = [("mug", "grasp"), ("mug", "contain"), ("chair", "sit")]


def _mask(points, axis, sign):
    return (1 / (1 + np.exp(-sign * 8 * points[:, axis]))).astype(np.float32)


def make_laso(root, n=600):
    annotations, objects = [], {}
    for k, (cls, aff) in enumerate(PAIRS):
        shape_id = f"{cls}{k // 2}"
        if shape_id not in objects:
            objects[shape_id] = (unit_cloud(n, seed=k) * 3 + 5).astype(np.float32)  # not normalised on disk
        annotations.append({"shape_id": shape_id, "object_class": cls, "affordance": aff,
                            "mask": _mask(objects[shape_id] - 5, k % 3, 1 - 2 * (k % 2))})
    laso.write_laso_split(root, "test", annotations, objects)
    write_question_csv(root / "Affordance-Question.csv", {p: template_questions(*p) for p in PAIRS})
    return annotations, objects


def test_write_suite_laso_all_35_sets(tmp_path):
    src, out = tmp_path / "laso", tmp_path / "laso_c"
    annotations, objects = make_laso(src)
    manifest = C.write_suite(src, out, split="test", seed=3, progress=False)
    assert manifest["format"] == "laso" and manifest["seed"] == 3
    assert manifest["clean"] == {"objects": 2, "samples": 3}
    assert len(manifest["sets"]) == 35
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk == json.loads(json.dumps(manifest))
    for kind in C.CORRUPTIONS:
        for level in C.LEVELS:
            name = f"{kind}_{level}"
            entry = manifest["sets"][name]
            assert entry["samples"] == 3 and entry["objects"] == 2
            dataset = open_dataset(out / name, "test")
            assert len(dataset) == 3
            sample = dataset[0]
            param = C.SEVERITY[kind][level - 1]
            expected = {"drop_global": 600 - round(600 * param), "drop_local": 600 - param,
                        "add_global": 600 + param, "add_local": 600 + param}.get(kind, 600)
            assert sample["points"].shape == (expected, 3) and sample["mask"].shape == (expected,)
            assert entry["points_min"] == entry["points_max"] == expected
    # The same object keeps the same corrupted points for all its affordances.
    anno, objs = laso.read_laso_split(out / "add_local_2", "test")
    assert sorted(objs) == sorted(objects)
    mug = [a for a in anno if a["shape_id"] == "mug0"]
    assert len(mug) == 2 and all(len(a["mask"]) == len(objs["mug0"]) for a in mug)
    assert all((a["mask"][600:] == 0).all() for a in anno)


def test_write_suite_resumes_and_is_deterministic(tmp_path):
    src = tmp_path / "laso"
    make_laso(src)
    first = C.write_suite(src, tmp_path / "a", seed=1, kinds=("jitter", "drop_local"), levels=(2,), progress=False)
    stamp = (tmp_path / "a" / "jitter_2" / "objects_test.pkl").stat().st_mtime_ns
    again = C.write_suite(src, tmp_path / "a", seed=1, kinds=("jitter", "drop_local"), levels=(2,), progress=False)
    assert again["sets"] == first["sets"]
    assert (tmp_path / "a" / "jitter_2" / "objects_test.pkl").stat().st_mtime_ns == stamp  # skipped
    C.write_suite(src, tmp_path / "b", seed=1, kinds=("jitter",), levels=(2,), progress=False)
    _, a = laso.read_laso_split(tmp_path / "a" / "jitter_2", "test")
    _, b = laso.read_laso_split(tmp_path / "b" / "jitter_2", "test")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not list((tmp_path / "a").glob(".*.tmp"))


def test_write_suite_piad(tmp_path):
    src, out = tmp_path / "piad", tmp_path / "piad_c"
    for k, cls in enumerate(["Mug", "Bed"]):
        pts = unit_cloud(600, seed=k) * 2
        scores = np.zeros((600, 17), np.float32)
        scores[:, k] = _mask(pts, 0, 1)
        piad.write_piad_file(piad.piad_file_path(src, "test", cls, 1, "unseen" if cls == "Bed" else "seen"),
                             f"id{k}", cls, pts, scores)
    manifest = C.write_suite(src, out, kinds=("drop_global", "add_global"), levels=(1, 5), progress=False)
    assert manifest["format"] == "piad" and manifest["clean"] == {"objects": 1, "samples": 1}
    dataset = open_dataset(out / "add_global_5", "test")
    assert len(dataset) == 1 and dataset[0]["points"].shape == (650, 3)
    assert (out / "drop_global_1" / "Point" / "Test" / "Mug" / "Point_Test_Mug_1.txt").is_file()
    unseen = C.write_suite(src, tmp_path / "unseen_c", setting="unseen", kinds=("jitter",), levels=(1,),
                           progress=False)
    assert unseen["clean"]["objects"] == 1
    assert open_dataset(tmp_path / "unseen_c" / "jitter_1", "test")[0]["object_class"] == "bed"


def test_cli_corrupt_with_data(tmp_path, capsys):
    from geal.cli import main

    src, out = tmp_path / "laso", tmp_path / "out"
    make_laso(src)
    code = main(["corrupt", "--data", str(src), "--out", str(out), "--seed", "2", "--kinds", "add_local", "scale",
                 "--levels", "1", "4"])
    assert code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["sets"]) == ["add_local_1", "add_local_4", "scale_1", "scale_4"]
    assert manifest["sets"]["add_local_4"]["points_min"] == 1000
    assert "wrote 4 corrupted sets" in capsys.readouterr().out
    assert main(["corrupt", "--data", str(src), "--out", str(out), "--kinds", "blur"]) == 2
    assert "unknown corruption kind 'blur'" in capsys.readouterr().err
    assert main(["corrupt", "--data", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


def test_cli_corrupt_defaults_to_geal_synth(tmp_path):
    from geal.cli import main

    out = tmp_path / "synth_c"
    assert main(["corrupt", "--out", str(out), "--synth-objects", "40", "--kinds", "drop_global",
                 "--levels", "2"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["source"].startswith("geal-synth") and manifest["format"] == "laso"
    entry = manifest["sets"]["drop_global_2"]
    assert entry["samples"] == manifest["clean"]["samples"] > 0
    dataset = open_dataset(out / "drop_global_2", "test")
    assert len(dataset) == entry["samples"] and dataset[0]["points"].shape[0] == 2048 - 768
