"""`geal train`: one training stage of GEAL (SPEC §4), resumable, single process or torchrun."""

DESCRIPTION = """\
Train one stage of GEAL.

  stage 1  trains the 2D branch on the depth renders of each cloud against the rendered
           ground-truth masks (the 2D backbone stays frozen; its features are cached on disk).
  stage 2  starts from the stage-1 checkpoint (--init, default OUT/stage1/best.pt), freezes the
           2D branch except the CAM up-sampler and trains the 3D branch with
           affordance loss + consistency_weight x CAM consistency.

Each stage writes OUT/stage<N>/: last.pt (every epoch, atomically), best.pt (highest validation
AUC; the validation split, never test), epochs.csv, steps.csv, tensorboard/ and config.yaml.
Without --data, geal-synth is generated into OUT/geal-synth.

Distributed: torchrun --nproc_per_node=K -m geal.cli train ... runs DistributedDataParallel
(gloo on CPU, nccl with CUDA); batch_size is per process; only rank 0 writes.
"""

EPILOG = """\
examples:
  geal train --stage 1 --config default --data data/laso --out runs/laso
  geal train --stage 2 --config default --data data/laso --out runs/laso
  geal train --stage 1 --config my.yaml --out runs/x --resume      # continue after a kill
"""


def add_parser(subparsers):
    import argparse

    parser = subparsers.add_parser("train", help="train stage 1 (2D branch) or stage 2 (3D branch) of GEAL",
                                   description=DESCRIPTION, epilog=EPILOG,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stage", type=int, choices=(1, 2), required=True, help="1: 2D branch, 2: 3D branch")
    parser.add_argument("--config", default="default",
                        help="YAML run configuration, or a shipped one: default (the paper's), quickstart "
                             "(default: %(default)s)")
    parser.add_argument("--data", default=None,
                        help="dataset folder (LASO pickles or PIAD txt files); default: the config's "
                             "data.root, else geal-synth generated into OUT/geal-synth")
    parser.add_argument("--out", default="runs/geal", help="run folder (default: %(default)s)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/stage<N>/last.pt")
    parser.add_argument("--init", default=None,
                        help="checkpoint to start from (stage 2: a stage-1 checkpoint; default OUT/stage1/best.pt)")
    parser.add_argument("--overwrite", action="store_true",
                        help="start the stage afresh even if OUT/stage<N>/ already holds a run")
    parser.add_argument("--cache", default=None,
                        help="backbone feature cache folder (default OUT/feature_cache; runs may share one)")
    parser.add_argument("--epochs", type=int, default=None, help="override the stage's epoch count")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bars")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    import dataclasses

    from geal import config as config_module
    from geal.train import SELECTION_METRIC, train_stage

    run_config = config_module.load(args.config)
    if args.epochs is not None:
        if args.epochs < 1:
            raise ValueError(f"--epochs: expected an integer >= 1, got {args.epochs}")
        name = f"stage{args.stage}"
        setattr(run_config, name, dataclasses.replace(run_config.stage(args.stage), epochs=args.epochs))
    import os

    # A run that fails before it writes anything (no dataset there, a bad --init) must not leave
    # empty OUT/ and OUT/stage<N>/ folders behind that look like a started run.
    created = [folder for folder in (os.path.join(args.out, f"stage{args.stage}"), args.out)
               if not os.path.exists(folder)]
    try:
        result = train_stage(run_config, args.stage, args.out, data_root=args.data, resume=args.resume,
                             init=args.init, progress=not args.no_progress, cache_dir=args.cache,
                             overwrite=args.overwrite)
    except BaseException:
        for folder in created:  # deepest first; only folders this run made and left empty
            try:
                os.rmdir(folder)
            except OSError:
                pass
        raise

    if int(os.environ.get("RANK", "0")) == 0:
        best = "—" if result.best_metric is None else f"{100 * result.best_metric:.1f}%"
        metric = {"auc": "AUC", "aiou": "aIoU"}.get(SELECTION_METRIC, SELECTION_METRIC)
        print(f"stage {args.stage} done: {result.epochs_done} epochs; best validation {metric} {best} "
              f"(epoch {result.best_epoch}) -> {result.best_path}; last -> {result.last_path}")
    return 0
