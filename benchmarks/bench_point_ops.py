"""Speed of GEAL's point ops (FPS, ball query, 3-NN interpolation) and of the model branches on
this CPU, written to benchmarks/results/point_ops.{json,md,png}.

Each op is timed against a straightforward torch baseline (the usual "reference PyTorch"
formulation): FPS in [B, N, 3] layout with the default thread count, ball query by sorting masked
indices, 3-NN through torch.cdist. The model part times a forward + backward of the 3D branch at
B=8, N=2048 with SPEC §4's configuration, the quickstart-size configuration, and the 2D branch on
cached backbone features.

Run:  python benchmarks/bench_point_ops.py [--part ops|model|all] [--repeats 3] [--threads T]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
sys.path.insert(0, os.path.dirname(HERE))

from geal.atomic import atomic_save, atomic_write_text  # noqa: E402
from geal.models.point_ops import (ball_query, farthest_point_sample, gather_points,  # noqa: E402
                                   three_nn_interpolate)


def timed(fn, repeats: int) -> dict:
    """Median and min wall time of fn() over `repeats` runs after one warm-up (seconds)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "repeats": repeats}


# ------------------------------------------------------------------ baselines


def fps_baseline(points: torch.Tensor, S: int) -> torch.Tensor:
    B, N, _ = points.shape
    picks = torch.zeros(B, S, dtype=torch.long)
    dist = torch.full((B, N), float("inf"))
    far = torch.zeros(B, dtype=torch.long)
    batch = torch.arange(B)
    for i in range(S):
        picks[:, i] = far
        d = ((points - points[batch, far].unsqueeze(1)) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        far = dist.argmax(-1)
    return picks


def ball_query_baseline(points, centres, radius, K):
    B, N, _ = points.shape
    S = centres.shape[1]
    idx = torch.arange(N).view(1, 1, N).repeat(B, S, 1)
    d = torch.cdist(centres, points) ** 2
    idx[d > radius ** 2] = N
    idx = idx.sort(dim=-1).values[:, :, :K]
    first = idx[:, :, :1].expand(-1, -1, K)
    return torch.where(idx == N, first, idx)


def three_nn_baseline(target, source, feats):
    d, idx = torch.cdist(target, source).topk(3, dim=2, largest=False)
    w = 1.0 / (d + 1e-8)
    w = w / w.sum(-1, keepdim=True)
    return (gather_points(feats, idx) * w.unsqueeze(-1)).sum(2)


# ------------------------------------------------------------------ parts


def bench_ops(repeats: int) -> list[dict]:
    torch.manual_seed(0)
    B, N = 8, 2048
    pts = torch.rand(B, N, 3) * 2 - 1
    rows = []

    def add(op, shape, ours, base, check=None):
        r = {"op": op, "shape": shape, "ours": timed(ours, repeats), "baseline": timed(base, repeats)}
        r["speedup"] = r["baseline"]["median_s"] / max(r["ours"]["median_s"], 1e-12)
        if check is not None:
            r["matches_baseline"] = bool(check())
        rows.append(r)
        print(f"{op:<28} {shape:<34} ours {r['ours']['median_s'] * 1e3:9.2f} ms   "
              f"baseline {r['baseline']['median_s'] * 1e3:9.2f} ms   x{r['speedup']:.2f}", flush=True)

    for S in (512, 128):
        src = pts if S == 512 else gather_points(pts, farthest_point_sample(pts, 512))
        add("farthest_point_sample", f"B={B} N={src.shape[1]} S={S}",
            lambda: farthest_point_sample(src, S), lambda: fps_baseline(src, S),
            lambda: torch.equal(farthest_point_sample(src, S), fps_baseline(src, S)))
    centres = gather_points(pts, farthest_point_sample(pts, 512))
    for radius, K in ((0.1, 32), (0.2, 64), (0.4, 128)):
        add("ball_query", f"B={B} N={N} S=512 r={radius} K={K}",
            lambda: ball_query(pts, centres, radius, K), lambda: ball_query_baseline(pts, centres, radius, K),
            lambda: torch.equal(ball_query(pts, centres, radius, K), ball_query_baseline(pts, centres, radius, K)))
    feats = torch.randn(B, 512, 512)
    add("three_nn_interpolate", f"B={B} N={N} from S=512 C=512",
        lambda: three_nn_interpolate(pts, centres, feats), lambda: three_nn_baseline(pts, centres, feats),
        # Checked against a float64 brute force: the float32 cdist baseline itself is off by ~3e-2
        # where targets coincide with sources (cdist's expanded form), ours recomputes exactly.
        lambda: torch.allclose(three_nn_interpolate(pts, centres, feats).double(),
                               three_nn_baseline(pts.double(), centres.double(), feats.double()), atol=1e-4))
    return rows


def quickstart_model_section() -> dict:
    """The model section of geal/configs/quickstart.yaml (the configuration `geal quickstart` trains)."""
    import yaml

    path = os.path.join(os.path.dirname(HERE), "geal", "configs", "quickstart.yaml")
    with open(path) as f:
        return dict((yaml.safe_load(f) or {}).get("model") or {})


def bench_model(repeats: int) -> list[dict]:
    """Training-step timings at B=8, N=2048 (forward + backward, loss included)."""
    from geal.models import GEAL, GEALConfig, losses

    rows = []
    questions = ["Where would you grasp this object?"] * 8
    classes = ["mug"] * 8
    quick = quickstart_model_section()
    lean = dict(quick, feature_dim=256, fp3_mlp=(256, 256), fp2_mlp=(256, 256), fp1_mlp=(256, 256),
                cam_dims=(128, 16), cam_up_channels=(64, 32, 16), grid2d=7, dropout=0.0)
    plans = (
        ("spec (SPEC §4 defaults, frozen text)", GEALConfig(text_finetune=False), ("3d", "2d")),
        ("quickstart.yaml", GEALConfig(**quick), ("3d", "cam", "2d")),
        ("quickstart.yaml + lean (256-d, grid2d 7, C_cam 16)", GEALConfig(**lean), ("3d", "cam", "2d")),
    )
    for name, cfg, parts in plans:
        torch.manual_seed(0)
        model = GEAL(cfg)
        pts = torch.rand(8, 2048, 3) * 2 - 1
        target = (pts[..., 1] > 0).float()
        feats = model.backbone_features(pts)

        def record(what, fn):
            r = {"what": what, "config": name, "B": 8, "N": 2048, **timed(fn, repeats)}
            rows.append(r)
            print(f"{what:<56} {name:<50} {r['median_s']:.2f} s", flush=True)

        model.set_stage(2)
        model.train()

        def step3d():
            model.zero_grad(set_to_none=True)
            losses.affordance_loss(model(pts, questions, classes)["score3d"], target).backward()

        def step3d_cam():
            model.zero_grad(set_to_none=True)
            out = model(pts, questions, classes, branches=("3d", "cam"), backbone_features=feats)
            (losses.affordance_loss(out["score3d"], target) + 0.1 * out["cam_loss"]).backward()

        record("3D branch forward+backward", step3d)
        if "cam" in parts:
            record("3D branch + CAM forward+backward (cached 2D features)", step3d_cam)
        record("2D backbone features (render + MobileNetV2, 96 views)", lambda: model.backbone_features(pts))
        model.set_stage(1)
        model.train()
        target2d = torch.rand(8, 12, 112, 112)

        def step2d():
            model.zero_grad(set_to_none=True)
            out = model(pts, questions, classes, branches=("2d",), backbone_features=feats)
            losses.affordance_loss(out["score2d"], target2d).backward()

        record("2D branch forward+backward (cached features)", step2d)
    return rows


def to_markdown(result: dict) -> str:
    lines = [f"# Point ops and model timings", "",
             f"Machine: {result['machine']}; torch {result['torch']}, {result['threads']} thread(s); "
             f"load average at start {result['load_average']}.", ""]
    if result.get("ops"):
        lines += ["Baselines: FPS in [B, N, 3] layout, ball query by sorting masked indices, 3-NN via "
                  "torch.cdist + gather. 'same result': ours equals the baseline (FPS, ball query) or a "
                  "float64 brute force to 1e-4 (3-NN).", "",
                  "| op | shape | ours (ms) | baseline (ms) | speed-up | same result |", "|---|---|---|---|---|---|"]
        for r in result["ops"]:
            lines.append(f"| {r['op']} | {r['shape']} | {r['ours']['median_s'] * 1e3:.2f} | "
                         f"{r['baseline']['median_s'] * 1e3:.2f} | x{r['speedup']:.2f} | {r.get('matches_baseline')} |")
        lines.append("")
    if result.get("model"):
        lines += ["| what | config | B | N | median (s) |", "|---|---|---|---|---|"]
        for r in result["model"]:
            lines.append(f"| {r['what']} | {r['config']} | {r['B']} | {r['N']} | {r['median_s']:.2f} |")
        lines.append("")
    return "\n".join(lines)


def plot(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ops = result.get("ops") or []
    if not ops:
        return
    labels = [f"{r['op']}\n{r['shape']}" for r in ops]
    ours = [r["ours"]["median_s"] * 1e3 for r in ops]
    base = [r["baseline"]["median_s"] * 1e3 for r in ops]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    x = range(len(ops))
    ax.barh([i + 0.2 for i in x], base, 0.4, label="baseline torch")
    ax.barh([i - 0.2 for i in x], ours, 0.4, label="geal.models.point_ops")
    ax.set_yticks(list(x), labels, fontsize=7)
    ax.set_xlabel("median wall time (ms, log)")
    ax.set_xscale("log")
    ax.legend()
    ax.set_title(f"Point ops, {result['threads']} thread(s)")
    fig.tight_layout()
    atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=("ops", "model", "all"), default="all")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--out", default=RESULTS, help="folder for point_ops.{json,md,png}")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)
    result = {"machine": f"{platform.machine()} {os.cpu_count()} CPUs ({platform.processor() or platform.node()})",
              "torch": torch.__version__, "threads": torch.get_num_threads(),
              "load_average": [round(v, 2) for v in os.getloadavg()]}
    base = os.path.join(args.out, "point_ops")
    if args.part != "all" and os.path.isfile(base + ".json"):
        with open(base + ".json") as f:  # keep the part not rerun
            previous = json.load(f)
        result.update({k: previous[k] for k in ("ops", "model") if k in previous})
    if args.part in ("ops", "all"):
        result["ops"] = bench_ops(args.repeats)
    if args.part in ("model", "all"):
        result["model"] = bench_model(max(1, args.repeats - 2))
    atomic_write_text(base + ".json", json.dumps(result, indent=2))
    atomic_write_text(base + ".md", to_markdown(result))
    plot(result, base + ".png")
    print(f"wrote {base}.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
