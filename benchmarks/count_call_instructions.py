"""Instructions per ``rasterization()`` call of a tiny scene, per checkout, counted by callgrind.

The fixed cost of a call (argument checks, the Python around the ops, the dispatcher, autograd's
nodes) is a few hundred microseconds: a fifth of scene (b)'s fwd+bwd. Timing a change of a few
microseconds needs a quiet machine; an instruction count does not. For each checkout this runs
``valgrind --tool=callgrind`` twice on a process that renders a 4-Gaussian, 16x16 scene forward and
backward (``autograd.grad`` of render and alpha) ``--calls`` and ``11 * --calls`` times, and prints
the difference divided by ``10 * --calls``: the steady-state instructions of one call, start-up and
warm-up cancelled. Needs valgrind; each checkout takes a few minutes (torch's import under
callgrind).

    python benchmarks/count_call_instructions.py CHECKOUT_A [CHECKOUT_B ...] [--calls 20] [--no-grad]
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))

# The measured process: imports the checkout's geal_splat (PYTHONPATH) and renders n times.
CALLS = r"""
import sys, torch
torch.set_num_threads(1)
import geal_splat
sys.path.insert(0, {tests!r})
from splat_scene import make_scene
s = make_scene(n=4, n_cams=1, width=16, height=16, dtype=torch.float32, spread=0.3)
grad = {grad!r}
leaves = {{k: s[k].clone().requires_grad_(grad) for k in ("means", "quats", "scales", "opacities", "colors")}}
fixed = dict(viewmats=s["viewmats"], Ks=s["Ks"], width=16, height=16)
r, a, _ = geal_splat.rasterization(**leaves, **fixed)
cot = [torch.ones_like(r), torch.ones_like(a)]
assert geal_splat.__file__.startswith({checkout!r}), geal_splat.__file__
for _ in range(int(sys.argv[1])):
    r, a, _ = geal_splat.rasterization(**leaves, **fixed)
    if grad:
        torch.autograd.grad([r, a], list(leaves.values()), grad_outputs=cot)
"""


def instructions(checkout: str, calls: int, grad: bool) -> int:
    """Total instructions (callgrind's 'I refs') of one process making `calls` renders."""
    with tempfile.TemporaryDirectory(prefix="geal-callgrind-") as tmp:
        script = os.path.join(tmp, "calls.py")
        with open(script, "w", encoding="utf-8") as f:
            f.write(CALLS.format(tests=os.path.join(os.path.dirname(HERE), "tests", "geal_splat"), grad=grad,
                                 checkout=os.path.abspath(checkout)))
        done = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/out", sys.executable,
                               script, str(calls)], cwd=tmp, capture_output=True, text=True,
                              env=dict(os.environ, PYTHONPATH=os.path.abspath(checkout)))
        if done.returncode != 0:
            raise SystemExit(f"callgrind run failed in {checkout}:\n{done.stderr[-3000:]}")
        match = re.search(r"I\s+refs:\s+([\d,]+)", done.stderr)
        if not match:
            raise SystemExit(f"no instruction count in callgrind's output:\n{done.stderr[-2000:]}")
        return int(match.group(1).replace(",", ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkouts", nargs="+", help="source trees with geal_splat built in place (the first is the reference)")
    ap.add_argument("--calls", type=int, default=20, help="calls of the shorter run (the longer makes 11x as many)")
    ap.add_argument("--no-grad", action="store_true", help="forward only, no tensor requires grad")
    args = ap.parse_args(argv)
    counts = []
    for checkout in args.checkouts:
        short = instructions(checkout, args.calls, not args.no_grad)
        long = instructions(checkout, 11 * args.calls, not args.no_grad)
        counts.append((long - short) / (10 * args.calls))
        ratio = f" ({counts[-1] / counts[0]:.3f}x)" if len(counts) > 1 else ""
        print(f"{checkout}: {counts[-1]:,.0f} instructions per {'forward' if args.no_grad else 'fwd+bwd'} call{ratio}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
