"""What geal_splat's pool of large outputs (csrc/large_alloc.h) saves a call, in one process (issue 9).

Times geal_splat's fwd+bwd of one bench_isa_floors scene with the pool on and off, alternating round by
round (1 thread, thread CPU time). Each timed call follows an untimed one with the same setting, so an
"on" call finds the blocks its predecessor freed and an "off" call faults in fresh memory, as every
call of its kind would. The scalar baseline is timed after each setting too, as the yardstick both are
read against (it allocates its outputs with numpy on every call, and a pool holding memory could
change what that costs).

    python benchmarks/memory_pool_effect.py [--scene a] [--rounds 7] [--isa avx512] [--allocator kept]

Prints the median per setting, each round's on/off ratio and its median.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def measure(case, rounds: int, pool_bytes: int) -> dict:
    """{'pool on' | 'pool off' | 'scalar, pool on' | 'scalar, pool off': [seconds per round]}: the
    baseline is timed after each setting's calls too, since a pool that holds memory could change what
    the baseline's own fresh allocations cost."""
    import geal_splat
    from bench_isa_floors import cpu_time

    out = {"pool on": [], "pool off": [], "scalar, pool on": [], "scalar, pool off": []}
    try:
        for _ in range(rounds):
            for name, cap in (("pool on", pool_bytes), ("pool off", 0)):
                geal_splat._C.configure_memory_pool(-1, cap)
                case.gs_fwdbwd()  # fills the pool (on) or leaves it empty (off) as the timed call's predecessor
                out[name].append(cpu_time(case.gs_fwdbwd))
                out[f"scalar, {name}"].append(cpu_time(case.base_fwdbwd))
    finally:
        geal_splat._C.configure_memory_pool(-1, pool_bytes)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="a", help="a key of bench_isa_floors.SCENES (b, b20k, a)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--isa", default=None, help="force an ISA path (default: the widest this CPU runs)")
    ap.add_argument("--allocator", default="default", help="bench_isa_floors --allocator (default or kept)")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        raise SystemExit(f"--rounds must be >= 1, got {args.rounds}")
    import torch

    import bench_isa_floors as floors
    import geal_splat

    scenes = {key: (spec, mode) for key, _, spec, mode, _ in floors.SCENES}
    if args.scene not in scenes:
        raise SystemExit(f"--scene must be one of {sorted(scenes)}, got {args.scene!r}")
    floors.use_allocator(args.allocator)
    if args.isa:
        geal_splat.set_isa(args.isa)
    torch.set_num_threads(1)
    spec, mode = scenes[args.scene]
    case = floors.Case(floors.build_scene(spec), mode)
    _, pool_bytes = geal_splat._C.configure_memory_pool(-1, -1)
    if pool_bytes == 0:
        raise SystemExit("the pool is off in this process (GEAL_SPLAT_POOL_MB=0): nothing to compare")
    times = measure(case, args.rounds, pool_bytes)
    print(f"scene {args.scene}, path {geal_splat.current_isa()}, {floors.cpu_model()}, {args.rounds} rounds, "
          f"allocator {args.allocator}, pool limit {pool_bytes >> 20} MB")
    for name, values in times.items():
        print(f"  {name:16s} median {statistics.median(values) * 1e3:8.1f} ms   rounds "
              + " ".join(f"{v * 1e3:.1f}" for v in values))
    ratios = [off / on for on, off in zip(times["pool on"], times["pool off"])]
    print(f"  off / on per round: {' '.join(f'{r:.3f}' for r in ratios)}; median {statistics.median(ratios):.3f}")
    ratio = {name: statistics.median(times[f"scalar, {name}"]) / statistics.median(times[name])
             for name in ("pool on", "pool off")}
    print(f"  scalar baseline / geal_splat, each after the same setting: pool on {ratio['pool on']:.2f}x, "
          f"pool off {ratio['pool off']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
