"""benchmarks/synth_height_audit.py: per-pair height statistics of geal-synth (issue 10, item 2)."""
import json

import pytest

from script_loader import load_script


def test_height_audit_per_pair_and_held_out_summary(tmp_path):
    from geal.data.constants import LASO_UNSEEN_PAIRS
    from geal.data.synth import synth_pairs

    script = load_script("benchmarks/synth_height_audit.py")
    assert script.main(["--instances", "1", "--out", str(tmp_path), "--name", "t"]) == 0
    report = json.loads((tmp_path / "t.json").read_text())
    assert (tmp_path / "t.png").stat().st_size > 0
    assert "| mug/pour | U |" in (tmp_path / "t.md").read_text()
    pairs = report["pairs"]
    assert set(pairs) == {f"{c}/{a}" for c, a in synth_pairs()}
    assert sum(e["held_out"] for e in pairs.values()) == len(LASO_UNSEEN_PAIRS)
    # a rim is the top of its mug; a chair's seat is half way up, a trashcan's pedal at its foot
    assert pairs["mug/pour"]["height_auc"] > 0.95 and pairs["mug/pour"]["top_third"] == 1.0
    assert 0.3 < pairs["chair/sit"]["height_auc"] < 0.7
    assert pairs["trashcan/press"]["height_auc"] < 0.3 and pairs["trashcan/press"]["top_third"] == 0.0
    for e in pairs.values():
        assert 0.0 <= e["height_auc"] <= 1.0 and 0.0 <= e["top_third"] <= 1.0 and e["objects"] == 1
    s = report["summary"]
    held = [n for n, e in pairs.items() if e["held_out"]]
    assert s["held_out_mean"] == pytest.approx(sum(pairs[n]["height_auc"] for n in held) / len(held))
    assert set(s["held_out_top"]) == {n for n in held if pairs[n]["height_auc"] >= script.TOP_AUC}
    # tying the rule on the top pairs and reaching needed_on_rest elsewhere beats it by 10 points
    rest = [n for n in held if n not in s["held_out_top"]]
    model_mean = (sum(pairs[n]["height_auc"] for n in s["held_out_top"]) + s["needed_on_rest"] * len(rest)) / len(held)
    assert model_mean == pytest.approx(s["held_out_mean"] + 0.10)


def test_height_audit_rejects_no_instances():
    script = load_script("benchmarks/synth_height_audit.py")
    with pytest.raises(ValueError, match="instances"):
        script.audit(instances=0)
