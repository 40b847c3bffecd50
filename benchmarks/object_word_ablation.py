"""Does the object's name in the question keep GEAL from new affordances of known classes? (issue 10)

`benchmarks/unseen_transfer.py` found that on a held-out pair of a class trained on its other
affordances (bed/support, earphone/grasp), most maps light a part of one of those *trained*
affordances (the bed's mattress for "lay", the ear cups for "listen"), while held-out pairs of
classes training never shows (mug, scissors, vase) are found above the height rule. A model that
keys its map on the class word would do exactly that. This script tests it: it copies a geal-synth
folder with every question's object phrase replaced by a generic noun ("Where would you grasp this
object?"), trains the same model on it (bench_geal's configuration and training function, unseen
setting), and scores it with unseen_transfer beside the run on the original questions.

    python benchmarks/object_word_ablation.py --data WORK/geal-synth-1000-0 --work WORK/object-word \
        --objects 1000 --epochs-scale 0.2 --variant 3d_only --seed 0 \
        --reference WORK/quickstart/3d_only-unseen-seed0/stage2/best.pt

Writes benchmarks/results/unseen_transfer_object_word_<variant>_seed<seed>.{json,md,png} (the
generic-noun model) and, with --reference, unseen_transfer_object_word_reference_<variant>_seed<seed>.*
(the model trained on the original questions, on the same test samples).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

GENERIC_NOUN = "object"


def generic_copy(data: str, out: str, noun: str = GENERIC_NOUN) -> str:
    """A copy of a geal-synth (LASO) folder whose questions name ``noun`` instead of the object.

    The clouds and annotations are hard links (or copies) of the originals; only
    Affordance-Question.csv is rewritten, from geal's own templates with ``noun`` for the object.
    """
    from geal.data.questions import QUESTION_CSV, TEMPLATES, read_question_csv, write_question_csv

    os.makedirs(out, exist_ok=True)
    for name in os.listdir(data):
        source, target = os.path.join(data, name), os.path.join(out, name)
        if name == QUESTION_CSV or os.path.exists(target) or not os.path.isfile(source):
            continue
        try:
            os.link(source, target)
        except OSError:
            shutil.copy2(source, target)
    pairs = read_question_csv(os.path.join(data, QUESTION_CSV))
    table = {pair: [template.format(obj=noun) for template in TEMPLATES[pair[1]]] for pair in pairs}
    write_question_csv(os.path.join(out, QUESTION_CSV), table)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="geal-synth folder (LASO format) to copy")
    parser.add_argument("--work", required=True, help="folder for the copy and the training run (outside the repo)")
    parser.add_argument("--objects", type=int, default=0, help="as bench_geal --objects (must match --data)")
    parser.add_argument("--epochs-scale", type=float, default=1.0, help="as bench_geal --epochs-scale")
    parser.add_argument("--variant", choices=("full", "3d_only"), default="3d_only")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noun", default=GENERIC_NOUN)
    parser.add_argument("--reference", help="best.pt of the same configuration trained on the original questions")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)

    import bench_geal
    import unseen_transfer

    data = generic_copy(args.data, os.path.join(args.work, "geal-synth-generic"), args.noun)
    (run_config,) = bench_geal.run_configs(["quickstart"], args.epochs_scale, args.objects).values()
    run_dir = os.path.join(args.work, f"{args.variant}-unseen-seed{args.seed}")
    best, seconds = bench_geal.train_variant(run_config, args.variant, "unseen", run_dir, data, print, seed=args.seed)
    print(f"trained in {seconds:.0f} s: {best}")
    label = f"GEAL {args.variant}, questions name '{args.noun}'"
    name = f"object_word_{args.variant}_seed{args.seed}"
    unseen_transfer.main(["--data", data, "--checkpoints", best, "--name", name, "--label", label, "--out", args.out])
    if args.reference:
        unseen_transfer.main(["--data", args.data, "--checkpoints", args.reference,
                              "--name", f"object_word_reference_{args.variant}_seed{args.seed}",
                              "--label", f"GEAL {args.variant}, original questions", "--out", args.out])
    return 0


if __name__ == "__main__":
    sys.exit(main())
