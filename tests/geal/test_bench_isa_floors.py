"""benchmarks/bench_isa_floors.py: the scalar yardstick renders what geal_splat renders, and a short run
writes its tables under the chosen name for every ISA path this CPU runs."""
import collections
import json
import os
import platform
import subprocess
import sys

import numpy as np
import pytest
import torch

from script_loader import REPO, load_script

import geal_splat

BENCHMARKS = os.path.join(REPO, "benchmarks")


def run_with_benchmarks_importable(fn):
    """fn(bench_isa_floors module), with benchmarks/ on sys.path (the script imports its siblings)."""
    sys.path.insert(0, BENCHMARKS)
    try:
        return fn(load_script("benchmarks/bench_isa_floors.py"))
    finally:
        sys.path.remove(BENCHMARKS)


def test_scalar_baseline_gradients_match_geal_splat_backward():
    """The baseline's backward (dL/d means2d, conics, opacities, colours) equals geal_splat's kernel
    backward on the same projected Gaussians: the yardstick computes the same thing."""
    scene = dict(objects=1, object=2, gaussians=256, channels=3, views=[1])
    case = run_with_benchmarks_importable(lambda bench: bench.Case(bench.build_scene(scene), "RGB"))
    assert case.check() < 1e-5
    ops = torch.ops.geal_splat
    m2, con, dep, radii = case.projected
    opac = (case.scene["opacities"] * (radii > 0)).contiguous()
    col = case.scene["colors"]
    off, ids = ops.intersect_tiles(m2, con, opac, dep, radii, 112, 112, 16)
    out = ops.rasterize_to_pixels(m2, con, col, opac, None, None, off, ids, 112, 112, 16, 0, False, True)
    grads = ops.rasterize_to_pixels_backward(m2, con, col, opac, None, None, off, ids, 112, 112, 16, False,
                                             case.cot_render.reshape(out[0].shape).contiguous(),
                                             case.cot_alpha.reshape(out[1].shape).contiguous(), out[4], out[5], out[6])
    case.base.forward()
    base = case.base.backward(case.v_out, case.v_alpha)
    names = ("means2d", "conics", "colors", "opacities")
    ours = dict(zip(names, grads[:4]))
    for name in names:
        ref = base[name]
        got = ours[name].reshape(ref.shape).numpy()
        assert np.abs(ref).max() > 0, name
        scale = max(1.0, float(np.abs(ref).max()))
        assert np.abs(got - ref).max() <= 1e-4 * scale, name
    case.base.free()


def test_short_run_writes_named_tables_for_every_path(tmp_path):
    argv = ["--quick", "--repeats", "1", "--contention-repeats", "1", "--out", str(tmp_path), "--name", "floors_test"]
    assert run_with_benchmarks_importable(lambda bench: bench.main(argv)) == 0
    doc = json.loads((tmp_path / "floors_test.json").read_text())
    paths = geal_splat.build_info()["isa_available"]
    assert doc["paths"] == paths
    for scene in doc["scenes"]:
        assert scene["max_render_diff"] < 1e-5
        assert {(r["path"], r["pass"]) for r in scene["rows"]} == {(p, q) for p in paths for q in ("fwd", "fwdbwd")}
        assert all(r["geal_splat_s"] > 0 and r["scalar_s"] > 0 for r in scene["rows"])
        for r in scene["rows"]:  # one round: its own ratio is the ratio of the medians, and the whole interval
            rr = r["round_speedup"]
            assert rr["rounds"] == 1 and rr["low"] == rr["median"] == rr["high"]
            assert rr["median"] == pytest.approx(r["speedup"])
    assert set(doc["contention"]["paths"]) == set(paths)
    md = (tmp_path / "floors_test.md").read_text()
    assert "ratio to control" in md and doc["cpu"] in md
    assert doc["allocator"] == "glibc's defaults" and "Allocator (both sides, one process): glibc's defaults" in md
    assert not any(".tmp" in name for name in os.listdir(tmp_path))


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_kept_allocator_run_says_so(tmp_path):
    """--allocator kept applies the trainer's glibc settings in its own process and records them (in a
    subprocess: mallopt would stay in force for the rest of this test session)."""
    script = os.path.join(REPO, "benchmarks", "bench_isa_floors.py")
    subprocess.run([sys.executable, script, "--quick", "--repeats", "1", "--contention-repeats", "1", "--out",
                    str(tmp_path), "--name", "kept_test", "--allocator", "kept"], check=True, capture_output=True,
                   env=dict(os.environ, PYTHONPATH=REPO), timeout=600)
    doc = json.loads((tmp_path / "kept_test.json").read_text())
    assert doc["allocator"].startswith("geal.allocator.keep_freed_memory()")
    assert all(r["speedup"] > 0 for s in doc["scenes"] for r in s["rows"])
    assert not any(".tmp" in name for name in os.listdir(tmp_path))


