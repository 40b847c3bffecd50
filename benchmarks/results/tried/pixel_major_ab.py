"""A/B of the pixel-major forward (GEAL_PM=1) against the tile accumulator (GEAL_PM=0) in one process.

Usage, in a scratch clone (not main): `git apply benchmarks/results/tried/pixel_major_forward.patch`, then make
the switch read per call in csrc/cpu/rasterize_forward_cpu.h (with #include <cstdlib>):

    const char* pm_env = std::getenv("GEAL_PM");
    const bool by_pixel = !row_mode && K == 0 && !(pm_env && pm_env[0] == '0');

build in place (`python setup.py build_ext --inplace`) and run from elsewhere with PYTHONPATH=<clone>:
`python pixel_major_ab.py baseline,avx2,avx512 20` times the GEAL batch (bench_isa_floors' scene "a"), one
thread, both forwards per path and round with the order alternated, and prints old/new per round.
"""
import os, sys, statistics
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import torch
torch.set_num_threads(1)
import geal_splat
from bench_isa_floors import build_scene, SCENES, Case, cpu_time

paths = sys.argv[1].split(",")
rounds = int(sys.argv[2])
if rounds < 2:
    sys.exit("rounds: expected at least 2 (the quartiles of the per-round ratios need two)")
spec = {k: (s, m) for k, _l, s, m, _f in SCENES}["a"]
case = Case(build_scene(spec[0]), spec[1])
def t(fn, n=3):
    return statistics.median([cpu_time(fn) for _ in range(n)])
res = {(p, op, pm): [] for p in paths for op in ("fwd", "fwdbwd") for pm in "01"}
for p in paths:  # warm-up
    geal_splat.set_isa(p)
    for pm in "01":
        os.environ["GEAL_PM"] = pm; case.gs_fwdbwd()
for r in range(rounds):
    for p in paths:
        geal_splat.set_isa(p)
        for pm in ("01" if r % 2 == 0 else "10"):
            os.environ["GEAL_PM"] = pm
            res[(p, "fwd", pm)].append(t(case.gs_fwd))
            res[(p, "fwdbwd", pm)].append(t(case.gs_fwdbwd))
    print("round", r, os.getloadavg()[0], flush=True)
for p in paths:
    for op in ("fwd", "fwdbwd"):
        old, new = res[(p, op, "0")], res[(p, op, "1")]
        ratios = sorted(o / n for o, n in zip(old, new))
        q = statistics.quantiles(ratios, n=4)
        print(f"{p:8s} {op:7s} old {1e3*statistics.median(old):7.1f} ms new {1e3*statistics.median(new):7.1f} ms "
              f"old/new per round median {statistics.median(ratios):.3f} q1-q3 {q[0]:.3f}-{q[2]:.3f}")
