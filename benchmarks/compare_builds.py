"""Two or more builds of geal_splat on bench_isa_floors' scenes, in alternating subprocesses.

Usage:
    python benchmarks/compare_builds.py CHECKOUT_A CHECKOUT_B [...] [--rounds 3] [--isa avx2]
        [--cases b:fwd b:fwdbwd b20k:fwd b20k:fwdbwd ch17:fwd] [--calls 200]

Each CHECKOUT is a source tree whose geal_splat extension is built in place (``python setup.py
build_ext --inplace``, or a git worktree of another revision). For every round and case, each
checkout runs in its own Python process (PYTHONPATH=CHECKOUT), builds the scene of
benchmarks/bench_isa_floors.py, warms up, and times ``--calls`` calls of the whole
``rasterization()`` (forward under no_grad, or forward + autograd.grad) on one thread with
time.thread_time; it reports the median. Rounds alternate the checkouts so that load from other
jobs falls on all of them alike; the table gives the median over rounds of each checkout's medians
and its ratio to the first checkout. Prints the CPU model and the ISA path each process ran.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, os, statistics, sys, time
import torch
torch.set_num_threads(1)
sys.path.insert(0, os.path.join(os.environ["CHECKOUT"], "benchmarks"))
import bench_isa_floors as B
import geal_splat
if os.environ.get("ISA"):
    geal_splat.set_isa(os.environ["ISA"])
key, passname, calls = sys.argv[1], sys.argv[2], int(sys.argv[3])
if key.startswith("ch"):  # scene (b)'s 2048 Gaussians with another channel count, as bench_isa_floors' channel table
    case = B.Case(B.build_scene(B.channel_scene(int(key[2:]))), "RGB")
else:
    spec = next(s for s in B.SCENES if s[0] == key)
    case = B.Case(B.build_scene(spec[2]), spec[3])
fn = getattr(case, "gs_" + passname)
for _ in range(5):
    fn()
times = []
for _ in range(calls):
    t0 = time.thread_time()
    fn()
    times.append(time.thread_time() - t0)
print(json.dumps({"median": statistics.median(times), "isa": geal_splat.build_info()["isa"],
                  "module": os.path.dirname(geal_splat.__file__)}))
"""


def run_child(checkout: str, key: str, passname: str, calls: int, isa: str | None) -> dict:
    env = dict(os.environ, CHECKOUT=os.path.abspath(checkout), PYTHONPATH=os.path.abspath(checkout))
    if isa:
        env["ISA"] = isa
    # cwd = the checkout: `python -c` puts the working directory first on sys.path.
    out = subprocess.run([sys.executable, "-c", CHILD, key, passname, str(calls)], env=env, check=True,
                         capture_output=True, text=True, cwd=os.path.abspath(checkout)).stdout
    r = json.loads(out.strip().splitlines()[-1])
    if os.path.realpath(os.path.dirname(r["module"])) != os.path.realpath(checkout):
        raise RuntimeError(f"{checkout}: imported geal_splat from {r['module']}")
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkouts", nargs="+", help="source trees with geal_splat built in place (the first is the reference)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--calls", type=int, default=200, help="timed calls per process (the 20k and GEAL scenes take fewer)")
    ap.add_argument("--isa", default=None, help="force this ISA path in every process (default: the CPU's best)")
    ap.add_argument("--cases", nargs="+", default=["b:fwd", "b:fwdbwd", "b20k:fwd", "b20k:fwdbwd"],
                    help="scene:pass pairs; scenes from bench_isa_floors.SCENES, or chD for scene (b)'s Gaussians "
                         "with D channels (ch17: GEAL's training render); passes fwd / fwdbwd")
    args = ap.parse_args(argv)
    if len(args.checkouts) < 2:
        ap.error("give at least two checkouts")
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_isa_floors import cpu_model

    scale = {"b": 1.0, "b20k": 0.5, "a": 0.05}
    medians: dict[tuple[str, int], list[float]] = {}  # (case, checkout index)
    isa_seen: dict[int, str] = {}
    for _ in range(args.rounds):
        for case in args.cases:
            key, passname = case.split(":")
            calls = max(5, int(args.calls * scale.get(key, 1.0)))
            for i, c in enumerate(args.checkouts):
                r = run_child(c, key, passname, calls, args.isa)
                medians.setdefault((case, i), []).append(r["median"])
                isa_seen[i] = r["isa"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"CPU: {cpu_model()}; 1 thread; {args.rounds} alternating rounds; load average {load:.1f} at the end")
    print("| case | " + " | ".join(f"{c} ({isa_seen[i]})" for i, c in enumerate(args.checkouts)) + " |")
    print("|---|" + "---|" * len(args.checkouts))
    for case in args.cases:
        ref = statistics.median(medians[(case, 0)])
        cells = []
        for i in range(len(args.checkouts)):
            m = statistics.median(medians[(case, i)])
            cells.append(f"{m * 1e3:.3f} ms" + ("" if i == 0 else f" ({m / ref:.2f}×)"))
        print(f"| {case} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
