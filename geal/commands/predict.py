"""`geal predict`: per-point affordance scores for any mesh or point cloud, given a question."""

DESCRIPTION = """\
Answer an affordance question about one object with a trained GEAL checkpoint.

Meshes (PLY with faces, OBJ, STL, OFF, GLB/GLTF) are sampled to 2,048 surface points with trimesh
(seeded); point clouds are read from PLY (no faces), NPY/NPZ ([N, 3]) or text files (x y z rows, or
PIAD point files). The 3D branch answers (the model's inference path), so any object class works;
--object-class only fills the 2D branch's prompt with --mode 2d.

Writes into --out: <stem>_scores.npy (one score per point), <stem>_scores.ply (the points coloured
by score) and <stem>_views.png (the 12 rendered views coloured by score).

Orientation: the model was trained on y-up objects. With --up auto (default) the up axis is the
format's convention (glTF/GLB: y; STL: z, as CAD and 3D-printing tools write it; others: y, as PIAD
and LASO), unless the object clearly stands on a base at its lowest y or z (the points in the bottom
2% of its extent span at least 30% of its footprint, and 1.4 times what the other axis' bottom
spans): then that axis is up. A box, a sphere or a capsule shows no such base and keeps the
convention. The choice is printed; --up y or --up z overrides it."""


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "predict", help="predict per-point affordance scores for a mesh or point cloud",
        description=DESCRIPTION, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, metavar="CK",
                        help="checkpoint written by `geal train` (best.pt of stage 2)")
    parser.add_argument("--points", required=True, metavar="FILE",
                        help="mesh (.ply .obj .stl .off .glb .gltf) or point cloud (.ply .npy .npz .txt)")
    parser.add_argument("--question", required=True, help='the question, e.g. "Where would you grasp this mug?"')
    parser.add_argument("--object-class", default=None, metavar="NAME",
                        help="object class for the 2D prompt (optional; not needed by the 3D branch)")
    parser.add_argument("--out", default="geal-predict", metavar="DIR", help="output folder (default: geal-predict)")
    parser.add_argument("--mode", choices=("3d", "2d"), default="3d",
                        help="3d: the 3D branch (inference, default); 2d: the 2D branch mapped back to the points")
    parser.add_argument("--samples", type=int, default=2048, metavar="N",
                        help="surface points sampled from a mesh (default 2048)")
    parser.add_argument("--up", choices=("auto", "y", "z"), default="auto",
                        help="the file's up axis; z-up objects are turned y-up, the orientation the model was "
                             "trained on. auto (default): the format's convention (glTF/GLB y, STL z, others y "
                             "as PIAD / LASO), overridden by a clear flat base at the lowest y or z; the choice "
                             "is printed. Give y or z when it guesses wrong (the views PNG shows the object on "
                             "its side)")
    parser.add_argument("--seed", type=int, default=0, help="seed of mesh sampling and down-sampling (default 0)")
    parser.add_argument("--no-png", action="store_true", help="skip rendering the 12-view PNG")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    import os

    import numpy as np

    from geal.pointcloud_io import load_object, lock_output_folder, write_scores
    from geal.predict import check_mode, check_question, detect_up_axis, load_model, predict_points, to_y_up

    question = check_question(args.question)  # fail fast, before loading anything heavy
    if args.samples < 64:
        raise ValueError(f"--samples: expected at least 64 surface points, got {args.samples}")
    obj = load_object(args.points, num_samples=args.samples, seed=args.seed)
    up = args.up
    if up == "auto":
        up, reason = detect_up_axis(obj.points, os.path.splitext(args.points)[1])
        obj.notices.append(f"taking {up} as up: {reason}; --up {'y' if up == 'z' else 'z'} if that is wrong")
    if up == "z":
        obj.points = to_y_up(obj.points, "z")
        obj.notices.append(f"turned the object from z-up to y-up (--up {args.up}); the .ply keeps the y-up "
                           f"coordinates")
    loaded = load_model(args.checkpoint)
    notices = list(obj.notices) + check_mode(loaded, args.mode)
    object_class = args.object_class or obj.object_class
    for notice in notices:
        print(f"note: {notice}")

    prediction = predict_points(loaded.model, obj.points, question, object_class=object_class, mode=args.mode,
                                seed=args.seed)
    stem = os.path.splitext(os.path.basename(args.points))[0]
    folder_lock = lock_output_folder(args.out)  # noqa: F841 (held until run returns: one run's set at a time)
    paths = write_scores(args.out, stem, obj.points, prediction.scores)
    if obj.kept_indices is not None:
        from geal.pointcloud_io import atomic_write_bytes
        import io

        buffer = io.BytesIO()
        np.save(buffer, obj.kept_indices)
        paths["indices"] = os.path.join(args.out, f"{stem}_kept_indices.npy")
        atomic_write_bytes(paths["indices"], buffer.getvalue())
    if not args.no_png:
        from geal.pictures import draw_score_views

        title = f"{question}  ({os.path.basename(args.points)}, {len(obj.points)} points, {args.mode} branch)"
        paths["png"] = os.fspath(draw_score_views(prediction.normalized_points, prediction.scores,
                                                  os.path.join(args.out, f"{stem}_views.png"), title=title,
                                                  label="affordance score"))

    scores = prediction.scores
    print(f"{os.path.basename(args.points)}: {len(scores)} points ({obj.source}), question: {question!r}")
    print(f"scores: min {scores.min():.3f}  mean {scores.mean():.3f}  max {scores.max():.3f}  "
          f"points >= 0.5: {int((scores >= 0.5).sum())}")
    for kind, path in paths.items():
        print(f"wrote {kind}: {path}")
    return 0
