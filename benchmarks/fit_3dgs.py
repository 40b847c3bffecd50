"""A small real 3D Gaussian Splatting fit on CPU with geal_splat as the gsplat rasterizer.

The fit of tests/geal_splat/test_fit_3dgs.py (geal_splat.fitting.fit_3dgs: 6 views of a procedural
textured object, Adam on means / quats / scales / opacities / SH, gsplat-style densification from
meta["means2d"].grad, pose refinement of 4 perturbed cameras through the viewmats gradient), timed.
Prints held-out PSNR, training PSNR, pose errors and the time per step, and writes a PNG of the
held-out target next to the render (and, with --json, the numbers).

    OMP_NUM_THREADS=1 python benchmarks/fit_3dgs.py --threads 1 --out benchmarks/results
    python benchmarks/fit_3dgs.py --steps 600 --size 128 --max-gaussians 12000
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import zlib

import torch

from geal_splat.fitting import FitConfig, fit_3dgs


def write_png(path: str, image: torch.Tensor) -> None:
    """Writes an [H, W, 3] image in [0, 1] as an 8-bit RGB PNG (no imaging library needed)."""
    img = (image.clamp(0, 1) * 255 + 0.5).to(torch.uint8).contiguous()
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + bytes(img[row].reshape(-1).tolist()) for row in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
    with open(path, "wb") as f:
        f.write(png)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--size", type=int, default=64, help="image width and height")
    ap.add_argument("--max-gaussians", type=int, default=4000)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results", help="folder for fit_3dgs.png (and fit_3dgs.json)")
    ap.add_argument("--json", action="store_true", help="also write the numbers as JSON")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = FitConfig(width=args.size, height=args.size, steps=args.steps, seed=args.seed)
    # Stretch the refinement schedule with the number of steps (the defaults are for 250).
    scale = args.steps / 250
    cfg.strategy.refine_start = int(40 * scale)
    cfg.strategy.refine_stop = int(200 * scale)
    cfg.strategy.refine_every = max(1, int(30 * scale))
    cfg.strategy.max_gaussians = args.max_gaussians
    cfg.pose_start = int(80 * scale)
    r = fit_3dgs(cfg, log_every=max(1, args.steps // 5))
    for h in r["history"]:
        print("  step {step:4d}  held-out PSNR {psnr_test:6.2f} dB  rot err {rot_err:.3f} deg  "
              "centre err {trans_err:.4f}  reprojection err {reproj_err:.3f} px  gaussians {n}".format(**h))
    print(f"held-out PSNR {r['psnr_test_init']:.2f} -> {r['psnr_test']:.2f} dB, train PSNR {r['psnr_train']:.2f} dB")
    print(f"pose error (4 refined cameras, mean): rotation {r['rot_err_init']:.3f} -> {r['rot_err']:.3f} deg, "
          f"centre {r['trans_err_init']:.4f} -> {r['trans_err']:.4f}, reprojection {r['reproj_err_init']:.3f} -> "
          f"{r['reproj_err']:.3f} px")
    print(f"gaussians {r['n_gaussians']} (cloned {r['cloned']}, split {r['split']}, pruned {r['pruned']}); "
          f"{r['time_per_step_s'] * 1e3:.1f} ms per step (6 views of {args.size}x{args.size}, forward + backward "
          f"+ Adam + densification), {torch.get_num_threads()} thread(s)")
    os.makedirs(args.out, exist_ok=True)
    png = os.path.join(args.out, "fit_3dgs.png")
    write_png(png, torch.cat([r["test_target"], r["test_render"]], dim=1))
    print(f"wrote {png} (held-out target | render)")
    if args.json:
        keys = ("psnr_test_init", "psnr_test", "psnr_train", "rot_err_init", "rot_err", "trans_err_init", "trans_err",
                "reproj_err_init", "reproj_err", "n_gaussians", "cloned", "split", "pruned", "time_per_step_s")
        with open(os.path.join(args.out, "fit_3dgs.json"), "w") as f:
            json.dump(dict({k: r[k] for k in keys}, steps=args.steps, size=args.size,
                           threads=torch.get_num_threads()), f, indent=1)


if __name__ == "__main__":
    main()
