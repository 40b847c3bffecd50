"""`geal data`: write the built-in geal-synth dataset, summarise or draw any LASO/PIAD folder."""


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "data", help="generate geal-synth or summarise a LASO/PIAD dataset folder",
        description="Dataset tools. `geal data synth` writes the built-in procedural dataset "
                    "geal-synth in LASO or PIAD format; `geal data info DIR` counts samples per "
                    "split, setting, class and affordance.")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    synth = actions.add_parser("synth", help="write geal-synth (procedural objects with soft labels)",
                               description="Write geal-synth in the real LASO or PIAD file formats, "
                                           "readable by geal.data.open_dataset and every geal command.")
    synth.add_argument("--out", required=True, help="destination folder")
    synth.add_argument("--objects", type=int, default=2000, help="number of objects (default 2000)")
    synth.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    synth.add_argument("--format", choices=("laso", "piad"), default="laso",
                       help="file format: laso (pickles + question CSV, default) or piad (point files)")
    synth.add_argument("--workers", type=int, default=None,
                       help="processes building objects (default: one per CPU, at most 4, from 200 "
                            "objects on); the output does not depend on it")
    synth.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    synth.set_defaults(func=run)

    info = actions.add_parser("info", help="count samples of a LASO/PIAD folder",
                              description="Print samples and objects per split and setting, and "
                                          "samples per object class and affordance.")
    info.add_argument("dir", help="dataset folder (LASO or PIAD format, real or geal-synth)")
    info.add_argument("--setting", choices=("seen", "unseen", "both"), default="both",
                      help="split definition to count: seen (all samples of each split), unseen (the "
                           "held-out object-affordance pairs of LASO, or classes of PIAD, kept out of train "
                           "and val; test holds only them) or both (default)")
    info.set_defaults(func=run)

    preview = actions.add_parser("preview", help="draw samples of a dataset, coloured by their labels, to a PNG",
                                 description="Draw one panel per (class, affordance) pair of a split, "
                                             "points coloured by the ground-truth score, with the question.")
    preview.add_argument("dir", help="dataset folder (LASO or PIAD format)")
    preview.add_argument("--out", required=True, help="PNG file to write")
    preview.add_argument("--split", choices=("train", "val", "test"), default="test",
                         help="split to draw from (default test)")
    preview.add_argument("--setting", choices=("seen", "unseen"), default="seen",
                         help="split definition: seen (default) or unseen (held-out pairs)")
    preview.add_argument("--count", type=int, default=12, help="number of panels (default 12)")
    preview.add_argument("--seed", type=int, default=0, help="which samples to draw")
    preview.set_defaults(func=run)
    for action in (synth, info, preview):
        action.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    if args.action == "synth":
        return _run_synth(args)
    if args.action == "preview":
        return _run_preview(args)
    return _run_info(args)


def _run_preview(args) -> int:
    from geal.data import open_dataset
    from geal.data.preview import save_preview

    dataset = open_dataset(args.dir, args.split, args.setting)
    out = save_preview(dataset, args.out, count=args.count, seed=args.seed)
    print(f"wrote {out} ({min(args.count, len(dataset))} samples of {dataset.description})")
    return 0


def _run_synth(args) -> int:
    import time

    from geal.data.synth import generate

    start = time.perf_counter()
    out = generate(args.out, args.objects, seed=args.seed, fmt=args.format, progress=not args.no_progress,
                   workers=args.workers)
    print(f"wrote geal-synth ({args.objects} objects, seed {args.seed}, {args.format} format) to {out} "
          f"in {time.perf_counter() - start:.1f} s")
    return 0


def _run_info(args) -> int:
    from collections import Counter

    from geal.data import detect_format, open_dataset

    fmt = detect_format(args.dir)
    settings = ("seen", "unseen") if args.setting == "both" else (args.setting,)
    print(f"{args.dir}: {fmt} format")
    for setting in settings:
        for split in ("train", "val", "test"):
            try:
                dataset = open_dataset(args.dir, split, setting)
            except (FileNotFoundError, ValueError) as error:
                print(f"\n[{setting} / {split}] not available: {error}")
                continue
            print(f"\n[{setting} / {split}] {len(dataset)} samples, {len(dataset.clouds)} objects")
            classes = Counter(dataset.object_classes)
            affordances = Counter(dataset.affordances)
            print("  per class:      " + ", ".join(f"{k} {v}" for k, v in sorted(classes.items())))
            print("  per affordance: " + ", ".join(f"{k} {v}" for k, v in sorted(affordances.items())))
    return 0
