"""`geal eval`: the paper's tables for a checkpoint — clean (seen / unseen), corrupted, ablation."""

DESCRIPTION = """\
Evaluate a GEAL checkpoint on a dataset folder (LASO pickles or PIAD txt files, e.g. geal-synth)
and print + write the paper's tables (markdown and JSON): overall AUC / aIoU / SIM / MAE, per object
class and per affordance. Questions are Question0; scores come from the 3D branch (the model's
inference path) with the checkpoint's own configuration, multi-level fusion included.

--corrupt DIR adds the corruption suite written by `geal corrupt`: one row per corruption type
(mean over its five levels), per-level values in the JSON.

--ablation ROW[=CK] ... writes Table 5's rows instead, each from its own checkpoint (ROW alone uses
--checkpoint):
  2d        2D only: the 2D branch's per-view scores mapped back to the points (top-K weighted sum);
            any checkpoint with a trained 2D branch (stage 1, or the full model's stage 2)
  3d        3D only: trained with `model: {use_2d: false, use_cam: false}` (stage 2 only;
            add use_gafm: false for the bare single-level baseline)
  2d3d_cam  2D + 3D + CAM: trained with `model: {use_gafm: false}` (stages 1 and 2)
  full      full model with GAFM: default flags (use_2d, use_cam, use_gafm true)
Example: geal eval --data geal-synth --split seen --ablation 2d=full/stage2/best.pt \\
           3d=only3d/stage2/best.pt 2d3d_cam=nogafm/stage2/best.pt full=full/stage2/best.pt"""


