"""One training run of the diagnosis in benchmarks/results/question_conditioning_diagnosis.md: the
quickstart model as 3D-only (stage 2 alone, no 2D branch), trained on geal-synth with model and
stage-2 overrides, then scored on the test split (AUC, aIoU, SIM) and by the question-conditioning
probe (geal.question_sensitivity). One JSON line per run is appended to --log.

    python benchmarks/question_conditioning_sweep.py --name tokens_lr1e-4 --epochs 6 \
        --model '{"sentence_conditioning": false}' --stage '{"lr": 1e-4}'

Each run takes minutes on one core (the diagnosis ran two at a time, one torch thread each).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--name", required=True, help="label of the run (and of its folder under --work)")
    parser.add_argument("--objects", type=int, default=76, help="geal-synth objects (default: the quickstart's 76)")
    parser.add_argument("--data-seed", type=int, default=0, help="geal-synth seed")
    parser.add_argument("--seed", type=int, default=0, help="training seed (RunConfig.seed)")
    parser.add_argument("--epochs", type=int, default=6, help="stage-2 epochs")
    parser.add_argument("--model", default="{}", metavar="JSON", help="GEALConfig overrides")
    parser.add_argument("--stage", default="{}", metavar="JSON", help="stage-2 StageConfig overrides")
    parser.add_argument("--setting", default="seen", choices=("seen", "unseen"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "geal-question-sweep"))
    parser.add_argument("--log", default=os.path.join(HERE, "results", "question_conditioning_sweep.jsonl"))
    args = parser.parse_args(argv)
    sys.path.insert(0, os.path.dirname(HERE))

    import torch

    from geal import config as config_module
    from geal.data import open_dataset
    from geal.data.synth import generate
    from geal.evaluate import evaluate_model
    from geal.question_sensitivity import model_predictor, question_sensitivity
    from geal.train import train_stage

    torch.set_num_threads(args.threads)
    data = os.path.join(args.work, f"geal-synth-{args.objects}-{args.data_seed}")
    if not os.path.isfile(os.path.join(data, "geal_synth.json")):
        generate(data, args.objects, args.data_seed, "laso", progress=False)
    raw = config_module.load("quickstart").to_dict()
    raw["model"].update(use_2d=False, use_cam=False, **json.loads(args.model))
    raw["stage2"].update(epochs=args.epochs, **json.loads(args.stage))
    raw["data"]["setting"] = args.setting
    raw["seed"] = args.seed
    run_config = config_module.from_dict(raw, source=f"sweep run {args.name}")
    out = os.path.join(args.work, args.name)
    began = time.time()
    result = train_stage(run_config, 2, out, data_root=data, progress=False, overwrite=True, keep_model=True,
                         log=lambda message: None)
    seconds = time.time() - began
    with open(os.path.join(out, "stage2", "epochs.csv"), newline="") as handle:
        epochs = [{k: row[k] for k in ("epoch", "train_loss", "val_auc", "val_aiou")} for row in csv.DictReader(handle)]
    test = open_dataset(data, "test", args.setting, training=False)
    probe = question_sensitivity(model_predictor(result.model), test)
    overall = evaluate_model(result.model, test, progress=False)["overall"]
    record = {"name": args.name, "objects": args.objects, "data_seed": args.data_seed, "seed": args.seed,
              "epochs": args.epochs, "model": json.loads(args.model), "stage": json.loads(args.stage),
              "setting": args.setting, "threads": args.threads, "train_seconds": round(seconds, 1),
              "test": {k: overall[k] for k in ("auc", "aiou", "sim", "mae")},
              "question": {k: probe[k] for k in ("median_correlation", "own_auc", "other_auc", "own_minus_other")},
              "epochs_csv": epochs, "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}
    os.makedirs(os.path.dirname(os.path.abspath(args.log)), exist_ok=True)
    with open(args.log, "a", encoding="utf-8") as handle:  # one line per run, appended whole
        handle.write(json.dumps(record) + "\n")
    print(f"{args.name}: test AUC {100 * overall['auc']:.1f} aIoU {100 * overall['aiou']:.1f}; question corr "
          f"{probe['median_correlation']:.3f}, own {100 * probe['own_auc']:.1f} vs other {100 * probe['other_auc']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
