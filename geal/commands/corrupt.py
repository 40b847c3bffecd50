"""`geal corrupt`: write the 35 corrupted test sets (7 kinds x 5 levels) of a dataset.

PIAD-C / LASO-C when given the real PIAD or LASO folders, geal-synth-C by default (a geal-synth
dataset is generated into a temporary folder first). Optionally draws the corruption gallery of one
object as a PNG.
"""

DEFAULT_SYNTH_OBJECTS = 200


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "corrupt",
        help="write the 35 corrupted sets (PIAD-C / LASO-C / geal-synth-C) of a test split",
        description=(
            "Apply the 7 corruptions (scale, jitter, rotate, drop_global, drop_local, add_global, add_local) "
            "at levels 1-5 to one split of a LASO or PIAD folder and write each set to OUT/{kind}_{level}/ in the "
            "input's format, plus OUT/manifest.json (counts per kind and level, seed, source). Without --data a "
            "geal-synth dataset is generated first (geal-synth-C). Interrupted runs resume: finished sets are kept."
        ),
    )
    parser.add_argument("--data", help="LASO or PIAD dataset folder (default: generate geal-synth)")
    parser.add_argument("--out", required=True, help="destination folder of the suite")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"), help="split to corrupt (default test)")
    parser.add_argument("--setting", default="seen", choices=("seen", "unseen"), help="seen or unseen samples (default seen)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the corruptions (default 0)")
    parser.add_argument("--kinds", nargs="+", metavar="KIND", help="only these kinds (default all 7)")
    parser.add_argument("--levels", nargs="+", type=int, metavar="LEVEL", help="only these levels (default 1-5)")
    parser.add_argument("--synth-objects", type=int, default=DEFAULT_SYNTH_OBJECTS,
                        help=f"objects of the generated geal-synth dataset without --data (default {DEFAULT_SYNTH_OBJECTS})")
    parser.add_argument("--synth-format", default="laso", choices=("laso", "piad"),
                        help="file format of the generated geal-synth dataset (default laso)")
    parser.add_argument("--gallery", metavar="PNG",
                        help="also draw the corruption gallery (7 kinds x 5 levels) of the split's first object")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    import json
    import tempfile
    from pathlib import Path

    from geal import corrupt

    kinds = tuple(args.kinds) if args.kinds else corrupt.CORRUPTIONS
    levels = tuple(args.levels) if args.levels else corrupt.LEVELS
    for kind in kinds:
        for level in levels:
            corrupt.severity(kind, level)  # clear errors for unknown kinds / levels before any work
    with tempfile.TemporaryDirectory(prefix="geal-synth-") as scratch:
        if args.data:
            data = Path(args.data)
            if not data.is_dir():
                raise FileNotFoundError(f"--data: dataset folder not found: {data}")
            source = None
        else:
            from geal.data import synth

            if args.synth_objects < 1:
                raise ValueError(f"--synth-objects must be >= 1, got {args.synth_objects}")
            data = Path(scratch) / "geal-synth"
            print(f"no --data: generating geal-synth ({args.synth_objects} objects, seed {args.seed}, "
                  f"{args.synth_format} format) to corrupt it")
            synth.generate(data, args.synth_objects, seed=args.seed, fmt=args.synth_format)
            source = f"geal-synth (generated: objects={args.synth_objects}, seed={args.seed}, format={args.synth_format})"
        try:
            manifest = corrupt.write_suite(data, args.out, split=args.split, setting=args.setting, seed=args.seed,
                                           kinds=kinds, levels=levels, source=source)
        except ValueError as error:
            if source is not None and "no samples" in str(error):
                raise ValueError(f"the generated geal-synth ({args.synth_objects} objects) has no {args.split} "
                                 f"samples for setting {args.setting}: raise --synth-objects") from None
            raise
        if args.gallery:
            from geal import pictures

            from geal.data import PIAD_AFFORDANCES

            obj = corrupt.read_source(data, manifest["format"], args.split, args.setting)[0]
            # Colour by one affordance: the first annotated (LASO) or first non-empty column (PIAD).
            if "entries" in obj:
                column, affordance = 0, obj["entries"][0]["affordance"]
            else:
                column = int((obj["labels"].max(axis=0) > 0).argmax())
                affordance = PIAD_AFFORDANCES[column]
            pictures.corruption_gallery(obj["points"], obj["labels"][:, column], args.gallery, seed=args.seed,
                                        title=f"corruptions of {obj['key']} ({affordance}, seed {args.seed})")
            print(f"wrote {args.gallery}")
    out = Path(args.out)
    print(f"wrote {len(manifest['sets'])} corrupted sets of {manifest['clean']['objects']} objects / "
          f"{manifest['clean']['samples']} samples to {out} (manifest: {out / corrupt.MANIFEST})")
    print(json.dumps({name: entry["samples"] for name, entry in manifest["sets"].items()}))
    return 0
