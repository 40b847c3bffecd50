"""benchmarks/bench_rasterizer.py: its kernel breakdown calls the ops as autograd does (a change of an
op's outputs broke it once without any test noticing: the backward gained absgrad's seventh output)."""
import sys

import pytest

from script_loader import REPO, load_script

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED"])
def test_kernel_breakdown_times_every_part(render_mode):
    bench = load_script("benchmarks/bench_rasterizer.py")
    sys.path.insert(0, f"{REPO}/benchmarks")
    try:
        from geal_workload import geal_batch
    finally:
        sys.path.remove(f"{REPO}/benchmarks")
    import torch

    scene = geal_batch(n_objects=1, n_points=256, n_views=2, width=32, height=24, channels=3, seed=0)
    cfg = {"tile_size": 16, "render_mode": render_mode, "warmup": 0, "repeats": 1, "min_time": 0.0}
    result = bench._breakdown(cfg, scene, torch)
    assert list(result["parts"]) == ["projection", "intersection (binning + sort)", "blend forward",
                                     "blend backward", "projection backward"]
    assert all(part["n_runs"] == 1 and part["median_s"] > 0 for part in result["parts"].values())
    assert result["n_images"] == 2 and result["n_intersections"] > 0 and result["n_hits"] > 0
    assert result["log_kept"] and result["blend_channels"] == (3 if render_mode == "RGB" else 4)


def test_resume_with_only_keeps_the_other_groups(tmp_path):
    """--resume --only G re-runs (or reuses) group G and carries every other finished run over: the
    rewritten JSON used to hold group G alone, and the report lost the rest."""
    import argparse
    import json

    bench = load_script("benchmarks/bench_rasterizer.py")
    cfgs = bench.configurations(True)
    done = lambda c: {**c, "result": {"median_s": 1e-3}}  # noqa: E731  a finished run
    previous = [done(c) for c in cfgs if c["group"] == "breakdown"]  # all reused: nothing is run again
    other = next(c for c in cfgs if c["group"] == "a")
    previous.append(done(other))
    (tmp_path / "bench_rasterizer.json").write_text(json.dumps({"runs": previous}))
    args = argparse.Namespace(quick=True, out=str(tmp_path), resume=True, only="breakdown", refresh=None,
                              timeout=60, oracle_budget=10)
    doc = bench.run_all(args)
    keys = [r["key"] for r in doc["runs"]]
    assert other["key"] in keys and len(keys) == len(previous) == len(set(keys))
    saved = json.loads((tmp_path / "bench_rasterizer.json").read_text())
    assert [r["key"] for r in saved["runs"]] == keys
