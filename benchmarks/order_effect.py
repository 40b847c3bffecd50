"""Does a timed call pay for the call before it? (issue 9: the fairness of bench_isa_floors' rounds)

Times geal_splat's and the scalar baseline's fwd+bwd of one bench_isa_floors scene, each right after
a call of itself and right after a call of the other, interleaved in one process (1 thread, thread
CPU time). With glibc's defaults a large freed buffer goes back to the OS, so a call that follows one
which freed hundreds of MB faults in and zeroes fresh pages. On the Zen 5 EPYC (2026-12-25, avx512,
scene a, 5 rounds, two runs) geal_splat right after the baseline took up to 468 and 799 ms in single
rounds, against at most 297 and 583 ms right after itself; under `--allocator kept` its medians after
either call were within 1% of each other (263.5 / 265.2 and 273.1 / 275.4 ms), and no round after the
baseline stood out. bench_isa_floors therefore rotates the order of its rounds (round_order).

    python benchmarks/order_effect.py [--scene a] [--rounds 5] [--isa avx512] [--allocator kept]

Prints one line per (call, predecessor): the median and every round's time.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def measure(case, rounds: int) -> dict:
    """{'<who> after <predecessor>': [seconds per round]} for who, predecessor in {geal_splat, scalar}."""
    from bench_isa_floors import cpu_time

    calls = {"geal_splat": case.gs_fwdbwd, "scalar": case.base_fwdbwd}
    for fn in calls.values():  # warm-up
        fn()
    out = {}
    for _ in range(rounds):
        # Each timed call follows the call named after "after"; the sequence covers the four pairs.
        calls["geal_splat"]()
        out.setdefault("geal_splat after geal_splat", []).append(cpu_time(calls["geal_splat"]))
        out.setdefault("scalar after geal_splat", []).append(cpu_time(calls["scalar"]))
        out.setdefault("scalar after scalar", []).append(cpu_time(calls["scalar"]))
        out.setdefault("geal_splat after scalar", []).append(cpu_time(calls["geal_splat"]))
    return out


def main(argv=None) -> int:
    import bench_isa_floors as floors

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="a", help="a key of bench_isa_floors.SCENES (b, b20k, a)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--isa", default=None, help="the geal_splat path (default: the one in use)")
    ap.add_argument("--allocator", choices=sorted(floors.ALLOCATORS), default="default")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")
    scenes = {s[0]: s for s in floors.SCENES}
    if args.scene not in scenes:
        ap.error(f"--scene must be one of {sorted(scenes)}, got {args.scene!r}")
    floors.use_allocator(args.allocator)
    import torch

    import geal_splat

    torch.set_num_threads(1)
    if args.isa:
        geal_splat.set_isa(args.isa)
    _, label, spec, mode, _ = scenes[args.scene]
    case = floors.Case(floors.build_scene(spec), mode)
    print(f"{label}, fwd+bwd, path {geal_splat.build_info()['isa']}, allocator {args.allocator}, "
          f"{args.rounds} rounds, thread CPU time")
    for name, times in measure(case, args.rounds).items():
        print(f"{name:28s} median {statistics.median(times) * 1e3:9.2f} ms  rounds "
              + " ".join(f"{t * 1e3:.1f}" for t in times))
    case.base.free()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
