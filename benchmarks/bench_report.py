"""Turn bench_rasterizer.json into bench_rasterizer.md (tables, floors, limits) and PNG plots."""
from __future__ import annotations

import os
import tempfile

FLOOR_A_S = 0.5  # (a) fwd+bwd, 8 objects, 2 threads
FLOOR_A_SPEEDUP = 50.0  # (a) vs the oracle on the same work
FLOOR_B_S = 3e-3  # (b) 2048 Gaussians RGB 112^2 fwd+bwd, 1 thread
PASS_NAMES = {"fwd": "fwd", "fwdbwd": "fwd+bwd"}


def _ok(r):
    return r if r is not None and "result" in r else None


def _find(runs, **kw):
    for r in runs:
        if all(r.get(k) == v for k, v in kw.items()):
            return r
    return None


def _time(r):
    """Median seconds, scaled to the full work when the oracle ran on a subset."""
    if not _ok(r):
        return None
    return r["result"]["median_s"] * r.get("scale", 1.0)


def _mem(r):
    if not _ok(r):
        return None
    return r["result"]["peak_rss_mb"] - r["result"]["base_rss_mb"]


def _fmt_t(s):
    if s is None:
        return "–"
    return f"{s * 1e3:.2f} ms" if s < 1 else f"{s:.2f} s"


def _kernel_cell(r):
    if not _ok(r):
        return "error"
    cpu = r["result"].get("median_cpu_s")
    return f"{_fmt_t(_time(r))} ({_fmt_t(r['result']['min_s'])}; CPU {_fmt_t(cpu)})"


def _oracle_cell(o):
    if o is None:
        return "–", None
    if "skip" in o:
        return "skipped", None
    if "error" in o:
        return "error", None
    t = _time(o)
    return _fmt_t(t) + (f" (×{o['scale']:.0f} of 1 image)" if o.get("scale") else ""), t


