"""`geal bench` (geal.pipeline_timing): the stage-2 step split accounts for the whole step, every
timed part really ran, and the results are written as JSON and markdown. Timings themselves are not
asserted (speed belongs in benchmarks/)."""
import json

import yaml

from geal.cli import main
from tiny_checkpoint import tiny_run_config


def test_geal_bench_splits_a_stage2_step_and_writes_json(tmp_path, capsys):
    config = tiny_run_config().to_dict()
    config_path = tmp_path / "tiny.yaml"
    config_path.write_text(yaml.safe_dump(config))
    out = tmp_path / "bench"
    code = main(["bench", "--config", str(config_path), "--batch-size", "1", "--steps", "1", "--out", str(out),
                 "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "Stage-2 step wall-time split" in captured.out and "point operators" in captured.out
    result = json.loads((out / "geal_bench.json").read_text())
    step = result["stage2_step"]
    parts = step["parts"]
    # The parts partition the step: exclusive times add up to the measured total.
    total = sum(entry["mean_s"] for entry in parts.values())
    assert abs(total - step["step_mean_s"]) < 0.05 * step["step_mean_s"] + 1e-3
    # Each named part ran inside the step (the hooks and the rasterizer wrapper fired).
    for part in ("2d_backbone", "rasterizer", "pointnet2", "text_encoder", "backward", "optimizer"):
        assert parts[part]["mean_s"] > 0.0, part
    assert set(result["point_ops"]["ops"]) and all(v["median_s"] > 0 for v in result["point_ops"]["ops"].values())
    assert (out / "geal_bench.md").read_text().startswith("# geal bench")
    # The rasterizer wrapper is removed afterwards.
    import geal_splat

    assert geal_splat.rasterization.__name__ == "rasterization"
