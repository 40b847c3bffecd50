"""Issue 9's floors: every ISA path of geal_splat against the scalar C++ baseline, one thread.

Usage:
    python benchmarks/bench_isa_floors.py [--repeats 7] [--out benchmarks/results] [--quick]
    python benchmarks/bench_isa_floors.py --contention-only [--contention-repeats 21]

For each scene, in one process, the ISA paths this CPU runs (geal_splat.set_isa) and the scalar
baseline (benchmarks/scalar_baseline, handed the projected 2D Gaussians: its projection costs
nothing) are timed in turn, round after round, so that load from other jobs falls on all of them
alike. Times are the CPU time of the calling thread (time.thread_time; torch runs one thread), the
median of the rounds. geal_splat's time is the whole ``rasterization()`` call (projection, binning,
compositing; forward under no_grad, or forward + ``autograd.grad`` of (render, alphas) with fixed
random cotangents to every input). The baseline's render is checked against geal_splat's first.

Also measured: the D <= 4 path (rows, compile-time channel count) against the wider counts on the
same Gaussians: 5 channels (rows with a run-time count on every path), 17 (rows or the hit list by
path) and 64 (the hit list); and scene (b) on 2 threads while a busy-loop process pinned to the
last core keeps it busy, against 1 thread without it (wall time, every path, median of
--contention-repeats interleaved rounds): the whole call, the ops after projection (binning,
compositing forward and backward) and the projection forward alone. The floor: at most 1.5x.

``--allocator kept`` runs the whole measurement under geal.allocator.keep_freed_memory(), the glibc
settings GEAL's trainer applies: freed memory stays in the process, so the GEAL batch's 313 MB render
(and the baseline's) reuse their pages instead of faulting in and zeroing fresh ones on every call.
The default leaves glibc as it is. Both sides run in the same process, under the same setting.

Writes <--name>.json and <--name>.md (default isa_floors) into --out; prints the table. With --contention-only, only
the contention measurement (isa_contention.json and .md).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

# (key, label, scene, render mode, floor on baseline time / path time for fwd and fwd+bwd)
SCENES = [
    ("b", "(b) 2048 G RGB 112^2, 1 view", dict(objects=1, object=6, gaussians=2048, channels=3, views=[4]), "RGB",
     {"fwd": 3.0, "fwdbwd": 3.0}),
    ("b20k", "20,000 G RGB 112^2, 1 view", dict(objects=1, object=6, gaussians=20000, channels=3, views=[4]), "RGB",
     {"fwdbwd": 3.0}),
    ("a", "(a) GEAL 8 obj x 12 views 112^2, 2048 G, 64 ch + ED", dict(objects=8, gaussians=2048, channels=64,
                                                                      views=None), "RGB+ED", {"fwdbwd": 4.0}),
]
# The D <= 4 path against wider channel counts: the same 2048 Gaussians of (b), only the channels differ.
# 5 channels take the forward's rows with a run-time count on every path (kRowModeMaxChannels in
# csrc/cpu/rasterize_forward_cpu.h: 14, 24 or 31 by path), 17 (GEAL's training render) rows on avx2 and
# avx512 and the hit list on baseline, 64 the hit list.
def channel_scene(channels: int) -> dict:
    """Scene (b)'s 2048 Gaussians with `channels` channels (the channel table's, and compare_builds' chD)."""
    return dict(objects=1, object=6, gaussians=2048, channels=channels, views=[4])


CHANNEL_SCENES = [(d, channel_scene(d)) for d in (3, 4, 5, 17, 64)]
# The forward kernel of each count, per path: kRowModeMaxChannels of csrc/cpu/rasterize_forward_cpu.h.
ROW_MODE_MAX_CHANNELS = {"baseline": 14, "avx2": 24, "avx512": 31}


def forward_kernel(channels: int, path: str) -> str:
    """Which forward kernel a render of `channels` channels takes on `path`."""
    if channels <= 4:
        return "rows (compile-time D)"
    return "rows (run-time D)" if channels <= ROW_MODE_MAX_CHANNELS[path] else "hit list"