def add_parser(subparsers):
    import argparse

    parser = subparsers.add_parser("eval", help="evaluate a checkpoint: clean, unseen, corrupted and ablation tables",
                                   description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", metavar="CK", help="checkpoint written by `geal train` (stage 2 best.pt)")
    parser.add_argument("--data", required=True, metavar="DIR", help="dataset folder (LASO or PIAD format)")
    parser.add_argument("--split", choices=("seen", "unseen"), default="seen",
                        help="setting: seen or unseen objects / object-affordance pairs (default seen)")
    parser.add_argument("--subset", choices=("test", "val"), default="test",
                        help="which split of the data to score (default test; the model was selected on val)")
    parser.add_argument("--corrupt", metavar="DIR", help="corrupted suite from `geal corrupt` to evaluate as well")
    parser.add_argument("--out", default="geal-eval", metavar="DIR", help="output folder (default geal-eval)")
    parser.add_argument("--batch-size", type=int, default=8, metavar="B", help="samples per forward pass (default 8)")
    parser.add_argument("--mode", choices=("3d", "2d"), default="3d",
                        help="branch that scores the points: 3d (inference, default) or 2d (mapped back)")
    parser.add_argument("--ablation", nargs="+", metavar="ROW[=CK]",
                        help="Table 5 rows to evaluate: 2d, 3d, 2d3d_cam, full (each ROW=CHECKPOINT or ROW)")
    parser.add_argument("--max-samples", type=int, default=0, metavar="N",
                        help="score only the first N samples of each set (0 = all; for quick looks)")
    parser.add_argument("--no-png", action="store_true", help="skip the PNG heatmaps of the tables")
    parser.add_argument("--no-progress", action="store_true", help="hide the tqdm progress bars")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.set_defaults(func=run)
    return parser


def parse_ablation(items, default_checkpoint):
    """ROW[=CK] items -> {row: checkpoint}; raises ValueError on unknown rows or missing checkpoints."""
    from geal.evaluate import ABLATION_ROWS

    rows = {}
    for item in items:
        row, _, checkpoint = item.partition("=")
        row = row.strip()
        if row not in ABLATION_ROWS:
            raise ValueError(f"--ablation: unknown row {row!r}; expected {', '.join(ABLATION_ROWS)}")
        checkpoint = checkpoint.strip() or default_checkpoint
        if not checkpoint:
            raise ValueError(f"--ablation {row}: give a checkpoint as {row}=FILE or with --checkpoint")
        rows[row] = checkpoint
    return rows


def run(args) -> int:
    import os

    from geal.data import open_dataset
    from geal.evaluate import (ABLATION_ROWS, ablation_markdown, corruption_markdown, evaluate_ablation,
                               evaluate_corruptions, evaluate_model, model_flags, results_markdown,
                               write_ablation_picture, write_corruption_picture, write_result_pictures,
                               write_results)
    from geal.predict import check_mode, load_model

    if args.batch_size < 1:
        raise ValueError(f"--batch-size: expected an integer >= 1, got {args.batch_size}")
    if args.max_samples < 0:
        raise ValueError(f"--max-samples: expected an integer >= 0, got {args.max_samples}")
    if not os.path.isdir(args.data):
        raise FileNotFoundError(f"--data: no such folder: {args.data}")
    progress = not args.no_progress
    dataset = open_dataset(args.data, args.subset, setting=args.split, training=False)
    written, pictures = [], []

    if args.ablation:
        rows = parse_ablation(args.ablation, args.checkpoint)
        models = {}
        cache = {}
        for row, checkpoint in rows.items():
            if checkpoint not in cache:
                cache[checkpoint] = load_model(checkpoint)
            loaded = cache[checkpoint]
            if ABLATION_ROWS[row][1] == "3d" and loaded.stage == 1:
                raise ValueError(f"--ablation {row}: {checkpoint} is a stage-1 checkpoint, whose 3D branch is "
                                 "untrained; give the stage-2 checkpoint (stage2/best.pt)")
            models[row] = (loaded.model, checkpoint)
        result = evaluate_ablation(models, dataset, batch_size=args.batch_size, max_samples=args.max_samples,
                                   progress=progress)
        result.update(data=os.path.abspath(args.data), setting=args.split, subset=args.subset)
        markdown = ablation_markdown(result, title=f"Ablation (Table 5), {args.split}, {args.subset} split")
        print(markdown)
        written.append(write_results(args.out, f"ablation_{args.split}", result, markdown))
        if not args.no_png:
            pictures.append(write_ablation_picture(args.out, f"ablation_{args.split}", result))
    else:
        if not args.checkpoint:
            raise ValueError("--checkpoint: required (or use --ablation ROW=CK ...)")
        loaded = load_model(args.checkpoint)
        notices = check_mode(loaded, args.mode)
        trained_setting = getattr(getattr(loaded.run_config, "data", None), "setting", None)
        if args.split == "unseen" and trained_setting == "seen":
            notices.append("this checkpoint was trained in the seen setting, whose training split holds the "
                           "'unseen' pairs / classes too: train with data.setting: unseen to measure generalisation")
        for notice in notices:
            print(f"note: {notice}")
        meta = {"checkpoint": os.path.abspath(args.checkpoint), "stage": loaded.stage, "epoch": loaded.epoch,
                "flags": model_flags(loaded.model), "data": os.path.abspath(args.data), "setting": args.split,
                "subset": args.subset}
        result = evaluate_model(loaded.model, dataset, batch_size=args.batch_size, mode=args.mode,
                                max_samples=args.max_samples, progress=progress, desc=f"{args.split}")
        result.update(meta)
        markdown = results_markdown(result, title=f"{args.split} ({args.subset} split, {result['num_samples']} "
                                                  f"samples, {args.mode} branch)")
        print(markdown)
        written.append(write_results(args.out, f"eval_{args.split}", result, markdown))
        if not args.no_png:
            pictures.extend(write_result_pictures(args.out, f"eval_{args.split}", result))
        if args.corrupt:
            corrupted = evaluate_corruptions(loaded.model, args.corrupt,
                                             batch_size=args.batch_size, mode=args.mode,
                                             max_samples=args.max_samples, progress=progress)
            corrupted.update(meta, corrupt=os.path.abspath(args.corrupt))
            markdown = corruption_markdown(corrupted, title=f"Corruptions ({os.path.basename(os.path.abspath(args.corrupt))})")
            print(markdown)
            written.append(write_results(args.out, "eval_corrupt", corrupted, markdown))
            if not args.no_png:
                pictures.append(write_corruption_picture(args.out, "eval_corrupt", corrupted))
    for paths in written:
        print(f"wrote {paths['md']} and {paths['json']}")
    for path in pictures:
        print(f"wrote {path}")
    return 0
