"""`geal bench`: timings of the GEAL pipeline on this machine (stage-2 step split, point operators)."""

DESCRIPTION = """\
Benchmark the GEAL pipeline on this machine and print the tables; results go to --out as JSON and
markdown (written atomically).

  step       the wall-time split of one stage-2 training step on a geal-synth batch: 2D backbone,
             rasterizer (depth renders + CAM feature splatting), PointNet++, text encoder, the rest
             of the forward pass, backward, optimizer (the trainer's own step, timed from inside)
  point_ops  PointNet++'s farthest-point sampling, ball query and 3-NN interpolation at the
             configuration's sizes

The accuracy figures (full model vs 3D-only on seen / unseen / corrupted geal-synth) take training
runs and live in benchmarks/bench_geal.py."""


def add_parser(subparsers):
    import argparse

    parser = subparsers.add_parser("bench", help="time a stage-2 step (2D backbone, rasterizer, PointNet++, "
                                   "backward) and the point operators", description=DESCRIPTION,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--what", nargs="+", choices=("step", "point_ops"), default=["step", "point_ops"],
                        help="benchmarks to run (default: both)")
    parser.add_argument("--config", default="quickstart",
                        help="run configuration whose model section is timed: a YAML file or a shipped "
                             "name, default (the paper's sizes) or quickstart (default: %(default)s)")
    parser.add_argument("--batch-size", type=int, default=8, metavar="B", help="clouds per step (default 8)")
    parser.add_argument("--steps", type=int, default=3, metavar="N", help="timed steps after one warm-up (default 3)")
    parser.add_argument("--threads", type=int, default=0, metavar="T",
                        help="torch threads (default 0: torch's choice)")
    parser.add_argument("--out", default="benchmarks/results", metavar="DIR",
                        help="folder for geal_bench.json / geal_bench.md (default: %(default)s)")
    parser.add_argument("--no-progress", action="store_true", help="hide tqdm progress bars")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.set_defaults(func=run)
    return parser


def synth_batch(batch_size: int, seed: int = 0) -> dict:
    """A batch of geal-synth samples (generated into a temporary folder)."""
    import tempfile

    from geal.data import collate_samples, open_dataset
    from geal.data.synth import generate

    with tempfile.TemporaryDirectory(prefix="geal-bench-") as folder:
        generate(folder, num_objects=max(4, batch_size), seed=seed, fmt="laso", progress=False)
        dataset = open_dataset(folder, "train", training=True, seed=seed)
        if len(dataset) == 0:
            raise RuntimeError("geal-synth produced an empty training split")
        return collate_samples([dataset[i % len(dataset)] for i in range(batch_size)])


def run(args) -> int:
    import json
    import os
    import platform
    import time

    import torch

    from geal import config as config_module
    from geal.atomic import atomic_write
    from geal.pipeline_timing import point_ops_markdown, time_point_ops, time_stage2_steps, timing_markdown

    if args.batch_size < 1 or args.steps < 1:
        raise ValueError("--batch-size and --steps must be >= 1")
    if args.threads < 0:
        raise ValueError(f"--threads: expected >= 0, got {args.threads}")
    if args.threads:
        torch.set_num_threads(args.threads)
    run_config = config_module.load(args.config)
    model_config = run_config.model_config()
    results = {"config": args.config, "model": model_config.to_dict(), "machine": platform.platform(),
               "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
               "torch": torch.__version__, "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}
    markdown = [f"# geal bench ({args.config} model configuration)", ""]
    if "step" in args.what:
        from geal.models import GEAL

        torch.manual_seed(0)
        model = GEAL(model_config)
        batch = synth_batch(args.batch_size)
        step = time_stage2_steps(model, batch, steps=args.steps, warmup=1, progress=not args.no_progress,
                                 stage_cfg=run_config.stage2)
        results["stage2_step"] = step
        markdown.append(timing_markdown(step))
    if "point_ops" in args.what:
        ops = time_point_ops(model_config, batch_size=args.batch_size, num_points=model_config.num_points)
        results["point_ops"] = ops
        markdown.append(point_ops_markdown(ops))
    text = "\n".join(markdown)
    print(text)
    os.makedirs(args.out, exist_ok=True)
    with atomic_write(os.path.join(args.out, "geal_bench.json"), "w", encoding="utf-8") as handle:
        json.dump(results, handle, indent=2)
    with atomic_write(os.path.join(args.out, "geal_bench.md"), "w", encoding="utf-8") as handle:
        handle.write(text)
    print(f"wrote {os.path.join(args.out, 'geal_bench.json')} and {os.path.join(args.out, 'geal_bench.md')}")
    return 0