ALLOCATORS = {"default": "glibc's defaults",
              "kept": "geal.allocator.keep_freed_memory() (the GEAL trainer's glibc settings: freed memory kept)"}


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            lines = f.read().splitlines()
        model = next(l.split(":", 1)[1].strip() for l in lines if l.startswith("model name"))
        fam = next((l.split(":", 1)[1].strip() for l in lines if l.startswith("cpu family")), "?")
        mod = next((l.split(":", 1)[1].strip() for l in lines if l.startswith("model\t")), "?")
        return f"{model} (family {fam} model {mod})"
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def build_scene(spec: dict):
    import torch
    from geal_workload import geal_batch

    s = geal_batch(n_objects=spec["objects"], n_points=spec["gaussians"], n_views=12, width=112, height=112,
                   channels=spec["channels"], seed=0, first_object=spec.get("object") or 0)
    if spec.get("views") is not None:
        idx = torch.tensor(spec["views"])
        s["viewmats"], s["Ks"] = s["viewmats"][:, idx].contiguous(), s["Ks"][:, idx].contiguous()
    return s


class Case:
    """One scene: geal_splat's steps and the baseline's, with fixed cotangents."""

    def __init__(self, scene, mode: str):
        import torch

        import geal_splat
        from scalar_baseline import ScalarRasterizer

        self.torch, self.gs = torch, geal_splat
        self.scene, self.mode = scene, mode
        W, H = scene["width"], scene["height"]
        self.fixed = dict(viewmats=scene["viewmats"], Ks=scene["Ks"], width=W, height=H, render_mode=mode)
        self.leaves = {k: scene[k].clone().requires_grad_(True) for k in ("means", "quats", "scales", "opacities",
                                                                           "colors")}
        S, C = scene["viewmats"].shape[:2]
        D = scene["colors"].shape[-1] if mode.startswith("RGB") else 0
        depth = 2 if mode.endswith("+ED") else 1 if mode.endswith("+D") else 0
        g = torch.Generator().manual_seed(0)
        self.cot_render = torch.randn(S, C, H, W, D + (1 if depth else 0), generator=g)
        self.cot_alpha = torch.randn(S, C, H, W, 1, generator=g)
        with torch.no_grad():
            m2, con, dep, radii = torch.ops.geal_splat.projection_ewa(
                scene["means"], scene["quats"], scene["scales"], None, scene["viewmats"], scene["Ks"], W, H, 0.3,
                0.01, 1e10)
        N = scene["means"].shape[1]
        self.projected = (m2.reshape(S * C, N, 2), con.reshape(S * C, N, 3), dep.reshape(S * C, N),
                          radii.amax(-1).reshape(S * C, N))  # radii are per axis, [S, C, N, 2]
        opac = (scene["opacities"][:, None, :] * (radii.amax(-1) > 0)).reshape(S * C, N)
        self.base = ScalarRasterizer(m2.reshape(S * C, N, 2).numpy(), con.reshape(S * C, N, 3).numpy(),
                                     opac.contiguous().numpy(), scene["colors"].numpy() if D else None,
                                     dep.reshape(S * C, N).contiguous().numpy(), W, H, depth)
        self.v_out = self.cot_render.reshape(S * C, H, W, -1).numpy()
        self.v_alpha = self.cot_alpha.reshape(S * C, H, W).numpy()

    def check(self) -> float:
        """Largest difference between the baseline's render (and alpha) and geal_splat's."""
        import numpy as np

        with self.torch.no_grad():
            render, alphas, _ = self.gs.rasterization(**self.leaves, **self.fixed)
        out, alpha = self.base.forward()
        I = out.shape[0]
        diff = max(float(np.abs(out - render.reshape(I, *out.shape[1:]).numpy()).max()),
                   float(np.abs(alpha - alphas.reshape(alpha.shape).numpy()).max()))
        return diff

    def gs_fwd(self):
        with self.torch.no_grad():
            self.gs.rasterization(**self.leaves, **self.fixed)

    def gs_fwdbwd(self):
        render, alphas, _ = self.gs.rasterization(**self.leaves, **self.fixed)
        self.torch.autograd.grad([render, alphas], list(self.leaves.values()),
                                 grad_outputs=[self.cot_render, self.cot_alpha])

    def ops_fwdbwd(self):
        """Binning, compositing forward (with its hit log) and backward: the ops after projection."""
        ops, (m2, con, dep, radii) = self.torch.ops.geal_splat, self.projected
        W, H, opac, col = self.scene["width"], self.scene["height"], self.scene["opacities"], self.scene["colors"]
        off, ids = ops.intersect_tiles(m2, con, opac, dep, radii, W, H, 16)
        out = ops.rasterize_to_pixels(m2, con, col, opac, None, None, off, ids, W, H, 16, 0, False, True)
        ops.rasterize_to_pixels_backward(m2, con, col, opac, None, None, off, ids, W, H, 16, False, out[0], out[1],
                                         out[4], out[5], out[6])

    def projection(self):
        s = self.scene
        self.torch.ops.geal_splat.projection_ewa(s["means"], s["quats"], s["scales"], None, s["viewmats"], s["Ks"],
                                                 s["width"], s["height"], 0.3, 0.01, 1e10)

    def base_fwd(self):
        self.base.forward()

    def base_fwdbwd(self):
        self.base.forward()
        self.base.backward(self.v_out, self.v_alpha)