def _table(runs, group):
    rows = ["| configuration | pass | threads | tile | geal_splat wall median (min; CPU time) | peak − base RSS | oracle | speedup | oracle peak − base |",
            "|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for r in runs:
        if r["group"] != group or r["impl"] != "kernel":
            continue
        o = _find(runs, group=group, label=r["label"], impl="oracle", threads=r["threads"], **{"pass": r["pass"]})
        ocell, ot = _oracle_cell(o)
        if o is not None and "skip" in o and o["skip"] not in notes:
            notes.append(o["skip"])
        kt = _time(r)
        speed = f"{ot / kt:.0f}×" if (ot and kt) else "–"
        km = _mem(r)
        om = _mem(o) if o else None
        rows.append(f"| {r['label']} | {PASS_NAMES[r['pass']]} | {r['threads']} | {r['tile_size']} | "
                    f"{_kernel_cell(r)} | {f'{km:.0f} MB' if km is not None else '–'} | {ocell} | "
                    f"{speed} | {f'{om:.0f} MB' if om is not None else '–'} |")
    return "\n".join(rows) + ("\n\n" + "\n".join(f"- {n}" for n in notes) if notes else "")


def _floors(runs):
    lines = ["| floor | measured | verdict |", "|---|---|---|"]
    a2 = _find(runs, group="a", impl="kernel", threads=2, **{"pass": "fwdbwd"})
    oa = _find(runs, group="a", impl="oracle", threads=2, **{"pass": "fwdbwd"})
    ta, to = _time(a2), _time(oa)
    if a2 is not None:
        lines.append(f"| (a) {a2['label']}: fwd+bwd ≤ {FLOOR_A_S} s, 2 threads | {_fmt_t(ta)} | "
                     f"{'PASS' if ta is not None and ta <= FLOOR_A_S else 'FAIL'} |")
        sp = to / ta if (ta and to) else None
        lines.append(f"| (a) ≥ {FLOOR_A_SPEEDUP:.0f}× faster than the oracle (fwd+bwd, 2 threads) | "
                     f"{f'{sp:.0f}×' if sp else '–'} | {'PASS' if sp and sp >= FLOOR_A_SPEEDUP else 'FAIL'} |")
    b1 = _find(runs, group="b", impl="kernel", threads=1, label="RGB 112^2 1 view, 2048 G", **{"pass": "fwdbwd"})
    if b1 is not None:
        tb = _time(b1)
        cb = b1["result"].get("median_cpu_s") if _ok(b1) else None
        lines.append(f"| (b) 2048 G RGB 112² fwd+bwd ≤ 3 ms, 1 thread | wall {_fmt_t(tb)}, CPU time {_fmt_t(cb)} | "
                     f"{'PASS' if tb is not None and tb <= FLOOR_B_S else 'FAIL'} (by wall time; "
                     f"{'PASS' if cb is not None and cb <= FLOOR_B_S else 'FAIL'} by CPU time) |")
    big = _find(runs, group="big", impl="kernel", **{"pass": "fwd"})
    if big is not None:
        dense_gb = 1e6 * 1024 * 1024 * 4 / 1e9
        if _ok(big):
            res = big["result"]
            lines.append(f"| 1e6 G at 1024² RGB forward completes, no pixel×Gaussian tensor | {_fmt_t(_time(big))}; "
                         f"peak − base {_mem(big):.0f} MB, process lifetime peak {res['lifetime_maxrss_mb']:.0f} MB "
                         f"(a dense float32 pixel×Gaussian tensor alone would be {dense_gb:.0f} GB) | PASS |")
        else:
            lines.append("| 1e6 G at 1024² RGB forward completes | error (see Errors) | FAIL |")
    return "\n".join(lines)


def _thread_scaling(runs):
    lines = ["| configuration | pass | 1 thread | 2 threads | speedup 1 → 2 |", "|---|---|---|---|---|"]
    for r in runs:
        if r["impl"] != "kernel" or r["threads"] != 1 or r["group"] not in ("a", "b"):
            continue
        r2 = _find(runs, group=r["group"], label=r["label"], impl="kernel", threads=2, tile_size=r["tile_size"],
                   **{"pass": r["pass"]})
        t1, t2 = _time(r), _time(r2)
        lines.append(f"| {r['label']} | {PASS_NAMES[r['pass']]} | {_fmt_t(t1)} | {_fmt_t(t2)} | "
                     f"{f'{t1 / t2:.2f}×' if t1 and t2 else '–'} |")
    return "\n".join(lines)


def _breakdown(runs, doc):
    parts = ("projection", "intersection (binning + sort)", "blend forward", "blend backward", "projection backward")
    lines = ["| configuration | threads | " + " | ".join(parts) + " | sum |", "|---|---|" + "---|" * (len(parts) + 1)]
    limit = ["| configuration | threads | blended pairs (hits) | blend forward CPU time per hit | cycles per hit "
             "(nominal clock) | channel FLOPs per hit | channel GFLOP per CPU-second vs 1-core nominal |",
             "|---|---|---|---|---|---|---|"]
    info = doc.get("machine", {})
    mhz = info.get("cpu_mhz") or 0.0
    lanes = 16 if info.get("avx512") else 8
    for r in runs:
        if r["group"] != "breakdown" or not _ok(r):
            continue
        res = r["result"]
        ts = [res["parts"][p]["median_s"] for p in parts]
        total = sum(ts)
        lines.append(f"| {r['label']} | {r['threads']} | " +
                     " | ".join(f"{_fmt_t(t)} ({100 * t / total:.0f}%)" for t in ts) + f" | {_fmt_t(total)} |")
        hits = res.get("n_hits", -1)
        # One thread only: with two, a render this small leaves a thread spinning, which CPU time counts.
        if hits is None or hits <= 0 or r["threads"] != 1:
            continue
        blend_cpu = res["parts"]["blend forward"].get("median_cpu_s") or res["parts"]["blend forward"]["median_s"]
        per_hit = blend_cpu / hits  # CPU seconds (all threads) per blended pair
        channel_flops = 2 * res["blend_channels"]  # one multiply-add per channel and hit
        core = mhz * 1e6 * lanes * 2 * 2 / 1e9  # one core: 2 FMA units x (mul + add) x lanes
        gflops_cpu = hits * channel_flops / blend_cpu / 1e9
        limit.append(f"| {r['label']} | {r['threads']} | {hits:.3g} | {per_hit * 1e9:.1f} ns | "
                     f"{f'{per_hit * mhz * 1e6:.0f}' if mhz else '–'} | {channel_flops} | "
                     f"{f'{gflops_cpu:.1f} = {100 * gflops_cpu / core:.0f}% of {core:.0f}' if core else '–'} |")
    return "\n".join(lines), "\n".join(limit)


def _plots(runs, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    sweeps = (("gaussians", "Gaussians", lambda r: r["scene"]["gaussians"]),
              ("resolution", "image side (px)", lambda r: r["scene"]["width"]),
              ("channels", "channels D", lambda r: r["scene"]["channels"]))
    for group, xlabel, xof in sweeps:
        fig, ax = plt.subplots(figsize=(5.5, 4))
        plotted = False
        for impl, style in (("kernel", "-o"), ("oracle", "--s")):
            for p in ("fwd", "fwdbwd"):
                pts = sorted((xof(r), _time(r)) for r in runs
                             if r["group"] == group and r["impl"] == impl and r["pass"] == p and _time(r))
                if pts:
                    plotted = True
                    ax.plot(*zip(*pts), style, label=f"{'geal_splat' if impl == 'kernel' else 'dense oracle'} {PASS_NAMES[p]}")
        if not plotted:
            plt.close(fig)
            continue
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median time (s)")
        ax.set_title(f"sweep over {group} (2 threads)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        written.append(_save(fig, out, f"sweep_{group}.png"))
        plt.close(fig)

    tile = [r for r in runs if r["group"] == "tile" and _time(r)]
    if tile:
        fig, ax = plt.subplots(figsize=(6, 4))
        labels = sorted({r["label"] for r in tile})
        for i, ts in enumerate((8, 16, 32)):
            vals = [_time(_find(tile, label=l, tile_size=ts)) or 0 for l in labels]
            ax.bar([j + 0.27 * (i - 1) for j in range(len(labels))], [v * 1e3 for v in vals], width=0.27, label=f"tile {ts}")
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels([l.replace(", tile size", "") for l in labels], fontsize=7)
        ax.set_ylabel("fwd+bwd median (ms)")
        ax.set_yscale("log")
        ax.legend()
        ax.set_title("tile size (2 threads)")
        written.append(_save(fig, out, "tile_size.png"))
        plt.close(fig)

    bd = [r for r in runs if r["group"] == "breakdown" and _ok(r)]
    if bd:
        parts = ("projection", "intersection (binning + sort)", "blend forward", "blend backward", "projection backward")
        fig, ax = plt.subplots(figsize=(9, 4))
        names = [f"{r['label']}\n{r['threads']} thr" for r in bd]
        totals = [sum(r["result"]["parts"][p]["median_s"] for p in parts) for r in bd]
        bottom = [0.0] * len(bd)
        for p in parts:
            share = [100 * r["result"]["parts"][p]["median_s"] / t for r, t in zip(bd, totals)]
            ax.bar(names, share, bottom=bottom, label=p)
            bottom = [b + s for b, s in zip(bottom, share)]
        for i, t in enumerate(totals):
            ax.text(i, 101, _fmt_t(t), ha="center", fontsize=7)
        ax.set_ylabel("share of fwd+bwd op time (%)")
        ax.set_ylim(0, 110)
        ax.tick_params(axis="x", labelsize=7)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.set_title("where the time goes")
        written.append(_save(fig, out, "breakdown.png"))
        plt.close(fig)

    mem = sorted((r["scene"]["gaussians"], _mem(r), r["pass"]) for r in runs
                 if r["group"] == "gaussians" and r["impl"] == "kernel" and _ok(r))
    if mem:
        fig, ax = plt.subplots(figsize=(5.5, 4))
        for p in ("fwd", "fwdbwd"):
            pts = [(n, m) for n, m, q in mem if q == p]
            ax.plot(*zip(*pts), "-o", label=PASS_NAMES[p])
        ax.set_xscale("log")
        ax.set_xlabel("Gaussians (256², RGB)")
        ax.set_ylabel("peak RSS − base (MB)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        ax.set_title("peak memory (fresh process per point)")
        written.append(_save(fig, out, "memory.png"))
        plt.close(fig)
    return written


def _save(fig, out, name):
    path = os.path.join(out, name)
    fd, tmp = tempfile.mkstemp(dir=out, prefix=".tmp_", suffix=".png")
    os.close(fd)
    fig.tight_layout()
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    return name


def write_report(doc: dict, out: str) -> str:
    """Write bench_rasterizer.md and the PNGs into out; return the markdown."""
    runs = doc["runs"]
    info = doc.get("machine", {})
    loads = [r["result"]["loadavg_start"] for r in runs if _ok(r)]
    errors = [r for r in runs if "error" in r]
    bd_table, limit_table = _breakdown(runs, doc)
    pngs = _plots(runs, out)
    isa = info.get("build_info", {}).get("isa", "?")
    where = f"_CPU: {info.get('cpu_model', '?')}; geal_splat kernel path: {isa}._"
    md = [
        "# geal_splat rasterizer benchmarks",
        "",
        f"Command: `{doc['command']}` — started {doc['started']}, finished {doc.get('finished', '(unfinished)')}.",
        f"Machine: {info.get('cpu_model', '?')}, {info.get('cpus')} CPUs, torch {info.get('torch')}, "
        f"build {info.get('build_info', {})}, extension {info.get('kernel', {})}. "
        f"1-minute load average during the runs: {min(loads):.1f} – {max(loads):.1f} (other jobs shared the machine)."
        if loads else "",
        "",
        f"Timing: median of repeated runs after warm-up; 'fwd' under no_grad, 'fwd+bwd' = forward + VJP with random cotangents via "
        f"autograd.grad to means, quats, scales, opacities, colours. Memory: {doc.get('memory_method')}.",
        "The oracle is geal_splat._torch_impl (dense, every pixel against every Gaussian, autograd with "
        "per-chunk checkpointing); it ran once per configuration.",
        "",
        "## Floors",
        "",
        _floors(runs),
        "",
        "## (a) GEAL workload",
        "",
        _table(runs, "a"),
        "",
        "## (b) RGB, one 112×112 view",
        "",
        _table(runs, "b"),
        "",
        "## Thread scaling",
        "",
        _thread_scaling(runs),
        "",
        "## Where the time goes (each op timed on its own, tile 16)",
        "",
        bd_table,
        "",
        "## Blend loop against the machine's limit",
        "",
        "One thread. Hits are the (pixel, Gaussian) pairs the blend actually composites: the length of the forward's hit "
        "log, counted one image at a time. Per hit, the forward evaluates σ, exp and α on its pixel's lane "
        "(with the other lanes of the row vector, and the rows it skips), updates T, compacts the hit and adds "
        "w·c to every channel. 'Channel FLOPs' counts only that last multiply-add per channel, the part that "
        "grows with D; the per-hit cycles against the channel FLOPs at one core's nominal peak (clock × SIMD "
        "lanes × 2 FMA units × 2) say how far the loop is from the machine's limit. sgemm GFLOP/s of torch's MKL "
        f"on a 2048² product in this run, for scale: {doc.get('sgemm_gflops')}.",
        "",
        limit_table,
        "",
        "## Sweeps (2 threads)",
        "",
        "### Gaussians (RGB, 256², one view)",
        "",
        _table(runs, "gaussians"),
        "",
        _table(runs, "big") if any(r["group"] == "big" for r in runs) else "",
        "",
        "### Resolution (20,000 Gaussians, RGB)",
        "",
        _table(runs, "resolution"),
        "",
        "### Channels (2,048 Gaussians, 112², one view)",
        "",
        _table(runs, "channels"),
        "",
        "### Tile size (fwd+bwd)",
        "",
        _table(runs, "tile"),
        "",
        "## Plots",
        "",
        *[f"![{p}]({p})" for p in pngs],
        "",
    ]
    # Every table names the CPU and the ISA path it ran on (the kernels are chosen at run time).
    md = [x for line in md for x in ((line, "", where) if isinstance(line, str) and line.startswith("## ") else (line,))]
    isa_md = os.path.join(out, "isa_floors.md")
    if os.path.exists(isa_md):
        with open(isa_md) as f:
            md += ["", "## ISA paths against the scalar baseline (benchmarks/bench_isa_floors.py)", "",
                   f.read().split("\n", 1)[1].strip(), ""]
    if errors:
        md += ["## Errors", ""] + [f"- {r['label']} ({r['impl']} {r['pass']}): `{r['error'].strip().splitlines()[-1]}`"
                                   for r in errors]
    text = "\n".join(md) + "\n"
    fd, tmp = tempfile.mkstemp(dir=out, prefix=".tmp_")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, os.path.join(out, "bench_rasterizer.md"))
    return text
