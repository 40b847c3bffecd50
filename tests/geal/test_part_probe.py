"""benchmarks/part_probe.py: does a checkpoint light one class's part for one affordance (issue 10's
mug handle)."""
import json

import numpy as np
import pytest
import torch

from script_loader import load_script
from tiny_checkpoint import write_tiny_checkpoint
from training_fixtures import write_tiny_laso


def test_precision_at_mask_size():
    script = load_script("benchmarks/part_probe.py")
    mask = np.array([1.0, 1.0, 0.0, 0.0, 0.0])
    assert script.precision_at_mask_size(np.array([0.9, 0.8, 0.1, 0.2, 0.3]), mask) == 1.0
    assert script.precision_at_mask_size(np.array([0.9, 0.1, 0.8, 0.2, 0.3]), mask) == 0.5
    assert script.precision_at_mask_size(np.array([0.1, 0.2, 0.9, 0.8, 0.3]), mask) == 0.0
    assert script.precision_at_mask_size(np.zeros(5), np.zeros(5)) is None


def test_probe_scores_the_part_per_object(tmp_path):
    """An oracle that answers each question with its own mask gets AUC 1 and P@k 1 on the handle, and
    its other questions' maps score the handle lower; the rows are the test mugs only."""
    from geal.data import open_dataset

    script = load_script("benchmarks/part_probe.py")
    root = write_tiny_laso(tmp_path / "laso", train_objects=(0,), val_objects=(19,), test_objects=(23, 46, 1))
    test = open_dataset(root, "test", "seen", training=False)
    # each (cloud, question)'s own mask; a cloud is known by its coordinates' bytes
    masks = {(test[i]["points"].numpy().tobytes(), test[i]["question"]): test[i]["mask"] for i in range(len(test))}

    def oracle(points, questions, classes):
        return torch.stack([masks[(p.numpy().tobytes(), q)] for p, q in zip(points, questions)])

    result = script.probe(oracle, test, "mug", "grasp")
    rows = result["objects"]
    assert len(rows) == 2  # objects 23 and 46 are mugs; object 1 (a bottle) is not probed
    for r in rows:
        assert r["auc"] == pytest.approx(1.0) and r["precision_at_k"] == pytest.approx(1.0)
        assert r["other_questions_auc"] < 0.9  # the mug's body, rim or inside is not its handle
        assert 0.0 < r["mask_share"] < 0.2
        assert r["height_auc"] < 0.9
    s = script.summary(rows)
    assert s["auc"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no 'mug' object with 'sit'"):
        script.probe(oracle, test, "mug", "sit")


def test_main_writes_report_and_picture(tmp_path):
    script = load_script("benchmarks/part_probe.py")
    root = write_tiny_laso(tmp_path / "laso", train_objects=(0,), val_objects=(19,), test_objects=(23,))
    ckpt = write_tiny_checkpoint(tmp_path / "tiny.pt")
    out = tmp_path / "out"
    assert script.main(["--data", str(root), "--checkpoint", str(ckpt), "--out", str(out), "--name", "t"]) == 0
    doc = json.loads((out / "part_probe_t.json").read_text())
    assert doc["object_class"] == "mug" and doc["affordance"] == "grasp" and len(doc["objects"]) == 1
    assert 0.0 <= doc["summary"]["auc"] <= 1.0
    assert "| **mean** |" in (out / "part_probe_t.md").read_text()
    assert (out / "part_probe_t.png").stat().st_size > 0


def test_mug_mesh_is_y_up_with_the_handle_on_plus_x(tmp_path):
    script = load_script("benchmarks/mug_mesh.py")
    assert script.main([str(tmp_path / "mug.obj")]) == 0
    import trimesh

    mug = trimesh.load(tmp_path / "mug.obj", force="mesh")
    (x0, y0, z0), (x1, y1, z1) = mug.bounds
    assert y1 - y0 == pytest.approx(0.10, abs=1e-6)  # the body's height is along y
    assert x1 == pytest.approx(0.045 + 0.03 + 0.007, abs=1e-3) and x0 == pytest.approx(-0.04, abs=1e-3)
    assert z1 == pytest.approx(0.04, abs=1e-3)  # the handle ring lies in the x-y plane, inside the body's depth
    assert [p.name for p in tmp_path.iterdir()] == ["mug.obj"]  # written through a temporary, none left


def test_mug_mesh_rejects_a_name_trimesh_cannot_write(tmp_path):
    script = load_script("benchmarks/mug_mesh.py")
    with pytest.raises(ValueError, match="path: expected a mesh file name"):
        script.main([str(tmp_path / "mug.txt")])
    assert not list(tmp_path.iterdir())
