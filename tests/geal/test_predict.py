"""geal predict: reading meshes / clouds (geal.pointcloud_io), prediction (geal.predict) and the CLI.

Meshes are generated with trimesh and exported to every supported format in tmp_path; the model is a
tiny untrained GEAL checkpoint written with geal.checkpoint (real modules, real weights files).
"""
import numpy as np
import pytest
import torch
import trimesh

from geal.cli import main
from geal.pointcloud_io import MAX_POINTS, load_object, write_scores
from geal.predict import spread_scores, working_indices

MESH_FORMATS = ("ply", "obj", "stl", "glb")


def _mug_like_mesh():
    """A cylinder with a box handle: an object of no dataset class, with an asymmetric part."""
    body = trimesh.creation.cylinder(radius=0.4, height=1.0, sections=24)
    handle = trimesh.creation.box(extents=(0.15, 0.5, 0.1))
    handle.apply_translation((0.55, 0.0, 0.0))
    return trimesh.util.concatenate([body, handle])


# --------------------------------------------------------------------------------------------------
# reading


@pytest.mark.parametrize("fmt", MESH_FORMATS)
def test_mesh_formats_are_sampled_to_2048_surface_points(tmp_path, fmt):
    mesh = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    path = tmp_path / f"box.{fmt}"
    mesh.export(path)
    obj = load_object(path, seed=3)
    assert obj.source == "mesh"
    assert obj.points.shape == (2048, 3) and obj.points.dtype == np.float32
    # Samples lie on the box surface: at least one coordinate sits on a face (|x| = half extent).
    half = np.array([0.5, 1.0, 1.5])
    on_face = np.isclose(np.abs(obj.points), half, atol=1e-4).any(axis=1)
    assert on_face.all()
    again = load_object(path, seed=3)
    np.testing.assert_array_equal(obj.points, again.points)  # seeded
    assert not np.array_equal(obj.points, load_object(path, seed=4).points)


def test_point_cloud_formats(tmp_path):
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(300, 3)).astype(np.float32)
    np.save(tmp_path / "c.npy", cloud)
    np.savetxt(tmp_path / "c.txt", cloud)
    np.savetxt(tmp_path / "c.csv", cloud, delimiter=",", header="x,y,z", comments="")
    trimesh.PointCloud(cloud).export(tmp_path / "c.ply")
    for name in ("c.npy", "c.txt", "c.csv", "c.ply"):
        obj = load_object(tmp_path / name)
        assert obj.source == "cloud", name
        np.testing.assert_allclose(obj.points, cloud, atol=1e-5, err_msg=name)


def test_piad_point_file_gives_points_and_class(tmp_path):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-1, 1, size=(2048, 3))
    scores = rng.uniform(0, 1, size=(2048, 17))
    path = tmp_path / "Point_Test_Mug_7.txt"
    with open(path, "w") as handle:
        for p, s in zip(xyz, scores):
            handle.write("Mug_7 Mug " + " ".join(f"{v:.6f}" for v in p) + " " + " ".join(f"{v:.3f}" for v in s) + "\n")
    obj = load_object(path)
    assert obj.object_class == "Mug"
    np.testing.assert_allclose(obj.points, xyz, atol=1e-5)


def test_large_cloud_is_downsampled_with_a_notice(tmp_path):
    cloud = np.random.default_rng(2).normal(size=(MAX_POINTS + 5000, 3))
    np.save(tmp_path / "big.npy", cloud)
    obj = load_object(tmp_path / "big.npy")
    assert obj.points.shape == (MAX_POINTS, 3)
    assert any("down-sampled" in notice for notice in obj.notices)
    np.testing.assert_allclose(obj.points, cloud[obj.kept_indices], atol=1e-6)


@pytest.mark.parametrize("case, message", [
    ("missing", "no such file"),
    ("few", "at least 64"),
    ("nan", "NaN"),
    ("garbage_glb", "cannot read"),
    ("garbage_npy", "cannot read"),
    ("text_words", "x y z"),
    ("suffix", "unsupported file type"),
    ("empty", "is empty"),
    ("flat", "coincide"),
])
def test_bad_object_files_raise_clear_errors(tmp_path, case, message):
    path = tmp_path / "obj.npy"
    if case == "few":
        np.save(path, np.random.default_rng(0).normal(size=(63, 3)))
    elif case == "nan":
        cloud = np.random.default_rng(0).normal(size=(500, 3))
        cloud[17, 2] = np.nan
        np.save(path, cloud)
    elif case == "garbage_glb":
        path = tmp_path / "obj.glb"
        path.write_bytes(b"not a gltf binary at all")
    elif case == "garbage_npy":
        path.write_bytes(b"\x93NUMPY broken")
    elif case == "text_words":
        path = tmp_path / "obj.txt"
        path.write_text("hello world\nthis is text\n")
    elif case == "suffix":
        path = tmp_path / "obj.docx"
        path.write_text("x")
    elif case == "empty":
        path = tmp_path / "obj.ply"
        path.write_bytes(b"")
    elif case == "flat":
        np.save(path, np.ones((100, 3)))
    expected = FileNotFoundError if case == "missing" else ValueError
    with pytest.raises(expected, match=message):
        load_object(path)


