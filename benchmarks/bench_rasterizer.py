"""Benchmark geal_splat's rasterizer: GEAL workload, RGB, sweeps, time breakdown, peak memory.

Usage:
    python benchmarks/bench_rasterizer.py [--quick] [--out benchmarks/results] [--resume]

Writes ``bench_rasterizer.json`` (every measurement), ``bench_rasterizer.md`` (tables, floors, the
blend loop against the machine's limit) and PNG plots into --out. First, ``bench_isa_floors.py``
times every ISA path this CPU runs (baseline / avx2 / avx512) against the scalar C++ baseline
(``isa_floors.{json,md}``, included in the md). Every table names the CPU model and the ISA path.

Method:
- Each configuration runs in a fresh Python subprocess (``--worker``), so that its peak resident
  set size belongs to it alone. Scenes are built once in the parent and loaded by the worker from
  a .pt file. After imports and loading, the worker resets the kernel's peak-RSS mark (writing 5
  to /proc/self/clear_refs) and records VmRSS ("base"); after the runs it records VmHWM ("peak")
  from /proc/self/status; the markdown reports peak − base. The lifetime peak from
  ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` is stored too (it includes imports).
- Timing: warm-up runs, then repeated runs (at least ``repeats``, until ``min_time`` seconds have
  passed), reporting the median (and min). "fwd" runs under ``torch.no_grad()``; "fwd+bwd" is the
  forward and ``torch.autograd.grad`` of (render, alphas) with fixed random cotangents (a
  vector-Jacobian product) to every input (means, quats, scales, opacities, colours).
- The dense oracle (geal_splat._torch_impl) is timed on the same work where its dense
  pixel × Gaussian evaluation fits the time budget; for the 8-object GEAL batch it runs on one
  (object, view) image and is scaled by the number of images (a dense evaluation costs
  pixels × Gaussians per image whatever the content, so its time is proportional to the images). Skips are recorded with
  the reason.
- Thread counts are set with ``torch.set_num_threads`` in the worker. Each run also records the
  process CPU time (``time.process_time``, all threads): on a machine shared with other jobs the
  wall time includes waiting for a core, and the 1-thread CPU time is the better estimate of an
  unshared run.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

# The view GEAL calls "front" (azimuth 0, elevation 0) is index 4 of the rig.
FRONT_VIEW = 4


# ------------------------------------------------------------------------------------- worker


def _maxrss_mb() -> float:
    """Lifetime peak RSS of this process (getrusage; Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _proc_status_mb(field: str):
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark (VmHWM) to the current RSS; False where not supported."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _render_channels(mode: str, d: int) -> int:
    return {"RGB": d, "D": 1, "ED": 1, "RGB+D": d + 1, "RGB+ED": d + 1}[mode]


def _timed(step, warmup: int, repeats: int, min_time: float, max_repeats: int = 200) -> dict:
    for _ in range(warmup):
        step()
    times, cpu = [], []
    start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start < min_time and len(times) < max_repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        step()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    # CPU time (all threads of this process) next to wall time: on a machine shared with other jobs
    # the 1-thread CPU time is close to what the run would take alone.
    return {"median_s": statistics.median(times), "min_s": min(times), "n_runs": len(times), "times_s": times,
            "median_cpu_s": statistics.median(cpu)}


def _worker(cfg: dict, scene_path: str) -> dict:
    import torch

    torch.set_num_threads(cfg["threads"])
    import geal_splat
    from geal_splat import _torch_impl

    scene = torch.load(scene_path)
    if cfg.get("subset_images"):  # oracle on the first object's first views only (see module doc)
        n_obj, n_view = cfg["subset_images"]
        scene = {k: (v[:n_obj] if torch.is_tensor(v) else v) for k, v in scene.items()}
        scene["viewmats"], scene["Ks"] = scene["viewmats"][:, :n_view], scene["Ks"][:, :n_view]
    # Peak memory of the measured work alone: reset the peak mark after imports and loading, so
    # that peak − base is what rendering added (the lifetime getrusage peak is recorded too).
    hwm_reset = _reset_peak_rss()
    base_rss = _proc_status_mb("VmRSS") if hwm_reset else _maxrss_mb()
    load0 = os.getloadavg()[0]
    if cfg["pass"] == "breakdown":
        result = _breakdown(cfg, scene, torch)
    else:
        fn = geal_splat.rasterization if cfg["impl"] == "kernel" else _torch_impl.rasterization
        names = ("means", "quats", "scales", "opacities", "colors")
        fixed = dict(viewmats=scene["viewmats"], Ks=scene["Ks"], width=scene["width"], height=scene["height"],
                     render_mode=cfg["render_mode"], tile_size=cfg["tile_size"])
        batch, n_cam = scene["viewmats"].shape[:-3], scene["viewmats"].shape[-3]
        out_shape = tuple(batch) + (n_cam, scene["height"], scene["width"])
        gen = torch.Generator().manual_seed(0)
        cot_render = torch.randn(out_shape + (_render_channels(cfg["render_mode"], scene["colors"].shape[-1]),), generator=gen)
        cot_alpha = torch.randn(out_shape + (1,), generator=gen)
        leaves = {k: scene[k].clone().requires_grad_(cfg["pass"] == "fwdbwd") for k in names}
        stats = {}

        def step():
            if cfg["pass"] == "fwd":
                with torch.no_grad():
                    render, alphas, meta = fn(**leaves, **fixed)
            else:
                render, alphas, meta = fn(**leaves, **fixed)
                # The backward of the op itself: a vector-Jacobian product with fixed random
                # cotangents (no loss op, whose two render-sized elementwise passes would be timed too).
                torch.autograd.grad([render, alphas], list(leaves.values()), grad_outputs=[cot_render, cot_alpha])
            if not stats:
                stats["mean_alpha"] = float(alphas.detach().mean())
                stats["render_shape"] = list(render.shape)
                if "flat_ids" in meta:
                    stats["n_intersections"] = int(meta["flat_ids"].numel())

        result = _timed(step, cfg["warmup"], cfg["repeats"], cfg["min_time"])
        result.update(stats)
    peak = _proc_status_mb("VmHWM") if hwm_reset else _maxrss_mb()
    result.update(base_rss_mb=base_rss, peak_rss_mb=peak, lifetime_maxrss_mb=_maxrss_mb(), loadavg_start=load0,
                  loadavg_end=os.getloadavg()[0], torch_threads=torch.get_num_threads())
    return result


def _breakdown(cfg: dict, scene: dict, torch) -> dict:
    """Time each registered op of one forward+backward on its own (same pipeline as rendering.py)."""
    import geal_splat  # noqa: F401  (registers torch.ops.geal_splat)

    ops = torch.ops.geal_splat
    means, quats, scales, opac, colors = (scene[k] for k in ("means", "quats", "scales", "opacities", "colors"))
    viewmats, Ks, W, H = scene["viewmats"], scene["Ks"], scene["width"], scene["height"]
    S, N, D = means.shape[0], means.shape[1], colors.shape[-1]
    C = viewmats.shape[1]
    I = S * C
    ts = cfg["tile_size"]
    settings = (W, H, 0.3, 0.01, 1e10)
    proj = lambda: ops.projection_ewa(means, quats, scales, None, viewmats, Ks, *settings)  # noqa: E731
    means2d, conics, depths, radii = proj()
    m2d, con, dep, rad = means2d.reshape(I, N, 2), conics.reshape(I, N, 3), depths.reshape(I, N), radii.amax(-1).reshape(I, N)
    isect = lambda: ops.intersect_tiles(m2d, con, opac, dep, rad, W, H, ts)  # noqa: E731
    tile_offsets, flat_ids = isect()
    # What rendering.py passes: colours shared by a scene's cameras, depth as the kernel's own channel.
    mode = cfg["render_mode"]
    feats = None if mode in ("D", "ED") else colors
    dep_channel = None if mode == "RGB" else dep
    expected = mode in ("ED", "RGB+ED")
    # As autograd runs it: the forward keeps its hit log where it fits (small renders), and the
    # backward reads it; a big batch replays.
    blend = lambda: ops.rasterize_to_pixels(m2d, con, feats, opac, dep_channel, None, tile_offsets, flat_ids,  # noqa: E731
                                            W, H, ts, 0, expected, True)
    render, alphas, _, _, *hit_log = blend()
    gen = torch.Generator().manual_seed(0)
    v_render, v_alpha = torch.randn(render.shape, generator=gen), torch.randn(alphas.shape, generator=gen)
    blend_bwd = lambda: ops.rasterize_to_pixels_backward(  # noqa: E731
        m2d, con, feats, opac, dep_channel, None, tile_offsets, flat_ids, W, H, ts, expected, v_render, v_alpha,
        *hit_log)
    g_m2d, g_con = blend_bwd()[:2]  # (means2d, conics, colours, opacities, depths, backgrounds, absgrad)
    g_dep = torch.randn(S, C, N, generator=gen)
    proj_bwd = lambda: ops.projection_ewa_backward(  # noqa: E731
        means, quats, scales, None, viewmats, Ks, *settings, g_m2d.reshape(S, C, N, 2), g_con.reshape(S, C, N, 3), g_dep)
    parts = {}
    for name, fn in (("projection", proj), ("intersection (binning + sort)", isect), ("blend forward", blend),
                     ("blend backward", blend_bwd), ("projection backward", proj_bwd)):
        parts[name] = _timed(fn, cfg["warmup"], cfg["repeats"], cfg["min_time"])
    return {"parts": parts, "n_intersections": int(flat_ids.numel()),
            "n_hits": _count_hits(ops, m2d, con, feats, opac, dep, rad, S, C, W, H, ts),
            "log_kept": int(hit_log[0].numel()) > 0, "blend_channels": int(render.shape[-1]), "n_images": I}


def _count_hits(ops, m2d, con, feats, opac, dep, rad, S, C, W, H, ts) -> int:
    """Blended (pixel, Gaussian) pairs: the length of the forward's hit log, one image at a time (an
    image's log fits even where a batch's is not kept; hits do not depend on batching)."""
    total = 0
    for i in range(S * C):
        s = i // C
        m, c, d = m2d[i:i + 1], con[i:i + 1], dep[i:i + 1]
        o = opac[s:s + 1]
        f = None if feats is None else feats[s:s + 1]
        offsets, ids = ops.intersect_tiles(m, c, o, d, rad[i:i + 1], W, H, ts)
        log = ops.rasterize_to_pixels(m, c, f, o, None if f is not None else d, None, offsets, ids, W, H, ts, 0,
                                      False, True)[4:]
        if log[0].numel() == 0:
            return -1  # not kept even for one image: no count
        total += int(log[1].numel())
    return total


# ----------------------------------------------------------------------------------- scenes


def scene_file(spec: dict, cache_dir: str) -> str:
    """Build (once) and save the scene described by spec; returns the .pt path."""
    import torch
    from geal_workload import geal_batch

    key = hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    path = os.path.join(cache_dir, f"scene_{key}.pt")
    if not os.path.exists(path):
        scene = geal_batch(n_objects=spec["objects"], n_points=spec["gaussians"], n_views=12,
                           width=spec["width"], height=spec["height"], channels=spec["channels"],
                           seed=spec.get("seed", 0), first_object=spec.get("object") or 0)
        if spec.get("views") is not None:
            idx = torch.tensor(spec["views"])
            scene["viewmats"], scene["Ks"] = scene["viewmats"][:, idx].contiguous(), scene["Ks"][:, idx].contiguous()
        tmp = path + ".tmp"
        torch.save(scene, tmp)
        os.replace(tmp, path)
    return path


# ----------------------------------------------------------------------------- configurations


def configurations(quick: bool) -> list:
    """Every measurement as a config dict (impl, scene, pass, threads, tile size, ...)."""
    reps = dict(warmup=1, repeats=3, min_time=0.3) if quick else dict(warmup=1, repeats=5, min_time=1.0)
    once = dict(warmup=0, repeats=1, min_time=0.0)
    oracle_budget = {"fwd": 3e7, "fwdbwd": 3e7} if quick else {"fwd": 1.5e8, "fwdbwd": 8e7}
    out = []

    def add(group, label, scene, passes=("fwd", "fwdbwd"), threads=(2,), tiles=(16,), mode="RGB", oracle=True,
            oracle_subset=None, timing=None, **extra):
        for p in passes:
            for t in threads:
                for ts in tiles:
                    base = dict(group=group, label=label, scene=scene, render_mode=mode, threads=t, tile_size=ts,
                                **{"pass": p}, **extra)
                    out.append(dict(base, impl="kernel", **(timing or reps)))
                    if not oracle or ts != tiles[0] or t != 2:
                        continue  # the dense oracle ignores tiles, and is timed at 2 threads only
                    images = scene["objects"] * len(scene["views"] or range(12))
                    pairs = images * scene["width"] * scene["height"] * scene["gaussians"]
                    o = dict(base, impl="oracle", **once)
                    if oracle_subset is not None:
                        o.update(subset_images=oracle_subset, scale=images / (oracle_subset[0] * oracle_subset[1]))
                        out.append(o)
                    elif pairs <= oracle_budget[p]:
                        out.append(o)
                    else:
                        out.append(dict(o, skip=f"dense oracle skipped: {pairs:.2e} pixel x Gaussian pairs exceed the "
                                                f"{p} budget of {oracle_budget[p]:.2g}"))

    n_obj = 2 if quick else 8
    geal = dict(objects=n_obj, gaussians=2048, width=112, height=112, channels=64, views=None)
    add("a", f"GEAL {n_obj} obj x 12 views 112^2, 2048 G, 64 ch + ED", geal, threads=(1, 2), mode="RGB+ED",
        oracle_subset=(1, 1), timing=dict(warmup=1, repeats=3, min_time=0.0))
    add("tile", "GEAL 1 obj x 12 views, tile size", dict(geal, objects=1), passes=("fwdbwd",), tiles=(8, 16, 32),
        mode="RGB+ED", oracle=False)
    for n in (2048, 20000):
        scene = dict(objects=1, object=6, gaussians=n, width=112, height=112, channels=3, views=[FRONT_VIEW])
        add("b", f"RGB 112^2 1 view, {n} G", scene, threads=(1, 2))
        if n == 20000:
            add("tile", f"RGB 112^2 1 view {n} G, tile size", scene, passes=("fwdbwd",), tiles=(8, 16, 32), oracle=False)
    for n in ((1000, 10000, 100000) if quick else (1000, 10000, 100000, 1000000)):
        add("gaussians", f"{n} G, RGB 256^2", dict(objects=1, object=6, gaussians=n, width=256, height=256,
                                                  channels=3, views=[FRONT_VIEW]))
    if not quick:
        add("big", "1e6 G, RGB 1024^2", dict(objects=1, object=6, gaussians=1000000, width=1024, height=1024,
                                             channels=3, views=[FRONT_VIEW]), passes=("fwd", "fwdbwd"),
            timing=dict(warmup=1, repeats=3, min_time=0.0))
    for res in ((64, 256) if quick else (64, 128, 256, 512, 1024)):
        add("resolution", f"{res}^2, 20000 G RGB", dict(objects=1, object=6, gaussians=20000, width=res, height=res,
                                                       channels=3, views=[FRONT_VIEW]))
    for d in ((1, 64, 512) if quick else (1, 3, 16, 64, 129, 512)):
        add("channels", f"{d} ch, 2048 G 112^2", dict(objects=1, object=6, gaussians=2048, width=112, height=112,
                                                     channels=d, views=[FRONT_VIEW]), oracle=d in (1, 64, 512))
    for label, scene, mode in ((f"GEAL {n_obj} obj", geal, "RGB+ED"),
                               ("RGB 2048 G", dict(objects=1, object=6, gaussians=2048, width=112, height=112,
                                                   channels=3, views=[FRONT_VIEW]), "RGB"),
                               ("RGB 20000 G", dict(objects=1, object=6, gaussians=20000, width=112, height=112,
                                                    channels=3, views=[FRONT_VIEW]), "RGB")):
        for t in (1, 2):
            out.append(dict(group="breakdown", label=label, scene=scene, render_mode=mode, threads=t, tile_size=16,
                            impl="kernel", **{"pass": "breakdown"}, **reps))
    # Kernel runs first; then the oracle's, the floors' comparison first and then cheapest first, so
    # that a global oracle time budget (--oracle-budget) cuts the least important ones.
    pri = {"a": 0, "b": 1}
    kern = [c for c in out if c["impl"] == "kernel"]
    orac = sorted((c for c in out if c["impl"] == "oracle"),
                  key=lambda c: (pri.get(c["group"], 2), c["scene"]["width"] * c["scene"]["height"] * c["scene"]["gaussians"]
                                 * c["scene"]["channels"], c["pass"]))
    out = kern + orac
    for c in out:
        c["key"] = hashlib.sha1(json.dumps({k: c[k] for k in sorted(c) if k != "key"}, sort_keys=True).encode()).hexdigest()[:16]
    return out


# ----------------------------------------------------------------------------------- running


def machine_info() -> dict:
    import torch

    import geal_splat

    repo = os.path.dirname(HERE)
    so = [os.path.join(repo, "geal_splat", f) for f in os.listdir(os.path.join(repo, "geal_splat")) if f.endswith(".so")]
    kernel = {}
    if so:
        with open(so[0], "rb") as f:
            kernel = {"extension_sha1": hashlib.sha1(f.read()).hexdigest()[:12],
                      "extension_mtime": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(os.path.getmtime(so[0])))}
    try:
        kernel["git_head"] = subprocess.run(["git", "-C", repo, "rev-parse", "--short", "HEAD"], capture_output=True,
                                            text=True).stdout.strip()
    except OSError:
        pass
    info = {"kernel": kernel, "python": platform.python_version(), "torch": torch.__version__, "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "build_info": {k: str(v) for k, v in geal_splat.build_info().items() if k != "parallel_backend"}}
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
        info["cpu_model"] = next(l.split(":", 1)[1].strip() for l in text.splitlines() if l.startswith("model name"))
        mhz = [float(l.split(":", 1)[1]) for l in text.splitlines() if l.startswith("cpu MHz")]
        info["cpu_mhz"] = max(mhz) if mhz else None
        flags = next(l for l in text.splitlines() if l.startswith("flags"))
        info["avx512"] = " avx512f " in flags + " "
        info["fma"] = " fma " in flags
    except (OSError, StopIteration):
        pass
    return info


def measure_sgemm(threads: int) -> float:
    """Achievable FP32 GFLOP/s of a large matrix product (MKL) at this thread count: a practical peak."""
    code = ("import torch,time;torch.set_num_threads(%d);a=torch.randn(2048,2048);b=torch.randn(2048,2048);"
            "[a@b for _ in range(2)];t=[];\nfor _ in range(5):\n t0=time.perf_counter();a@b;t.append(time.perf_counter()-t0)\n"
            "print(2*2048**3/min(t)/1e9)" % threads)
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def run_all(args) -> dict:
    from tqdm import tqdm

    from geal.atomic import atomic_write_text

    os.makedirs(args.out, exist_ok=True)
    json_path = os.path.join(args.out, "bench_rasterizer.json")
    previous = {}
    if args.resume and os.path.exists(json_path):
        with open(json_path) as f:
            previous = {r["key"]: r for r in json.load(f).get("runs", [])}
    cfgs = configurations(args.quick)
    # With --only, the other groups' finished runs in --out's JSON are carried over (with --resume) instead
    # of being dropped from the rewritten JSON and report.
    carried = []
    if args.only:
        chosen = args.only.split(",")
        carried = [previous[c["key"]] for c in cfgs if c["group"] not in chosen and c["key"] in previous]
        cfgs = [c for c in cfgs if c["group"] in chosen]
    doc = {"quick": args.quick, "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
           "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "machine": machine_info(),
           "memory_method": "peak RSS of a fresh subprocess per configuration: VmHWM from /proc/self/status, "
                            "reset (/proc/self/clear_refs) after imports and scene loading, minus the RSS at "
                            "that point ('peak − base'); the lifetime getrusage ru_maxrss is in the JSON too",
           "sgemm_gflops": {str(t): measure_sgemm(t) for t in (1, 2)}, "runs": list(carried)}
    cache = os.path.join(tempfile.gettempdir(), "geal_splat_bench_scenes")  # regenerable, kept out of the repo
    os.makedirs(cache, exist_ok=True)
    oracle_deadline = None
    for cfg in tqdm(cfgs, desc="benchmarks", unit="cfg"):
        # Refreshing re-times the kernel only: the oracle does not change when the kernel does.
        refresh = args.refresh and cfg["group"] in args.refresh.split(",") and cfg["impl"] == "kernel"
        if cfg["key"] in previous and "error" not in previous[cfg["key"]] and not refresh:
            doc["runs"].append(previous[cfg["key"]])
            continue
        record = dict(cfg)
        timeout = args.timeout
        if cfg["impl"] == "oracle" and "skip" not in cfg:
            if oracle_deadline is None:
                oracle_deadline = time.time() + args.oracle_budget
            timeout = min(timeout, oracle_deadline - time.time())
            if timeout <= 5:
                record["skip"] = f"dense oracle skipped: the oracle time budget of {args.oracle_budget:.0f} s was used up"
        if "skip" not in record:
            path = scene_file(cfg["scene"], cache)
            try:
                proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", json.dumps(cfg), path],
                                      capture_output=True, text=True, timeout=timeout)
            except subprocess.TimeoutExpired:
                record["skip" if cfg["impl"] == "oracle" else "error"] = f"stopped after {timeout:.0f} s (time budget)"
                doc["runs"].append(record)
                atomic_write_text(json_path, json.dumps(doc, indent=1))
                continue
            lines = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
            if proc.returncode == 0 and lines:
                record["result"] = json.loads(lines[-1][len("RESULT "):])
            else:
                record["error"] = (proc.stderr or proc.stdout)[-2000:]
                tqdm.write(f"error in {cfg['label']} ({cfg['impl']} {cfg['pass']}): {record['error'][-300:]}")
        doc["runs"].append(record)
        atomic_write_text(json_path, json.dumps(doc, indent=1))  # resumable after every configuration
    doc["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    atomic_write_text(json_path, json.dumps(doc, indent=1))
    return doc


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--quick", action="store_true", help="smaller batch, fewer sweep points and repeats")
    parser.add_argument("--out", default=os.path.join(HERE, "results"), help="output folder (JSON, MD, PNG)")
    parser.add_argument("--resume", action="store_true", help="reuse finished configurations from --out's JSON")
    parser.add_argument("--timeout", type=float, default=1800, help="seconds allowed per configuration")
    parser.add_argument("--oracle-budget", type=float, default=None,
                        help="seconds for all dense-oracle runs together (default 120 quick, 360 full)")
    parser.add_argument("--only", default=None,
                        help="comma-separated groups to run: isa (every ISA path against the scalar baseline, "
                             "bench_isa_floors.py), a, b, tile, gaussians, big, resolution, channels, breakdown")
    parser.add_argument("--refresh", default=None,
                        help="with --resume: comma-separated groups whose kernel runs are measured again")
    parser.add_argument("--report-only", action="store_true", help="re-write MD/PNG from the existing JSON")
    parser.add_argument("--worker", nargs=2, metavar=("CONFIG", "SCENE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.oracle_budget is None:
        args.oracle_budget = 120.0 if args.quick else 360.0
    if args.worker:
        result = _worker(json.loads(args.worker[0]), args.worker[1])
        print("RESULT " + json.dumps(result), flush=True)
        return 0
    from bench_report import write_report

    groups = args.only.split(",") if args.only else None
    if not args.report_only and (groups is None or "isa" in groups):
        # Every ISA path this CPU runs against the scalar C++ baseline, in a fresh process.
        cmd = [sys.executable, os.path.join(HERE, "bench_isa_floors.py"), "--out", args.out] + (["--quick"] if args.quick else [])
        subprocess.run(cmd, check=True)
        if groups == ["isa"]:
            return 0
    if args.report_only:
        with open(os.path.join(args.out, "bench_rasterizer.json")) as f:
            doc = json.load(f)
    else:
        doc = run_all(args)
    md = write_report(doc, args.out)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