def test_round_ratios_pair_each_round():
    """The per-round speed-up divides the times of one round, not medians of different rounds: a
    machine that got twice as slow half way through gives the same ratio in every round."""
    bench = load_script("benchmarks/bench_isa_floors.py")
    rounds = {("scalar", "fwd"): [3.0, 3.0, 6.0, 6.0, 6.0], ("avx2", "fwd"): [1.0, 1.0, 2.0, 2.0, 2.0]}
    r = bench.round_ratios(rounds, "avx2", "fwd")
    assert r == {"median": 3.0, "low": 3.0, "high": 3.0, "rounds": 5}
    rounds[("avx2", "fwd")] = [1.0, 1.5, 2.0, 3.0, 2.0]  # ratios 3, 2, 3, 2, 3
    r = bench.round_ratios(rounds, "avx2", "fwd")
    assert r["median"] == 3.0 and 2.0 <= r["low"] <= r["median"] <= r["high"] <= 3.0


@pytest.mark.parametrize("sides", [["avx2", "scalar"], ["avx2", "avx512", "scalar"],
                                   ["baseline", "avx2", "avx512", "scalar"]])
def test_round_order_lets_every_side_follow_every_other(sides):
    """No path always runs right after the scalar baseline (whose freed buffers the next call pays
    for in page faults): within a cycle of rounds every side runs once per round, and every side
    comes right after every other side equally often."""
    bench = load_script("benchmarks/bench_isa_floors.py")
    cycle = len(sides) if len(sides) % 2 == 0 else 2 * len(sides)
    orders = [bench.round_order(sides, r) for r in range(cycle)]
    assert all(sorted(o) == sorted(sides) for o in orders)
    follows = collections.Counter((a, b) for o in orders for a, b in zip(o, o[1:]))
    pairs = [(a, b) for a in sides for b in sides if a != b]
    assert set(follows) == set(pairs)
    assert len(set(follows[p] for p in pairs)) == 1
    assert bench.round_order(sides, cycle) == orders[0]