def test_write_scores_npy_and_coloured_ply(tmp_path):
    points = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    scores = np.linspace(0, 1, 100, dtype=np.float32)
    paths = write_scores(tmp_path, "obj", points, scores)
    np.testing.assert_array_equal(np.load(paths["npy"]), scores)
    cloud = trimesh.load(paths["ply"])
    np.testing.assert_allclose(np.asarray(cloud.vertices), points, atol=1e-6)
    colours = np.asarray(cloud.colors)[:, :3].astype(int)
    assert not (colours[0] == colours[-1]).all()  # low and high scores get different colours
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temp files


# --------------------------------------------------------------------------------------------------
# working cloud and back-mapping


def test_working_indices_cover_small_clouds_and_subsample_large_ones():
    small = working_indices(100, 256, seed=0)
    assert small.shape == (256,) and set(small.tolist()) == set(range(100))
    large = working_indices(5000, 256, seed=0)
    assert large.shape == (256,) and len(set(large.tolist())) == 256


def test_spread_scores_keeps_own_scores_and_interpolates_the_rest():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(1000, 3))
    indices = working_indices(1000, 200, seed=1)
    field = (points[:, 0] > 0).astype(np.float32)  # a half-space "part"
    spread = spread_scores(points, indices, field[indices])
    np.testing.assert_array_equal(spread[indices], field[indices])
    far_from_boundary = np.abs(points[:, 0]) > 0.5
    assert (np.abs(spread - field)[far_from_boundary] < 1e-6).mean() > 0.95


# --------------------------------------------------------------------------------------------------
# prediction with a tiny checkpoint

from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402  (tests/geal/tiny_checkpoint.py)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    # 3D inference needs no 2D branch; the 3D-only variant keeps these tests light.
    return write_tiny_checkpoint(tmp_path_factory.mktemp("ck") / "tiny.pt", use_2d=False, use_cam=False)


@pytest.fixture(scope="module")
def model(checkpoint):
    from geal.predict import load_model

    return load_model(checkpoint).model


@pytest.mark.parametrize("fmt", MESH_FORMATS)
def test_predict_on_every_mesh_format_gives_one_score_per_sample(tmp_path, model, fmt):
    from geal.predict import predict_points

    path = tmp_path / f"mug.{fmt}"
    _mug_like_mesh().export(path)
    obj = load_object(path)
    prediction = predict_points(model, obj.points, "Where would you grasp this mug?")
    assert prediction.scores.shape == (2048,) and np.isfinite(prediction.scores).all()
    assert prediction.scores.min() >= 0.0 and prediction.scores.max() <= 1.0
    paths = write_scores(tmp_path / "out", "mug", obj.points, prediction.scores)
    assert np.load(paths["npy"]).shape == (2048,)
    assert len(trimesh.load(paths["ply"]).vertices) == 2048


def test_predict_cli_on_generated_mesh_writes_npy_ply_png(tmp_path, checkpoint, capsys):
    path = tmp_path / "mug.glb"
    _mug_like_mesh().export(path)
    out = tmp_path / "out"
    code = main(["predict", "--checkpoint", str(checkpoint), "--points", str(path),
                 "--question", "Where would you grasp this mug?", "--out", str(out), "--up", "z"])
    assert code == 0, capsys.readouterr().err
    scores = np.load(out / "mug_scores.npy")
    assert scores.shape == (2048,) and np.isfinite(scores).all()
    assert scores.min() >= 0.0 and scores.max() <= 1.0
    cloud = trimesh.load(out / "mug_scores.ply")
    assert len(cloud.vertices) == 2048
    # --up z: the cylinder's axis (height 1.0 along z in the file) is now y; its diameter 0.8 is along z.
    extent = np.ptp(np.asarray(cloud.vertices), axis=0)
    assert extent[1] == pytest.approx(1.0, abs=0.02) and extent[2] == pytest.approx(0.8, abs=0.03)
    png = out / "mug_views.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_predict_cloud_keeps_one_score_per_input_point(model):
    from geal.predict import predict_points

    cloud = np.random.default_rng(0).normal(size=(700, 3)) * 5.0 + 3.0  # any scale / position
    prediction = predict_points(model, cloud, "Where would you sit on this?")
    assert prediction.scores.shape == (700,)
    again = predict_points(model, cloud, "Where would you sit on this?")
    np.testing.assert_allclose(prediction.scores, again.scores, atol=1e-6)  # eval mode: deterministic
    # The object class only feeds the 2D prompt: the 3D answer does not depend on it.
    other = predict_points(model, cloud, "Where would you sit on this?", object_class="teapot")
    np.testing.assert_allclose(prediction.scores, other.scores, atol=1e-6)


