"""benchmarks/quickstart_seeds.py: the quickstart's figures over run folders, with the question floors per run."""
import json

import pytest

from script_loader import load_script


def write_run(folder, seed, seen_auc, correlation, lead, best_epoch, unseen=True, baselines=None):
    results = folder / "results"
    results.mkdir(parents=True)
    (folder / "config.yaml").write_text(f"model:\n  feature_dim: 128\nseed: {seed}\n")
    (results / "seen.json").write_text(json.dumps({"overall": {"auc": seen_auc, "aiou": 0.3}}))
    if unseen:
        (results / "unseen.json").write_text(json.dumps({"overall": {"auc": 0.5, "aiou": 0.1}}))
    (results / "question_conditioning.json").write_text(
        json.dumps({"median_correlation": correlation, "own_minus_other": lead}))
    if baselines is not None:  # {(name, split): auc}
        table = {}
        for (name, split), auc in baselines.items():
            table.setdefault(name, {})[split] = {"overall": {"auc": auc, "count": 40}}
        (results / "baselines.json").write_text(json.dumps(table))
        (results / "timings.json").write_text(json.dumps({"total": 300.0}))
    (folder / "stage2").mkdir()
    rows = ["epoch,val_auc,best"] + [f"{e},0.7,{int(e <= best_epoch)}" for e in range(1, 6)]
    (folder / "stage2" / "epochs.csv").write_text("\n".join(rows) + "\n")


def test_table_marks_the_question_floors_and_averages_over_runs(tmp_path, capsys):
    tool = load_script("benchmarks/quickstart_seeds.py")
    write_run(tmp_path / "a", 0, 0.80, 0.45, 0.15, best_epoch=4)
    write_run(tmp_path / "b", 1, 0.90, 0.70, 0.09, best_epoch=2, unseen=False)
    out = tmp_path / "table.md"
    assert tool.main([str(tmp_path / "a"), str(tmp_path / "b"), "--label", "test", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.read_text() == text.rstrip("\n") + "\n"  # print adds a newline
    rows = [line for line in text.splitlines() if line.startswith("| 0 ") or line.startswith("| 1 ")]
    assert rows[0].split("|")[2].strip() == "4" and rows[0].rstrip().endswith("| hold |")
    assert rows[1].split("|")[2].strip() == "2" and "**miss**" in rows[1] and "| — |" in rows[1]
    mean = next(line for line in text.splitlines() if line.startswith("| mean"))
    assert "85.0 (" in mean and "0.575 (" in mean  # seen AUC and correlation averaged over both runs


def test_refuses_a_folder_that_is_not_a_finished_run(tmp_path):
    tool = load_script("benchmarks/quickstart_seeds.py")
    with pytest.raises(SystemExit, match="not a finished quickstart run"):
        tool.main([str(tmp_path)])


def test_baselines_table_gives_each_run_its_own_differences(tmp_path, capsys):
    tool = load_script("benchmarks/quickstart_seeds.py")
    priors = {("height_profile_prior", "seen"): 0.78, ("height", "unseen"): 0.62, ("height_profile_prior", "unseen"): 0.60}
    write_run(tmp_path / "a", 0, 0.80, 0.45, 0.15, best_epoch=4, baselines=priors)
    write_run(tmp_path / "b", 1, 0.84, 0.40, 0.20, best_epoch=3, baselines=priors)
    assert tool.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    text = capsys.readouterr().out
    table = text[text.index("Against the run's own baselines"):]
    rows = [line.split("|") for line in table.splitlines() if line.startswith("| 0 ") or line.startswith("| 1 ")]
    # seen: model - prior; unseen (the fixture's model scores 0.5): model - height and model - prior
    assert [c.strip() for c in rows[0][3:9]] == ["78.0", "+2.0", "62.0", "-12.0", "-10.0", "5.0"]
    assert rows[1][4].strip() == "+6.0"
    mean = next(line for line in table.splitlines() if line.startswith("| mean"))
    assert "+4.0 (" in mean and "-12.0" in mean


def test_runs_without_baselines_get_no_baselines_table(tmp_path, capsys):
    tool = load_script("benchmarks/quickstart_seeds.py")
    write_run(tmp_path / "a", 0, 0.80, 0.45, 0.15, best_epoch=4)
    assert tool.main([str(tmp_path / "a")]) == 0
    assert "Against the run's own baselines" not in capsys.readouterr().out
