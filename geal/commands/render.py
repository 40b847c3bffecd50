"""`geal render`: pictures of a point cloud rendered with geal_splat — the 12 views coloured by
affordance scores, GEAL's depth images, or the corruption gallery (7 kinds x 5 levels)."""


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "render",
        help="draw the 12 views of a cloud coloured by scores, its depth images, or its corruption gallery",
        description=(
            "Render a point cloud with Gaussian splatting (geal_splat) and save a PNG. --points takes a PIAD "
            "point file (.txt), a NumPy array (.npy/.npz [N, 3]), a PLY/OBJ/STL file, or a LASO objects pickle "
            "(objects_<split>.pkl) with --shape-id. Colour by --scores (a .npy or text file of N values in [0, 1]) "
            "or by --affordance (a PIAD file's score column, or the LASO annotation of that shape). --depth draws "
            "the viridis expected-depth images the 2D backbone sees; --gallery draws the corruption gallery."
        ),
    )
    parser.add_argument("--points", required=True, help="point-cloud file (PIAD .txt, .npy, .ply, ..., or LASO objects_<split>.pkl)")
    parser.add_argument("--shape-id", help="the object to draw from a LASO objects pickle")
    colour = parser.add_mutually_exclusive_group()
    colour.add_argument("--scores", help="per-point scores in [0, 1]: .npy [N] or a text file with N numbers")
    colour.add_argument("--affordance", help="colour by this affordance's ground truth (PIAD file or LASO annotation)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--gallery", action="store_true", help="draw the corruption gallery (7 kinds x 5 levels)")
    mode.add_argument("--depth", action="store_true", help="draw GEAL's 12 depth images (viridis, 112 x 112)")
    parser.add_argument("--out", required=True, help="output PNG file")
    parser.add_argument("--size", type=int, default=224, help="pixels per view (default 224; GEAL renders 112)")
    parser.add_argument("--seed", type=int, default=0, help="corruption seed of the gallery (default 0)")
    parser.add_argument("--view", default="right front", help="view of the gallery cells (default 'right front')")
    parser.add_argument("--title", help="figure title")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.set_defaults(func=run)
    return parser


def load_cloud(path, shape_id=None, affordance=None):
    """Read the cloud (and, with ``affordance``, its ground-truth scores) that ``--points`` names.

    Args:
        path: PIAD .txt file, LASO objects_<split>.pkl (needs shape_id), or any file
            ``geal.pointcloud_io.load_object`` reads.
        shape_id: object of a LASO pickle.
        affordance: name of the affordance whose scores to return.

    Returns:
        (points float32 [N, 3], scores float32 [N] or None, description str).
    """
    import re
    from pathlib import Path

    import numpy as np

    from geal.data import constants

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"--points: no such file: {path}")
    laso_match = re.fullmatch(r"objects_(train|val|test)\.pkl", path.name)
    if laso_match:
        from geal.data import laso

        if not shape_id:
            raise ValueError(f"--points: {path} is a LASO objects pickle; name the object with --shape-id")
        annotations, objects = laso.read_laso_split(path.parent, laso_match.group(1))
        if shape_id not in objects:
            some = ", ".join(sorted(objects)[:5])
            raise ValueError(f"--shape-id: {shape_id!r} is not in {path} (it holds e.g. {some})")
        scores = None
        entries = [a for a in annotations if a["shape_id"] == shape_id]
        object_class = entries[0]["object_class"] if entries else "object"
        if affordance:
            name = constants.canonical_affordance(affordance)
            match = [a for a in entries if a["affordance"] == name]
            if not match:
                have = ", ".join(sorted({a["affordance"] for a in entries})) or "none"
                raise ValueError(f"--affordance: {shape_id} has no {name!r} annotation (it has: {have})")
            scores = match[0]["mask"]
        return objects[shape_id], scores, f"{object_class} {shape_id}"
    if shape_id:
        raise ValueError("--shape-id only applies to a LASO objects_<split>.pkl file")
    if path.suffix.lower() == ".txt" and _looks_like_piad(path):
        from geal.data import piad

        record = piad.read_piad_file(path)
        scores = None
        if affordance:
            name = constants.canonical_affordance(affordance)
            if name not in record["affordances"]:
                raise ValueError(f"--affordance: {name!r} is not a PIAD affordance ({', '.join(record['affordances'])})")
            scores = record["scores"][:, record["affordances"].index(name)]
        return record["points"], scores, f"{record['object_class']} {record['shape_id']}"
    if affordance:
        raise ValueError(f"--affordance needs a file with ground truth (a PIAD .txt or LASO pickle), not {path.name}")
    from geal.pointcloud_io import load_object

    loaded = load_object(path)
    for notice in loaded.notices:
        print(notice)
    return np.asarray(loaded.points, np.float32), None, path.stem


def load_scores(path, count: int):
    """Per-point scores from a .npy array or a text file (one number per line or whitespace separated)."""
    from pathlib import Path

    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--scores: no such file: {path}")
    try:
        scores = np.load(path, allow_pickle=False) if path.suffix.lower() == ".npy" else np.loadtxt(path, ndmin=1)
    except Exception as error:
        raise ValueError(f"--scores: cannot read {path} ({error})") from None
    scores = np.asarray(scores, dtype=np.float32).reshape(-1)
    if scores.shape[0] != count:
        raise ValueError(f"--scores: {path} holds {scores.shape[0]} values but the cloud has {count} points")
    if not np.isfinite(scores).all() or scores.min() < 0 or scores.max() > 1:
        raise ValueError(f"--scores: {path} must hold finite values in [0, 1]")
    return scores


def _looks_like_piad(path) -> bool:
    with open(path, encoding="utf-8", errors="replace") as handle:
        first = handle.readline().split()
    if len(first) != 22:
        return False
    try:
        float(first[0]), float(first[1])
        return False  # numeric first columns: a plain x y z ... text cloud
    except ValueError:
        return True


def run(args) -> int:
    from pathlib import Path

    from geal import pictures

    if args.size < 16 or args.size > 1024:
        raise ValueError(f"--size must be between 16 and 1024 pixels, got {args.size}")
    if not args.out.lower().endswith(".png"):
        raise ValueError(f"--out must be a .png file, got {args.out}")
    points, scores, what = load_cloud(args.points, args.shape_id, args.affordance)
    label = args.affordance or "score"
    if args.scores:
        scores = load_scores(args.scores, len(points))
    out = Path(args.out)
    if args.gallery:
        pictures.corruption_gallery(points, scores, out, seed=args.seed, view=args.view,
                                    title=args.title or f"corruptions of {what} (seed {args.seed})")
    elif args.depth:
        pictures.draw_depth_views(points, out, title=args.title or f"{what}: depth images (viridis)")
    else:
        title = args.title or (f"{what}: {label}" if scores is not None else what)
        pictures.draw_score_views(points, scores, out, title=title, image_size=args.size, label=label)
    print(f"wrote {out}")
    return 0
