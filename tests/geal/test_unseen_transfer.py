"""benchmarks/unseen_transfer.py: the unseen split scored apart for pairs whose part training
teaches (an analogue) and pairs it cannot (issue 10), for GEAL checkpoints and every baseline."""
import json
import os

import pytest

from script_loader import load_script
from tiny_checkpoint import write_tiny_checkpoint



pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_unseen_split_by_part_analogue(tmp_path):
    from geal.data.synth import generate

    script = load_script("benchmarks/unseen_transfer.py")
    data = generate(str(tmp_path / "synth"), num_objects=57, seed=0, fmt="laso", progress=False)
    checkpoints = []
    for s in (0, 1):
        os.makedirs(tmp_path / f"seed{s}" / "stage2")
        checkpoints.append(write_tiny_checkpoint(tmp_path / f"seed{s}" / "stage2" / "best.pt", seed=s))
    out = tmp_path / "out"
    assert script.main(["--data", str(data), "--checkpoints", *map(str, checkpoints), "--name", "t",
                        "--out", str(out)]) == 0
    report = json.loads((out / "unseen_transfer_t.json").read_text())
    assert (out / "unseen_transfer_t.png").stat().st_size > 0
    assert "| GEAL | with analogue |" in (out / "unseen_transfer_t.md").read_text()
    assert report["analogues"]["mug/grasp"] == ["bag", "knife"] and report["analogues"]["hat/grasp"] == []
    assert list(report["predictors"]) == ["GEAL", "random", "height", "class_height_prior", "height_profile_prior"]
    for name, entry in report["predictors"].items():
        counts = [entry["kinds"][kind]["auc"]["count"] for kind in script.KINDS]
        per_pair = sum(p["samples"] for p in entry["pairs"].values())
        assert per_pair == report["samples"]  # GEAL: each sample the mean of its two seeds
        assert 0 < sum(counts) <= per_pair and all(c > 0 for c in counts)
    geal = report["predictors"]["GEAL"]
    assert len(geal["per_seed"]) == 2 and geal["seed_ci"]["with analogue"]["count"] == 2
    # two different initialisations give different means, so the seed interval has a width
    low, high = geal["seed_ci"]["with analogue"]["low"], geal["seed_ci"]["with analogue"]["high"]
    assert low < high
    # the second split: held-out pairs of classes training never shows, and of classes it does
    assert set(report["novel_classes"]) == {"display", "keyboard", "mug", "scissors", "vase"}
    for entry in report["predictors"].values():
        counts = [entry["class_kinds"][kind]["auc"]["count"] for kind in script.CLASS_KINDS]
        assert all(c > 0 for c in counts) and sum(counts) <= report["samples"]
    assert geal["seed_ci"]["novel class"]["count"] == 2
    # what the maps of held-out pairs of known classes match: only known classes appear, each row
    # names one of that class's trained affordances
    from geal.data.constants import LASO_UNSEEN_PAIRS
    from geal.data.synth import AFFORDANCE_PARTS

    lit = report["lit_instead"]
    assert lit and 0.0 <= report["lit_instead_share"] <= 1.0
    for pair, row in lit.items():
        object_class, affordance = pair.split("/")
        assert object_class not in report["novel_classes"]
        assert row["which"] in AFFORDANCE_PARTS[object_class] and (object_class, row["which"]) not in LASO_UNSEEN_PAIRS
        assert 0.0 <= row["share_trained_better"] <= 1.0 and row["rows"] > 0
    assert "### What the model lights on a held-out pair" in (out / "unseen_transfer_t.md").read_text()


def test_novel_classes_are_those_with_every_pair_held_out():
    script = load_script("benchmarks/unseen_transfer.py")
    assert script.novel_classes(held_out={("bowl", "contain"), ("bowl", "pour"), ("bowl", "wrapgrasp"),
                                          ("mug", "grasp")}) == {"bowl"}
