"""Does the scalar yardstick's speed depend on how the compiler vectorises it? (issue 9)

bench_isa_floors.py compares every ISA path against benchmarks/scalar_baseline, built with
``g++ -O3 -march=native``: on an AVX2 machine GCC may auto-vectorise the baseline's channel loops
with AVX2, which would make the yardstick of the SSE2 (`baseline`) path stronger than that path's own
instruction set. This script builds the same source with other flags and times each build on the
floors' scenes, interleaved round by round in one process (1 thread, median thread CPU time).

    python benchmarks/scalar_baseline_flags.py [--scene b] [--repeats 15]

Prints one line per (build, pass); nothing is written.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

BUILDS = {
    "native": ["-O3", "-march=native"],
    "x86-64-v2": ["-O3", "-march=x86-64-v2"],
    "native, no auto-vectorisation": ["-O3", "-march=native", "-fno-tree-vectorize"],
}


def load_build(flags: list, tag: str):
    """A fresh copy of the scalar_baseline module whose library is compiled with `flags`."""
    spec = importlib.util.spec_from_file_location(f"scalar_baseline_{tag}",
                                                  os.path.join(HERE, "scalar_baseline", "__init__.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.FLAGS = [*flags, "-std=c++17", "-shared", "-fPIC"]
    return module.library()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="b", help="a key of bench_isa_floors.SCENES (b, b20k, a)")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    import torch

    import bench_isa_floors as floors
    import scalar_baseline

    torch.set_num_threads(1)
    scene = {key: (spec, mode) for key, _, spec, mode, _ in floors.SCENES}
    if args.scene not in scene:
        raise SystemExit(f"--scene must be one of {sorted(scene)}, got {args.scene!r}")
    spec, mode = scene[args.scene]
    case = floors.Case(floors.build_scene(spec), mode)
    libraries = {name: load_build(flags, str(i)) for i, (name, flags) in enumerate(BUILDS.items())}
    times = {}
    default = scalar_baseline.library()
    try:
        for _ in range(args.repeats):
            for name, library in libraries.items():
                scalar_baseline._lib = library  # the rasterizer object calls library() on every pass
                for p in ("fwd", "fwdbwd"):
                    times.setdefault((name, p), []).append(floors.cpu_time(getattr(case, f"base_{p}")))
    finally:
        scalar_baseline._lib = default  # later users of scalar_baseline in this process get the usual build
    print(f"CPU: {floors.cpu_model()}; scene {args.scene}; median of {args.repeats} interleaved rounds")
    reference = {p: statistics.median(times[("native", p)]) for p in ("fwd", "fwdbwd")}
    for (name, p), values in times.items():
        median = statistics.median(values)
        print(f"{name:32s} {p:7s} {median * 1e3:8.2f} ms  ({median / reference[p]:.2f}x of native)")
    case.base.free()
    return 0


if __name__ == "__main__":
    sys.exit(main())