def cpu_time(fn) -> float:
    t0 = time.thread_time()
    fn()
    return time.thread_time() - t0


def measure(case: Case, paths, passes, repeats: int) -> dict:
    """{(who, pass): median time} with who = a path name or 'scalar', interleaved round by round."""
    return medians(measure_rounds(case, paths, passes, repeats))


def medians(rounds: dict) -> dict:
    """{(who, pass): median time} of measure_rounds' per-round times."""
    return {k: statistics.median(v) for k, v in rounds.items()}


def floor_holds(ratio: float, per_round: dict | None, floor: float | None) -> bool | None:
    """Whether a speed-up floor holds: both the ratio of the medians and the median of the rounds' own
    ratios reach it (None without a floor). A drift of the host's speed during a run can lift either
    figure alone: on the Zen 5 EPYC the GEAL batch once read 4.2x by medians and 3.74x per round."""
    if floor is None:
        return None
    return ratio >= floor and (per_round is None or per_round["median"] >= floor)


def round_ratios(rounds: dict, path: str, p: str) -> dict:
    """The speed-up of each round (the scalar baseline's time over the path's, both of that round) and
    their median with a 95% bootstrap interval over the rounds.

    A round times the path and the baseline a few milliseconds apart, so a change of the machine's
    speed between minutes (up to 1.7x on the shared hosts) cancels in its ratio, while the ratio of the
    two medians mixes rounds from different minutes.
    """
    import numpy as np

    ratios = np.array(rounds[("scalar", p)]) / np.array(rounds[(path, p)])
    rng = np.random.default_rng(0)
    boot = np.median(rng.choice(ratios, size=(2000, len(ratios)), replace=True), axis=1)
    return {"median": float(np.median(ratios)), "low": float(np.quantile(boot, 0.025)),
            "high": float(np.quantile(boot, 0.975)), "rounds": len(ratios)}


def round_order(sides: list, r: int) -> list:
    """The order in which round `r` times `sides`: row r of a Williams design (a Latin square in which
    every side comes right after every other side equally often: once per n rounds for an even
    count n of sides, once per 2n rounds for an odd count, whose second n rows are the first ones
    reversed).

    A call pays for what the call before it left: after the scalar baseline frees its buffers, glibc
    (with its defaults) hands their pages back to the OS, and the next call faults in and zeroes fresh
    ones (benchmarks/order_effect.py: on the Zen 5 EPYC, the GEAL batch's fwd+bwd on avx512 took up
    to 468 ms right after the baseline against at most 297 ms right after itself). In the fixed
    order used before, the first path (baseline) always came right after the yardstick.
    """
    n = len(sides)
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:  # 0, 1, n-1, 2, n-2, ...
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = n if n % 2 == 0 else 2 * n
    i = r % rows
    row = [sides[(j + i) % n] for j in first]
    return row if i < n else row[::-1]


def measure_rounds(case: Case, paths, passes, repeats: int) -> dict:
    """{(who, pass): [times, one per round]} with who = a path name or 'scalar', interleaved round by round
    (in the order of round_order)."""
    import geal_splat

    times = {}
    for p in passes:  # warm-up: lists, allocations, the baseline's compile
        for path in paths:
            geal_splat.set_isa(path)
            getattr(case, f"gs_{p}")()
        getattr(case, f"base_{p}")()
    for r in range(repeats):
        for p in passes:
            for who in round_order([*paths, "scalar"], r):
                if who == "scalar":
                    times.setdefault(("scalar", p), []).append(cpu_time(getattr(case, f"base_{p}")))
                    continue
                geal_splat.set_isa(who)
                times.setdefault((who, p), []).append(cpu_time(getattr(case, f"gs_{p}")))
    return times


