"""The compositing ops alone, forward and backward, of two or more checkouts, in alternating runs.

`compare_builds.py` times whole `rasterization()` calls; a change inside the compositing kernels is
a fraction of those and drowns in the noise of a shared host. This times the two ops on their own,
one thread, on the scenes of bench_isa_floors.py (binning done once outside the timing):

- fwd: `rasterize_to_pixels` with its hit log;
- bwd: `rasterize_to_pixels_backward` reading that log.

Each run is a fresh process per checkout (its own `geal_splat`, found first on PYTHONPATH), and the
checkouts alternate, so a slow minute of the host hits every side. Prints the median thread CPU time
per op and run, and the median over runs with its ratio to the first checkout.

    python benchmarks/time_raster_ops.py /tmp/old_checkout . --scenes b b20k --runs 3

For instruction counts, which do not depend on the host's load, run the worker under callgrind with
two call counts and take the difference (start-up cancels):

    valgrind --tool=callgrind python benchmarks/time_raster_ops.py --worker . --scenes b20k --ops bwd --calls 1
    valgrind --tool=callgrind python benchmarks/time_raster_ops.py --worker . --scenes b20k --ops bwd --calls 4
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def worker(root: str, scenes: list, ops_wanted: list, calls: int, warmup: int) -> dict:
    """Times the ops of `scenes` with the geal_splat of `root`; returns {"scene:op": median ms}."""
    sys.path.insert(0, HERE)
    sys.path.insert(0, os.path.abspath(root))
    import torch

    torch.set_num_threads(1)
    import geal_splat
    from bench_isa_floors import SCENES, Case, build_scene, cpu_time

    found = os.path.dirname(os.path.dirname(os.path.abspath(geal_splat.__file__)))
    if os.path.realpath(found) != os.path.realpath(root):
        raise SystemExit(f"imported geal_splat from {found}, not from the checkout {root}")

    ops = torch.ops.geal_splat
    out = {}
    for name in scenes:
        spec = next((s for s in SCENES if s[0] == name), None)
        if spec is None:
            raise SystemExit(f"unknown scene {name!r}; bench_isa_floors has {[s[0] for s in SCENES]}")
        case = Case(build_scene(spec[2]), spec[3])
        m2, con, dep, radii = case.projected
        W, H = case.scene["width"], case.scene["height"]
        opac, col = case.scene["opacities"], case.scene["colors"]
        # The scene's render mode: a depth channel ("+D", "+ED": the GEAL batch) is composited by the
        # ops themselves, from the projection's depths.
        depth = dep if case.mode.endswith("D") else None
        expected = case.mode.endswith("ED")
        offsets, ids = ops.intersect_tiles(m2, con, opac, dep, radii, W, H, 16)
        fwd_out = ops.rasterize_to_pixels(m2, con, col, opac, depth, None, offsets, ids, W, H, 16, 0, expected, True)
        render_cot = case.cot_render.reshape(fwd_out[0].shape)
        alpha_cot = case.cot_alpha.reshape(fwd_out[1].shape)

        def fwd():
            ops.rasterize_to_pixels(m2, con, col, opac, depth, None, offsets, ids, W, H, 16, 0, expected, True)

        def bwd():
            ops.rasterize_to_pixels_backward(m2, con, col, opac, depth, None, offsets, ids, W, H, 16, expected,
                                             render_cot, alpha_cot, fwd_out[4], fwd_out[5], fwd_out[6])

        for op_name, fn in (("fwd", fwd), ("bwd", bwd)):
            if op_name not in ops_wanted:
                continue
            for _ in range(warmup):
                fn()
            out[f"{name}:{op_name}"] = statistics.median(cpu_time(fn) for _ in range(calls)) * 1e3
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("roots", nargs="*", help="checkouts (folders holding a built geal_splat)")
    parser.add_argument("--scenes", nargs="+", default=["b", "b20k"], help="scene keys of bench_isa_floors.py")
    parser.add_argument("--ops", nargs="+", default=["fwd", "bwd"], choices=["fwd", "bwd"])
    parser.add_argument("--runs", type=int, default=3, help="alternating runs per checkout")
    parser.add_argument("--calls", type=int, default=300, help="timed calls per op and run")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--worker", action="store_true", help="time in this process, with the first root only")
    args = parser.parse_args(argv)
    if not args.roots:
        parser.error("give at least one checkout")
    if args.worker:
        print(json.dumps(worker(args.roots[0], args.scenes, args.ops, args.calls, args.warmup)))
        return 0
    results = [[] for _ in args.roots]  # per checkout (a list: one may be given twice, as a control)
    for run in range(args.runs):
        for side, root in enumerate(args.roots):
            env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.path.abspath(root))
            cmd = [sys.executable, os.path.abspath(__file__), "--worker", root, "--scenes", *args.scenes, "--ops",
                   *args.ops, "--calls", str(args.calls), "--warmup", str(args.warmup)]
            line = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
            figures = json.loads(line)
            results[side].append(figures)
            print(f"run {run + 1} {root}: " + "  ".join(f"{k} {v:.3f} ms" for k, v in figures.items()), flush=True)
    keys = list(results[0][0])
    print("\n| op | " + " | ".join(args.roots) + " |")
    print("|---|" + "---|" * len(args.roots))
    for key in keys:
        medians = [statistics.median(r[key] for r in runs) for runs in results]
        cells = [f"{m:.3f} ms" + ("" if side == 0 else f" ({m / medians[0]:.2f}×)") for side, m in enumerate(medians)]
        print(f"| {key} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
