"""geal.pictures and `geal render`: the PNGs are real, of the expected size, and show the object."""
import os

import matplotlib.image
import numpy as np
import pytest

from geal import pictures
from geal.cli import main
from geal.data import laso, piad

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def cloud(n=700, seed=0):
    """A box-ish object with a handle on +x, its 'handle' score, in arbitrary units."""
    rng = np.random.default_rng(seed)
    body = rng.uniform(-1, 1, size=(n, 3)) * np.array([0.6, 1.0, 0.6])
    handle = body[:, 0] > 0.45
    scores = np.where(handle, 1.0, 0.0).astype(np.float32)
    return (body * 3 + 10).astype(np.float32), scores


def read_png(path):
    with open(path, "rb") as handle:
        assert handle.read(8) == PNG_SIGNATURE
    image = matplotlib.image.imread(path)
    assert not [p for p in os.listdir(os.path.dirname(path)) if p.endswith(".png") and p.startswith(".")]
    return image


def test_score_colors_grey_to_heat():
    colors = pictures.score_colors(np.array([0.0, 0.5, 1.0]))
    assert colors.shape == (3, 3) and colors.min() >= 0 and colors.max() <= 1
    np.testing.assert_allclose(colors[0], pictures.GREY)
    assert colors[2, 0] > colors[2, 2] + 0.3  # a score of 1 is red, not grey


def test_draw_score_views_writes_png_of_expected_size(tmp_path):
    pts, scores = cloud()
    out = pictures.draw_score_views(pts, scores, tmp_path / "views.png", title="box", image_size=64)
    image = read_png(out)
    assert image.shape[:2] == (490, 1260)  # figure of 12.6 x 4.9 inches at 100 dpi
    assert oct(os.stat(out).st_mode & 0o777) != oct(0o600)
    # The object is drawn: many non-white pixels, and red ones where the scored part is.
    rgb = image[..., :3]
    assert (rgb.min(axis=2) < 0.9).mean() > 0.05
    assert ((rgb[..., 0] > 0.5) & (rgb[..., 2] < 0.3)).sum() > 200


def test_shaded_views_shape_and_background():
    pts, scores = cloud(400)
    views = pictures.shaded_views(pts, pictures.score_colors(scores), image_size=48)
    assert views.shape == (12, 48, 48, 3)
    np.testing.assert_allclose(views[:, 0, 0], 1.0)  # white page
    assert (views[:, 24, 24] < 0.99).any(axis=1).all()  # the object covers the centre of every view


def test_draw_depth_views(tmp_path):
    pts, _ = cloud(400)
    image = read_png(pictures.draw_depth_views(pts, tmp_path / "depth.png"))
    assert image.shape[:2] == (450, 1260)
    assert image[..., :3].max() > 0.5


def test_corruption_gallery_from_the_cli(tmp_path):
    pts, handle = cloud(600)
    scores = np.zeros((600, 17), np.float32)
    scores[:, 0] = handle  # grasp
    path = piad.write_piad_file(tmp_path / "Point_Test_Mug_1.txt", "m1", "Mug", pts, scores)
    out = tmp_path / "gallery.png"
    assert main(["render", "--points", str(path), "--affordance", "grasp", "--gallery", "--out", str(out)]) == 0
    image = read_png(out)
    assert image.shape[:2] == (1240, 960)  # 6 columns (clean + 5 levels) x 7 rows
    with pytest.raises(ValueError, match="view must be one of"):
        pictures.corruption_gallery(pts, handle, tmp_path / "x.png", view="sideways")


def test_heatmap(tmp_path):
    values = [[0.5, None, 0.7], [0.1, 0.2, 0.3]]
    image = read_png(pictures.heatmap(values, ["a", "b"], ["x", "y", "z"], tmp_path / "h.png", title="t"))
    assert image.shape[:2] == (190, 370)
    with pytest.raises(ValueError, match="to match the labels"):
        pictures.heatmap(values, ["a"], ["x", "y", "z"], tmp_path / "h2.png")
    with pytest.raises(ValueError, match=".png"):
        pictures.heatmap(values, ["a", "b"], ["x", "y", "z"], tmp_path / "h.jpg")


def test_metric_tables_colour_each_scale_on_its_own(tmp_path):
    # AUC % (0-100) beside SIM / MAE (0-1): one shared scale rendered SIM and MAE uniformly dark.
    columns = ["AUC %", "aIoU %", "SIM", "MAE"]
    assert pictures.metric_column_ranges(columns) == [(0, 100), (0, 100), (0, 1), (0, 1)]
    assert pictures.metric_column_ranges(["L1", "L2"]) is None
    assert pictures.metric_column_ranges(["SIM", "MAE"]) is None  # one range: one scale
    rows = [[90.0, 50.0, 0.9, 0.1], [10.0, 5.0, 0.1, 0.9]]
    image = read_png(pictures.heatmap(rows, ["high", "low"], columns, tmp_path / "m.png"))
    single = read_png(pictures.heatmap(rows, ["high", "low"], columns, tmp_path / "s.png", column_ranges=None))
    assert image.shape[1] > single.shape[1]  # room for the second colour bar
    own, scaled, bars = pictures.table_colors(np.array(rows), columns)
    np.testing.assert_allclose(scaled, [[0.9, 0.5, 0.9, 0.1], [0.1, 0.05, 0.1, 0.9]])
    np.testing.assert_allclose(own[0, 2], own[0, 0])  # SIM 0.9 looks like AUC 90 %
    assert [label for _, label in bars] == ["AUC %, aIoU %", "SIM, MAE"]
    shared, scaled, bars = pictures.table_colors(np.array(rows), columns, column_ranges=None, colorbar_label="value")
    assert scaled[0, 2] < 0.01 and scaled[1, 3] < 0.01  # on one 0.1..90 scale SIM and MAE all sit at the bottom
    assert [label for _, label in bars] == ["value"]
    blank, _, _ = pictures.table_colors(np.array([[np.nan, 0.5, 1.0, 2.0]]), ["L1", "L2", "L3", "L4"])
    assert blank[0, 0, 3] == 0 and blank[0, 1, 3] == 1
    with pytest.raises(ValueError, match="column_ranges"):
        pictures.heatmap(rows, ["a", "b"], columns, tmp_path / "bad.png", column_ranges=[(0, 1)])
    with pytest.raises(ValueError, match="column_ranges"):
        pictures.heatmap(rows, ["a", "b"], columns, tmp_path / "bad.png", column_ranges="per column")