def busy_core_process(core: int | None):
    """A process that spins on one core (pinned to `core` when given) until killed."""
    code = "while True: pass"
    if core is not None:
        code = f"import os; os.sched_setaffinity(0, {{{core}}})\n" + code
    return subprocess.Popen([sys.executable, "-c", code])


def contention(case: Case, paths, repeats: int) -> dict:
    """Wall time of (b)'s fwd+bwd per ISA path: on 1 thread (no busy process), then on 2 threads while
    a busy-loop process pinned to the last core keeps it busy. Rounds interleave the paths; medians.
    Also the parts: the ops after projection (binning, compositing forward and backward) and the
    projection forward alone."""
    import torch

    import geal_splat

    parts = {"whole": case.gs_fwdbwd, "ops_after_projection": case.ops_fwdbwd, "projection_forward": case.projection}

    def rounds(n_threads):
        torch.set_num_threads(n_threads)
        t = {}
        for path in paths:  # warm-up
            geal_splat.set_isa(path)
            for fn in parts.values():
                fn()
        for _ in range(repeats):
            for path in paths:
                geal_splat.set_isa(path)
                for k, fn in parts.items():
                    t0 = time.perf_counter()
                    fn()
                    t.setdefault((path, k), []).append(time.perf_counter() - t0)
        return t

    one = rounds(1)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    busy = busy_core_process(cores[-1] if len(cores) >= 2 else None)
    try:
        time.sleep(0.5)
        two = rounds(2)
        # Control: the same busy core with 1 thread. What 2 threads lose beyond this is threading's;
        # the rest is the busy loop and other jobs sharing the cores (the machine's load average).
        one_busy = rounds(1)
    finally:
        busy.kill()
        busy.wait()
    torch.set_num_threads(1)
    out = {"floor": 1.5, "repeats": repeats, "busy_core": cores[-1] if len(cores) >= 2 else None, "paths": {}}
    for path in paths:
        med1 = {k: statistics.median(one[(path, k)]) for k in parts}
        med2 = {k: statistics.median(two[(path, k)]) for k in parts}
        control = statistics.median(one_busy[(path, "whole")])
        out["paths"][path] = {
            "one_thread_s": med1["whole"], "two_threads_busy_core_s": med2["whole"],
            "one_thread_busy_core_s": control,
            "ratio": med2["whole"] / med1["whole"], "holds": med2["whole"] / med1["whole"] <= 1.5,
            # Against the control: what the second thread costs when the busy core slows every thread.
            "ratio_to_control": med2["whole"] / control,
            "two_threads_busy_core_max_s": max(two[(path, "whole")]),
            "parts_one_thread_s": med1, "parts_two_threads_busy_core_s": med2}
    return out


def print_contention(c: dict) -> None:
    for path, r in c["paths"].items():
        print(f"contention {path}: 1 thread {r['one_thread_s'] * 1e3:.2f} ms, 2 threads + busy core "
              f"{r['two_threads_busy_core_s'] * 1e3:.2f} ms (max {r['two_threads_busy_core_max_s'] * 1e3:.2f} ms), "
              f"ratio {r['ratio']:.2f} (floor <= {c['floor']}) " + ("holds" if r["holds"] else "FAILS") +
              f"; control: 1 thread + busy core {r['one_thread_busy_core_s'] * 1e3:.2f} ms "
              f"(ratio to it {r['ratio_to_control']:.2f})", flush=True)


def use_allocator(name: str) -> None:
    """Applies an --allocator choice (a key of ALLOCATORS) to this process: "kept" runs under
    geal.allocator.keep_freed_memory(), "default" leaves glibc as it is."""
    if name == "kept":
        from geal.allocator import keep_freed_memory

        if not keep_freed_memory():
            raise SystemExit("--allocator kept needs glibc on Linux (geal.allocator.keep_freed_memory)")