def test_order_effect_times_each_call_after_each_predecessor(capsys):
    """benchmarks/order_effect.py times both sides after both predecessors, every round, and refuses
    an unknown scene."""
    probe = load_script("benchmarks/order_effect.py")
    assert probe.main(["--scene", "b", "--rounds", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "fwd+bwd" in lines[0] and "2 rounds" in lines[0]
    names = [line.split(" median")[0].strip() for line in lines[1:]]
    assert sorted(names) == sorted(f"{a} after {b}" for a in ("geal_splat", "scalar") for b in ("geal_splat", "scalar"))
    for line in lines[1:]:
        times = [float(t) for t in line.split("rounds")[1].split()]
        assert len(times) == 2 and all(t > 0 for t in times)
    with pytest.raises(SystemExit):
        probe.main(["--scene", "nope"])


def test_floor_holds_only_when_both_figures_reach_it():
    """The verdict needs the ratio of the medians and the per-round median at the floor: a drift of the
    machine during a run can lift one of them alone."""
    bench = load_script("benchmarks/bench_isa_floors.py")
    assert bench.floor_holds(4.2, {"median": 3.74}, 4.0) is False
    assert bench.floor_holds(3.9, {"median": 4.1}, 4.0) is False
    assert bench.floor_holds(4.1, {"median": 4.0}, 4.0) is True
    assert bench.floor_holds(4.1, None, 4.0) is True
    assert bench.floor_holds(1.0, {"median": 1.0}, None) is None


def test_compare_builds_times_each_checkout_in_its_own_process(capsys):
    """benchmarks/compare_builds.py: every checkout is timed with its own geal_splat (the script
    refuses a process that imported another one), and the table gives each one's ratio to the first."""
    compare = load_script("benchmarks/compare_builds.py")
    assert compare.main([REPO, REPO, "--rounds", "1", "--calls", "3", "--cases", "b:fwd", "ch5:fwdbwd"]) == 0
    out = capsys.readouterr().out
    assert "CPU:" in out
    for case in ("b:fwd", "ch5:fwdbwd"):  # a floors scene, and (b)'s Gaussians with 5 channels
        row = next(line for line in out.splitlines() if line.startswith(f"| {case} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 3 and cells[1].endswith(" ms") and cells[2].endswith("×)")


def test_time_raster_ops_times_each_checkout_and_refuses_another_geal_splat(capsys, tmp_path):
    """benchmarks/time_raster_ops.py: the compositing ops of each checkout in its own process, with
    each one's ratio to the first; a worker whose geal_splat is not the checkout's refuses to time."""
    timer = load_script("benchmarks/time_raster_ops.py")
    assert timer.main([REPO, REPO, "--runs", "1", "--calls", "2", "--warmup", "1", "--scenes", "b"]) == 0
    out = capsys.readouterr().out
    for op in ("fwd", "bwd"):
        row = next(line for line in out.splitlines() if line.startswith(f"| b:{op} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 3 and cells[1].endswith(" ms") and cells[2].endswith("×)")
    env = dict(os.environ, PYTHONPATH=REPO)
    done = subprocess.run([sys.executable, os.path.join(BENCHMARKS, "time_raster_ops.py"), "--worker", str(tmp_path),
                           "--scenes", "b", "--calls", "1", "--warmup", "0"], env=env, capture_output=True, text=True)
    assert done.returncode != 0 and "not from the checkout" in done.stderr


def test_time_raster_ops_composites_the_depth_channel_of_an_expected_depth_scene(monkeypatch):
    """time_raster_ops' worker runs a scene in its render mode: the GEAL batch is RGB+ED, and its ops
    take the depths (the cotangents have D + 1 channels; without them the worker failed on it)."""
    timer = load_script("benchmarks/time_raster_ops.py")
    monkeypatch.syspath_prepend(BENCHMARKS)  # the worker imports its scenes from bench_isa_floors
    import bench_isa_floors

    tiny = ("ed", "tiny RGB+ED", dict(objects=1, object=0, gaussians=64, channels=5, views=[0]), "RGB+ED", {})
    monkeypatch.setattr(bench_isa_floors, "SCENES", bench_isa_floors.SCENES + [tiny])
    times = timer.worker(REPO, ["ed"], ["fwd", "bwd"], calls=1, warmup=0)
    assert set(times) == {"ed:fwd", "ed:bwd"} and all(t > 0 for t in times.values())


def test_scalar_baseline_flags_times_every_build(capsys):
    """benchmarks/scalar_baseline_flags.py: the yardstick compiled with each set of flags, each timed."""
    script = load_script("benchmarks/scalar_baseline_flags.py")  # puts benchmarks/ on sys.path
    import scalar_baseline

    before = scalar_baseline.library()
    assert script.main(["--scene", "b", "--repeats", "1"]) == 0
    assert scalar_baseline.library() is before  # the usual build is back for later users
    out = capsys.readouterr().out
    for name in script.BUILDS:
        for p in ("fwd", "fwdbwd"):
            assert any(line.startswith(name) and f" {p} " in line for line in out.splitlines()), (name, p)
    with pytest.raises(SystemExit, match="--scene"):
        script.main(["--scene", "nope"])


def test_channel_table_names_the_kernels_the_extension_uses():
    """The channel table's kernel names follow kRowModeMaxChannels of the C++ forward, per level."""
    import re

    with open(os.path.join(REPO, "csrc", "cpu", "rasterize_forward_cpu.h")) as f:
        line = next(l for l in f if l.startswith("constexpr int64_t kRowModeMaxChannels"))
    avx512, avx2, rest = (int(x) for x in re.findall(r"\? (\d+) : GEAL_SPLAT_ISA_LEVEL == 2 \? (\d+) : (\d+);", line)[0])
    bench = run_with_benchmarks_importable(lambda b: b)
    assert bench.ROW_MODE_MAX_CHANNELS == {"baseline": rest, "avx2": avx2, "avx512": avx512}
    assert bench.forward_kernel(4, "avx2") == "rows (compile-time D)"
    assert bench.forward_kernel(avx2, "avx2") == "rows (run-time D)"
    assert bench.forward_kernel(avx2 + 1, "avx2") == "hit list"
    assert bench.forward_kernel(rest + 1, "baseline") == "hit list"