def test_corruption_curves_with_intervals_and_clean_reference(tmp_path):
    kinds = ["scale", "jitter", "rotate"]
    values = {k: [20.0, 18.0, None, 15.0, 12.0] for k in kinds}
    intervals = {k: [(15.0, 25.0), (14.0, 22.0), None, (10.0, 20.0), (8.0, 16.0)] for k in kinds}
    out = pictures.corruption_curves(values, tmp_path / "c.png", intervals=intervals, clean=30.0,
                                     clean_interval=(26.0, 34.0), counts={k: [64] * 5 for k in kinds},
                                     title="aIoU under corruption")
    image = read_png(out)
    assert image.shape[0] > 100 and image.shape[1] > 400
    plain = read_png(pictures.corruption_curves(values, tmp_path / "p.png"))
    # the clean band (light grey) is drawn only when given
    grey = lambda img: (np.abs(img[..., :3] - 0.85).max(axis=2) < 0.02).sum()
    assert grey(image) > 10 * max(grey(plain), 1)
    with pytest.raises(ValueError, match=r"values\['scale'\] has 2 entries"):
        pictures.corruption_curves({"scale": [1.0, 2.0]}, tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"intervals\['scale'\]"):
        pictures.corruption_curves({"scale": [1.0] * 5}, tmp_path / "x.png", intervals={"scale": [(0, 2)]})
    with pytest.raises(ValueError, match="at least one"):
        pictures.corruption_curves({}, tmp_path / "x.png")


# ---------------------------------------------------------------------------------------------
# `geal render`


def test_cli_render_npy_with_scores(tmp_path, capsys):
    pts, scores = cloud(500)
    np.save(tmp_path / "cloud.npy", pts)
    np.save(tmp_path / "scores.npy", scores)
    out = tmp_path / "out.png"
    assert main(["render", "--points", str(tmp_path / "cloud.npy"), "--scores", str(tmp_path / "scores.npy"),
                 "--out", str(out), "--size", "48"]) == 0
    assert read_png(out).shape[:2] == (490, 1260)
    np.savetxt(tmp_path / "scores.txt", scores)
    from geal.commands.render import load_scores
    np.testing.assert_allclose(load_scores(tmp_path / "scores.txt", 500), scores)


def test_cli_render_piad_affordance(tmp_path):
    pts, handle = cloud(600)
    scores = np.zeros((600, 17), np.float32)
    scores[:, 0] = handle  # grasp
    path = piad.write_piad_file(tmp_path / "Point_Test_Mug_1.txt", "m1", "Mug", pts, scores)
    out = tmp_path / "mug.png"
    assert main(["render", "--points", str(path), "--affordance", "grasp", "--out", str(out), "--size", "48"]) == 0
    read_png(out)
    from geal.commands.render import load_cloud
    points, loaded, what = load_cloud(path, affordance="grasp")
    np.testing.assert_array_equal(loaded, handle)
    assert what == "mug m1"


def test_cli_render_laso_pickle(tmp_path, capsys):
    pts, handle = cloud(300)
    laso.write_laso_split(tmp_path, "test", [{"shape_id": "s1", "object_class": "mug", "affordance": "grasp",
                                              "mask": handle}], {"s1": pts})
    out = tmp_path / "s1.png"
    objects = str(tmp_path / "objects_test.pkl")
    assert main(["render", "--points", objects, "--shape-id", "s1", "--affordance", "grasp", "--out", str(out),
                 "--size", "48"]) == 0
    read_png(out)
    assert main(["render", "--points", objects, "--out", str(out)]) == 2
    assert "--shape-id" in capsys.readouterr().err
    assert main(["render", "--points", objects, "--shape-id", "s1", "--affordance", "sit", "--out", str(out)]) == 2
    assert "no 'sit' annotation" in capsys.readouterr().err


def test_cli_render_bad_input(tmp_path, capsys):
    pts, scores = cloud(300)
    np.save(tmp_path / "cloud.npy", pts)
    np.save(tmp_path / "short.npy", scores[:10])
    out = str(tmp_path / "x.png")
    assert main(["render", "--points", str(tmp_path / "missing.npy"), "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["render", "--points", str(tmp_path / "cloud.npy"), "--scores", str(tmp_path / "short.npy"),
                 "--out", out]) == 2
    assert "holds 10 values but the cloud has 300 points" in capsys.readouterr().err
    assert main(["render", "--points", str(tmp_path / "cloud.npy"), "--affordance", "grasp", "--out", out]) == 2
    assert "needs a file with ground truth" in capsys.readouterr().err
    assert not os.path.exists(out)
