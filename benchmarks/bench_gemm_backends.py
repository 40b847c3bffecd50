"""float32 matmul throughput of aten (MKL on x86 wheels) against oneDNN, on GEAL's training shapes.

geal.models.linear routes the model's linear layers through oneDNN because MKL takes its AVX2 path
on AMD CPUs. This measures both backends on the shapes of the quickstart's stage-2 step (per-point
projections of 3 clouds x 2048 points, the alignment blocks' 8 x 128 rows, the text tokens) in the
three forms a linear layer needs: the forward ``X W^T``, the input gradient ``dY W`` (a transposed
weight) and the weight gradient ``dY^T X`` (two transposed operands). Rounds alternate the backends;
the figures are medians of the wall time per call, with the speed-up of each round.

    python benchmarks/bench_gemm_backends.py --threads 1 2

Writes --out/gemm_backends.json and .md (atomically).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

# (M, K, N): rows, inner dimension, outputs of a linear layer in the quickstart's width-512 step
SHAPES = [(6144, 512, 512), (6144, 515, 512), (1024, 512, 1024), (1024, 512, 512), (320, 512, 512),
          (128, 512, 512), (40, 512, 512)]
FORMS = ("forward", "grad_input", "grad_weight")


def operands(form: str, M: int, K: int, N: int, generator):
    """(a, b) with a @ b.T the product one linear layer [M, K] -> [M, N] needs in `form`."""
    import torch

    x, w = torch.randn(M, K, generator=generator), torch.randn(N, K, generator=generator)
    dy = torch.randn(M, N, generator=generator)
    if form == "forward":
        return x, w  # X W^T
    if form == "grad_input":
        return dy, w.t()  # dY W
    return dy.t(), x.t()  # dY^T X


def time_call(fn, repeats: int) -> float:
    fn()
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def measure(threads: int, rounds: int, repeats: int) -> list:
    import torch
    import torch.nn.functional as F

    torch.set_num_threads(threads)
    onednn = torch.ops.mkldnn._linear_pointwise
    g = torch.Generator().manual_seed(0)
    rows = []
    for M, K, N in SHAPES:
        for form in FORMS:
            a, b = operands(form, M, K, N, g)
            K_form = a.shape[1]  # the product's inner dimension: K, N or M by form
            flops = 2.0 * a.shape[0] * K_form * b.shape[0]
            aten, dnn = [], []
            for _ in range(rounds):
                aten.append(time_call(lambda: F.linear(a, b), repeats))
                dnn.append(time_call(lambda: onednn(a, b, None, "none", [], ""), repeats))
            err = float((F.linear(a, b) - onednn(a, b, None, "none", [], "")).abs().max())
            ratios = [x / y for x, y in zip(aten, dnn)]
            rows.append({"threads": threads, "M": a.shape[0], "K": K_form, "N": b.shape[0], "form": form,
                         "aten_ms": 1e3 * statistics.median(aten), "onednn_ms": 1e3 * statistics.median(dnn),
                         "aten_gflops": flops / statistics.median(aten) / 1e9,
                         "onednn_gflops": flops / statistics.median(dnn) / 1e9,
                         "speedup": statistics.median(ratios), "speedup_min": min(ratios),
                         "speedup_max": max(ratios), "max_abs_diff": err})
            print(f"{threads} thr {form:11s} {a.shape[0]:5d}x{K_form:5d}x{b.shape[0]:5d}: aten "
                  f"{rows[-1]['aten_gflops']:6.1f} GFLOP/s, oneDNN {rows[-1]['onednn_gflops']:6.1f} "
                  f"({rows[-1]['speedup']:.2f}x)", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=10, help="calls per timing")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    parser.add_argument("--name", default="gemm_backends")
    args = parser.parse_args()
    import torch

    from bench_train_step import cpu_model
    from geal.evaluate import write_results
    from geal.models.linear import _onednn_available

    if not _onednn_available():
        raise SystemExit("this CPU / PyTorch build has no oneDNN: geal.models.linear uses aten only")
    load = os.getloadavg()
    rows = [row for t in args.threads for row in measure(t, args.rounds, args.repeats)]
    result = {"cpu": cpu_model(), "torch": torch.__version__, "load_before": load, "load_after": os.getloadavg(),
              "rounds": args.rounds, "repeats": args.repeats, "rows": rows}
    lines = ["# float32 matmuls: aten (MKL) against oneDNN", "",
             f"{result['cpu']}, torch {torch.__version__}, load {load[0]:.2f} before / "
             f"{result['load_after'][0]:.2f} after; {args.rounds} alternating rounds of {args.repeats} calls, medians. "
             "`python benchmarks/bench_gemm_backends.py`", "",
             "| threads | form | M x K x N | aten GFLOP/s | oneDNN GFLOP/s | speed-up (per-round range) | max abs diff |",
             "|---:|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['threads']} | {r['form']} | {r['M']} x {r['K']} x {r['N']} | {r['aten_gflops']:.1f} | "
                     f"{r['onednn_gflops']:.1f} | {r['speedup']:.2f}x ({r['speedup_min']:.2f}–{r['speedup_max']:.2f}) | "
                     f"{r['max_abs_diff']:.1e} |")
    write_results(args.out, args.name, result, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
