"""Find stack traffic in the innermost loops of the compositing kernels, per ISA path.

Usage:
    python benchmarks/check_stack_traffic.py [LIBRARY_OR_OBJECT] [--pattern REGEX] [--verbose]

Disassembles (``objdump -d -C``) the built extension (default: geal_splat's _C library) and, for
every function whose demangled name matches --pattern (default: the blend, the forward and the
backward tile of every ISA namespace), finds its innermost loops: a backward branch at address s
to target t < s makes [t, s] a loop (all back edges to one target are one loop), and a loop is
innermost when no other loop starts inside it. Within those ranges it counts the instructions
that read or write memory through %rsp or %rbp (spills and reloads; ``lea`` computes an address
and is not counted). A count of 0 for a function means its inner loops keep everything in
registers. Exit status 1 when any matched function of an ISA kernel namespace has stack traffic
in an inner loop.

The loops are found from the machine code only, so "inner loop" means the loops the compiler
emitted: for blend_gaussian the row loop (and its two-row body), for backward_tile the per-hit
geometry loop of hit_geometry_grad (inlined there) and the per-pixel loops.
"""
from __future__ import annotations

import argparse
import glob
import os
import re
import subprocess
import sys
from collections import defaultdict

DEFAULT_PATTERN = r"geal_splat::cpu::isa_\w+::(blend_gaussian|backward_tile|rasterize_forward_impl)"
FUNC = re.compile(r"^([0-9a-f]+) <(.*)>:$")
INSN = re.compile(r"^\s*([0-9a-f]+):\s+(.*)$")
BRANCH = re.compile(r"^(j[a-z]+|loop\w*)\s+([0-9a-f]+)\b")
STACK = re.compile(r"\(%(rsp|rbp)\b")


def default_library() -> str:
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    found = sorted(glob.glob(os.path.join(here, "geal_splat", "_C*.so")))
    if not found:
        sys.exit("no geal_splat/_C*.so: build the extension first (pip install -e .) or pass a path")
    return found[0]


def functions(path: str, pattern: re.Pattern):
    """Yields (name, [(address, instruction text)]) for the matching functions of `path`."""
    out = subprocess.run(["objdump", "-d", "-C", "--no-show-raw-insn", path], check=True, capture_output=True,
                         text=True).stdout
    name, body = None, []
    for line in out.splitlines():
        m = FUNC.match(line)
        if m:
            if name is not None:
                yield name, body
            name, body = (m.group(2), []) if pattern.search(m.group(2)) else (None, [])
            continue
        if name is None:
            continue
        m = INSN.match(line)
        if m:
            body.append((int(m.group(1), 16), m.group(2).strip()))
    if name is not None:
        yield name, body


def inner_loops(body):
    """[(start, end)] address ranges of the innermost loops."""
    ends = defaultdict(int)
    for addr, text in body:
        m = BRANCH.match(text)
        if m:
            target = int(m.group(2), 16)
            if target <= addr:
                ends[target] = max(ends[target], addr)
    loops = sorted(ends.items())
    return [(t, e) for t, e in loops if not any(t < t2 <= e for t2, _ in loops if t2 != t)]


def stack_accesses(body, loops):
    hits = []
    for addr, text in body:
        if any(t <= addr <= e for t, e in loops) and STACK.search(text) and not text.startswith("lea"):
            hits.append((addr, text))
    return hits


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library", nargs="?", help="shared library or object file (default: geal_splat's _C)")
    ap.add_argument("--pattern", default=DEFAULT_PATTERN, help="regex on demangled function names")
    ap.add_argument("--verbose", action="store_true", help="print the offending instructions")
    args = ap.parse_args(argv)
    path = args.library or default_library()
    pattern = re.compile(args.pattern)
    per_isa = defaultdict(lambda: [0, 0, 0])  # functions, loop instructions, stack accesses
    bad = []
    for name, body in functions(path, pattern):
        loops = inner_loops(body)
        hits = stack_accesses(body, loops)
        isa = re.search(r"isa_(\w+)::", name).group(1)
        n_insn = sum(1 for addr, _ in body if any(t <= addr <= e for t, e in loops))
        per_isa[isa][0] += 1
        per_isa[isa][1] += n_insn
        per_isa[isa][2] += len(hits)
        if hits:
            bad.append((name, loops, hits))
    print(f"{path}")
    print(f"{'ISA':10} {'functions':>9} {'inner-loop insns':>16} {'stack accesses':>14}")
    for isa, (nf, ni, ns) in sorted(per_isa.items()):
        print(f"{isa:10} {nf:9d} {ni:16d} {ns:14d}")
    for name, loops, hits in bad:
        print(f"\n{len(hits)} stack accesses in the inner loops of {name[:160]}")
        if args.verbose:
            print("  loops: " + ", ".join(f"{t:x}-{e:x}" for t, e in loops))
            for addr, text in hits:
                print(f"  {addr:x}: {text}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