def test_predict_cli_bad_inputs_print_clear_messages(tmp_path, checkpoint, capsys):
    mesh = tmp_path / "box.obj"
    trimesh.creation.box().export(mesh)
    few = tmp_path / "few.npy"
    np.save(few, np.random.default_rng(0).normal(size=(10, 3)))
    nan = tmp_path / "nan.npy"
    cloud = np.random.default_rng(0).normal(size=(300, 3))
    cloud[3] = np.nan
    np.save(nan, cloud)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"definitely not a checkpoint")
    cases = [
        (["--checkpoint", str(checkpoint), "--points", str(mesh), "--question", "   "], "--question"),
        (["--checkpoint", str(checkpoint), "--points", str(few), "--question", "q?"], "at least 64"),
        (["--checkpoint", str(checkpoint), "--points", str(nan), "--question", "q?"], "NaN"),
        (["--checkpoint", str(checkpoint), "--points", str(tmp_path / "nope.ply"), "--question", "q?"],
         "no such file"),
        (["--checkpoint", str(junk), "--points", str(mesh), "--question", "q?"], "--checkpoint"),
        (["--checkpoint", str(tmp_path / "missing.pt"), "--points", str(mesh), "--question", "q?"], "--checkpoint"),
    ]
    for arguments, message in cases:
        code = main(["predict", *arguments, "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert code == 2, arguments
        assert message in err, (arguments, err)
        assert "Traceback" not in err


def test_checkpoint_of_another_configuration_is_refused(tmp_path, checkpoint):
    """Weights saved from one configuration under a config record of another -> a clear ValueError."""
    from geal.predict import load_model

    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    model_section = dict(state["config"]["model"])
    model_section["feature_dim"] = 2 * int(model_section.get("feature_dim", 512))
    state["config"]["model"] = model_section
    other = tmp_path / "other.pt"
    torch.save(state, other)
    with pytest.raises(ValueError, match="another configuration"):
        load_model(other)


def test_predict_downsamples_a_huge_cloud_with_a_notice(tmp_path, checkpoint, capsys):
    cloud = np.random.default_rng(5).normal(size=(MAX_POINTS + 1000, 3)).astype(np.float32)
    path = tmp_path / "huge.npy"
    np.save(path, cloud)
    out = tmp_path / "out"
    code = main(["predict", "--checkpoint", str(checkpoint), "--points", str(path), "--question",
                 "Where would you grasp this?", "--out", str(out), "--no-png"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "down-sampled" in captured.out
    assert np.load(out / "huge_scores.npy").shape == (MAX_POINTS,)
    kept = np.load(out / "huge_kept_indices.npy")
    assert kept.shape == (MAX_POINTS,) and np.all(np.diff(kept) > 0)


# --------------------------------------------------------------------------------------------------
# which way is up


def _chair_z_up():
    """Four legs, a seat and a back panel at -y, standing on z = 0."""
    parts = []
    for x in (-0.4, 0.4):
        for y in (-0.4, 0.4):
            leg = trimesh.creation.box(extents=(0.06, 0.06, 0.5))
            leg.apply_translation((x, y, 0.25))
            parts.append(leg)
    seat = trimesh.creation.box(extents=(0.9, 0.9, 0.06))
    seat.apply_translation((0, 0, 0.53))
    back = trimesh.creation.box(extents=(0.9, 0.06, 0.7))
    back.apply_translation((0, -0.42, 0.9))
    return trimesh.util.concatenate(parts + [seat, back])


Z_TO_Y_UP = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])


@pytest.mark.parametrize("name, make", [("mug", _mug_like_mesh), ("chair", _chair_z_up),
                                        ("cone", lambda: trimesh.creation.cone(0.5, 1.0))])
@pytest.mark.parametrize("fmt", ("stl", "glb", "obj"))
def test_up_axis_of_standing_objects_is_found_in_any_format(tmp_path, name, make, fmt):
    from geal.predict import detect_up_axis

    mesh = make()  # trimesh's primitives are z-up
    path = tmp_path / f"{name}_z.{fmt}"
    mesh.export(path)
    axis, reason = detect_up_axis(load_object(path).points, f".{fmt}")
    assert axis == "z", reason  # the chair's feet span its footprint, its back panel less of its side
    mesh.apply_transform(Z_TO_Y_UP)  # the same object y-up
    path = tmp_path / f"{name}_y.{fmt}"
    mesh.export(path)
    assert detect_up_axis(load_object(path).points, f".{fmt}")[0] == "y"


def test_without_a_base_the_format_convention_decides():
    from geal.predict import detect_up_axis, support_score

    for mesh in (trimesh.creation.box(extents=(1.0, 2.0, 3.0)), trimesh.creation.icosphere(),
                 trimesh.creation.capsule(height=1.0, radius=0.3)):
        points = np.asarray(trimesh.sample.sample_surface(mesh, 2048)[0])
        assert detect_up_axis(points, ".stl")[0] == "z"
        assert detect_up_axis(points, ".glb")[0] == "y"
        assert detect_up_axis(points, ".npy")[0] == "y"
    # a bottle on its side touches the ground along a strip, standing it covers its footprint
    bottle = trimesh.creation.cylinder(radius=0.3, height=1.2, sections=32)
    points = np.asarray(trimesh.sample.sample_surface(bottle, 4096)[0])
    assert support_score(points, 2) > 0.7 and support_score(points, 1) < 0.3
    with pytest.raises(ValueError, match="points: expected shape"):
        detect_up_axis(np.zeros((4, 2)))


def test_to_y_up_turns_z_up_without_mirroring():
    from geal.predict import to_y_up

    points = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    turned = to_y_up(points, "z")
    np.testing.assert_array_equal(turned, [[1.0, 3.0, -2.0], [0.0, 1.0, 0.0]])  # old +z is +y
    assert np.linalg.det(np.array([to_y_up(np.eye(3), "z")])[0]) == pytest.approx(1.0)  # a rotation
    assert to_y_up(points, "y") is points
    with pytest.raises(ValueError, match="--up: expected y or z"):
        to_y_up(points, "x")


def test_predict_cli_finds_a_z_up_stl_and_says_so(tmp_path, checkpoint, capsys):
    path = tmp_path / "bottle.stl"
    trimesh.creation.cylinder(radius=0.3, height=1.2, sections=32).export(path)
    out = tmp_path / "out"
    code = main(["predict", "--checkpoint", str(checkpoint), "--points", str(path), "--no-png",
                 "--question", "Where would you grasp this bottle?", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "taking z as up" in printed and "--up y if that is wrong" in printed
    extent = np.ptp(np.asarray(trimesh.load(out / "bottle_scores.ply").vertices), axis=0)
    assert extent[1] == pytest.approx(1.2, abs=0.02)  # the bottle's axis is y now
    # --up y keeps the file's axes (and says nothing about turning it)
    assert main(["predict", "--checkpoint", str(checkpoint), "--points", str(path), "--no-png", "--up", "y",
                 "--question", "Where would you grasp this bottle?", "--out", str(out)]) == 0
    assert "turned" not in capsys.readouterr().out
    extent = np.ptp(np.asarray(trimesh.load(out / "bottle_scores.ply").vertices), axis=0)
    assert extent[2] == pytest.approx(1.2, abs=0.02)


def test_nan_and_bad_rows_are_reported_by_their_line_number(tmp_path):
    text = tmp_path / "cloud.txt"
    rows = ["# exported by hand", "x y z"] + [f"{i * 0.01} {i * 0.02} {i * 0.03}" for i in range(80)]
    rows[5] = "0.1 nan 0.2"  # the file's line 6
    text.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"1 point\(s\) with NaN or infinite coordinates \(first on line 6\)"):
        load_object(text)
    rows[5] = "0.1 oops 0.2"
    text.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match="line 6 of .* has no numeric x y z"):
        load_object(text)
    cloud = np.zeros((80, 3))
    cloud[:, 0] = np.arange(80)
    cloud[1, 2] = np.inf  # the second row
    np.save(tmp_path / "cloud.npy", cloud)
    with pytest.raises(ValueError, match=r"first at row 2, counting from 1"):
        load_object(tmp_path / "cloud.npy")
