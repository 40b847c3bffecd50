"""benchmarks/seen_pair_auc.py: test AUC on the pairs the unseen setting trains, per run and seed."""
import json
import os

import pytest

from script_loader import load_script
from tiny_checkpoint import write_tiny_checkpoint

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_trained_pairs_only_with_seed_rows(tmp_path):
    from geal.data.constants import LASO_UNSEEN_PAIRS
    from geal.data.synth import generate

    script = load_script("benchmarks/seen_pair_auc.py")
    data = generate(str(tmp_path / "synth"), num_objects=57, seed=0, fmt="laso", progress=False)
    test = script.trained_pair_test_set(str(data))
    pairs = {(e[1], e[2]) for e in test.entries}
    assert pairs and not pairs & LASO_UNSEEN_PAIRS
    checkpoints = []
    for s in (0, 1):
        os.makedirs(tmp_path / f"seed{s}" / "stage2")
        checkpoints.append(str(write_tiny_checkpoint(tmp_path / f"seed{s}" / "stage2" / "best.pt", seed=s)))
    out = tmp_path / "out"
    assert script.main(["--data", str(data), "--run", "two=" + ",".join(checkpoints), "--run", f"one={checkpoints[0]}",
                        "--name", "t", "--out", str(out)]) == 0
    report = json.loads((out / "seen_pair_auc_t.json").read_text())
    assert report["samples"] == len(test.entries)
    rows = report["rows"]
    assert list(rows)[:2] == ["two", "one"] and "height" in rows and "random" in rows
    assert len(rows["two"]["per_seed_auc"]) == 2 and rows["two"]["per_seed_auc"][0] == rows["one"]["per_seed_auc"][0]
    assert rows["two"]["seed_ci"]["low"] < rows["two"]["seed_ci"]["high"]  # two initialisations differ
    assert all(0 <= v <= 100 for v in rows["two"]["per_seed_auc"])
    assert "| two | 2 |" in (out / "seen_pair_auc_t.md").read_text()
    with pytest.raises(SystemExit):
        script.main(["--data", str(data), "--run", "no-checkpoints"])