def run(args) -> dict:
    import torch

    import geal_splat

    use_allocator(args.allocator)
    torch.set_num_threads(1)
    paths = geal_splat.build_info()["isa_available"]
    doc = {"cpu": cpu_model(), "paths": paths, "compiled": geal_splat.build_info()["isa_compiled"],
           "torch": torch.__version__, "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
           "loadavg_start": os.getloadavg(), "repeats": args.repeats, "timing": "median thread CPU time, 1 thread",
           "baseline": "benchmarks/scalar_baseline (g++ -O3 -march=native, one thread, per-pixel depth-sorted "
                       "lists, no tiles, no explicit SIMD; handed the projected 2D Gaussians)",
           "allocator": ALLOCATORS[args.allocator], "scenes": [], "channels": [], "contention": None}
    if args.contention_only:
        case = Case(build_scene(SCENES[0][2]), "RGB")
        doc["contention"] = contention(case, paths, args.contention_repeats)
        doc["loadavg_end"] = os.getloadavg()
        doc["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
        return doc
    scenes = SCENES[:2] if args.quick else SCENES
    for key, label, spec, mode, floors in scenes:
        case = Case(build_scene(spec), mode)
        diff = case.check()
        passes = ("fwd", "fwdbwd")
        raw = measure_rounds(case, paths, passes, args.repeats)
        t = medians(raw)
        rows = []
        for p in passes:
            for path in paths:
                ratio = t[("scalar", p)] / t[(path, p)]
                per_round = round_ratios(raw, path, p)
                holds = floor_holds(ratio, per_round, floors.get(p))
                rows.append({"pass": p, "path": path, "geal_splat_s": t[(path, p)], "scalar_s": t[("scalar", p)],
                             "speedup": ratio, "round_speedup": per_round, "floor": floors.get(p), "holds": holds})
        doc["scenes"].append({"key": key, "label": label, "mode": mode, "max_render_diff": diff, "rows": rows})
        print(f"{label}: render diff vs baseline {diff:.2e}", flush=True)
        case.base.free()
    for d, spec in CHANNEL_SCENES:
        case = Case(build_scene(spec), "RGB")
        t = measure(case, paths, ("fwd", "fwdbwd"), args.repeats)
        doc["channels"].append({"channels": d, **{f"{path}_{p}_s": t[(path, p)] for path in paths
                                                   for p in ("fwd", "fwdbwd")}})
        case.base.free()
    case = Case(build_scene(SCENES[0][2]), "RGB")
    doc["contention"] = contention(case, paths, args.contention_repeats)
    print_contention(doc["contention"])
    doc["loadavg_end"] = os.getloadavg()
    doc["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    return doc


def markdown(doc: dict) -> str:
    ms = lambda s: f"{s * 1e3:.2f} ms" if s < 1 else f"{s:.3f} s"  # noqa: E731
    out = [f"# ISA paths against the scalar baseline ({doc['started']})", "",
           f"CPU: **{doc['cpu']}**; paths run: {', '.join(doc['paths'])} (compiled: {', '.join(doc['compiled'])}); "
           f"torch {doc['torch']}; {doc['timing']}, {doc['repeats']} interleaved rounds; 1-minute load average "
           f"{doc['loadavg_start'][0]:.1f} at the start, {doc['loadavg_end'][0]:.1f} at the end.", "",
           f"Baseline: {doc['baseline']}.", "",
           f"Allocator (both sides, one process): {doc.get('allocator', ALLOCATORS['default'])}.", "",
           "*speed-up*: the baseline's median over the path's median. *per round*: the median of "
           "each round's own ratio, with its 95% bootstrap interval over the rounds; a round's two times are "
           "milliseconds apart, so it is the figure a drift of the machine's speed between minutes moves least. "
           "*holds*: both figures reach the floor.", "",
           "| scene | pass | path | geal_splat | scalar baseline | speed-up | per round (95% CI) | floor | holds |",
           "|---|---|---|---|---|---|---|---|---|"]
    for s in doc["scenes"]:
        for r in s["rows"]:
            floor = f"≥ {r['floor']:.0f}×" if r["floor"] else "–"
            holds = "–" if r["holds"] is None else ("yes" if r["holds"] else "**no**")
            rr = r.get("round_speedup")
            per_round = f"{rr['median']:.2f}× ({rr['low']:.2f}–{rr['high']:.2f})" if rr else "–"
            out.append(f"| {s['label']} | {r['pass']} | {r['path']} | {ms(r['geal_splat_s'])} | {ms(r['scalar_s'])} | "
                       f"{r['speedup']:.1f}× | {per_round} | {floor} | {holds} |")
    out += ["", "Baseline render against geal_splat's (max |difference|): " +
            ", ".join(f"{s['label']} {s['max_render_diff']:.1e}" for s in doc["scenes"]) + ".", "",
            "## D ≤ 4 path against wider channel counts (2048 G of (b), 112², 1 view)", "",
            "Forward kernel per path in the second column (rows with a compile-time or a run-time channel count, "
            "or the hit list). The backward takes a compile-time count for D ≤ 4, a run-time one otherwise.", "",
            "| channels | kernel path | " + " | ".join(f"{p} fwd | {p} fwd+bwd" for p in doc["paths"]) + " |",
            "|---|---|" + "---|---|" * len(doc["paths"])]
    for c in doc["channels"]:
        kind = ", ".join(f"{p}: {forward_kernel(c['channels'], p)}" for p in doc["paths"])
        out.append(f"| {c['channels']} | {kind} | " + " | ".join(f"{ms(c[f'{p}_fwd_s'])} | {ms(c[f'{p}_fwdbwd_s'])}"
                                                                for p in doc["paths"]) + " |")
    return "\n".join(out + contention_markdown(doc["contention"])) + "\n"


def contention_markdown(c: dict) -> list:
    ms = lambda s: f"{s * 1e3:.2f} ms" if s < 1 else f"{s:.3f} s"  # noqa: E731
    out = ["", "## (b) fwd+bwd on 2 threads with one core kept busy by another process (wall time)", "",
           f"Median of {c['repeats']} interleaved rounds per path; the busy loop is pinned to core {c['busy_core']}; "
           "the 1-thread times are measured first, without it.", "",
           "| path | 1 thread | 2 threads, one core busy | slowest round | ratio | floor | holds | "
           "control: 1 thread, one core busy | ratio to control |",
           "|---|---|---|---|---|---|---|---|---|"]
    for path, r in c["paths"].items():
        out.append(f"| {path} | {ms(r['one_thread_s'])} | {ms(r['two_threads_busy_core_s'])} | "
                   f"{ms(r['two_threads_busy_core_max_s'])} | {r['ratio']:.2f} | ≤ {c['floor']} | "
                   f"{'yes' if r['holds'] else '**no**'} | {ms(r['one_thread_busy_core_s'])} | {r['ratio_to_control']:.2f} |")
    out += ["", "| path | part | 1 thread | 2 threads, one core busy |", "|---|---|---|---|"]
    for path, r in c["paths"].items():
        for k, t1 in r["parts_one_thread_s"].items():
            out.append(f"| {path} | {k} | {ms(t1)} | {ms(r['parts_two_threads_busy_core_s'][k])} |")
    return out


def main(argv=None) -> int:
    from geal.atomic import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="interleaved rounds per scene (median)")
    ap.add_argument("--quick", action="store_true", help="skip the GEAL batch")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--contention-only", action="store_true",
                    help="only (b) on 2 threads with one core kept busy, per path (writes isa_contention.{json,md})")
    ap.add_argument("--contention-repeats", type=int, default=21, help="rounds of the contention measurement")
    ap.add_argument("--allocator", choices=sorted(ALLOCATORS), default="default",
                    help="glibc as it is, or kept: geal.allocator.keep_freed_memory() as GEAL's trainer runs")
    ap.add_argument("--name", default="isa_floors",
                    help="stem of the files written (e.g. isa_floors_epyc_zen3 to keep one CPU's run beside another's)")
    args = ap.parse_args(argv)
    doc = run(args)
    os.makedirs(args.out, exist_ok=True)
    if args.contention_only:
        atomic_write_text(os.path.join(args.out, "isa_contention.json"), json.dumps(doc, indent=1))
        md = "\n".join([f"# (b) under contention ({doc['started']})", "",
                         f"CPU: **{doc['cpu']}**; torch {doc['torch']}; 1-minute load average "
                         f"{doc['loadavg_start'][0]:.1f} at the start, {doc['loadavg_end'][0]:.1f} at the end."]
                        + contention_markdown(doc["contention"])) + "\n"
        atomic_write_text(os.path.join(args.out, "isa_contention.md"), md)
        print(md)
        return 0
    atomic_write_text(os.path.join(args.out, f"{args.name}.json"), json.dumps(doc, indent=1))
    md = markdown(doc)
    atomic_write_text(os.path.join(args.out, f"{args.name}.md"), md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
