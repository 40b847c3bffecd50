"""Does a checkpoint light the right part? One class and affordance (default: a mug's handle for
"grasp", issue 10's "done when"), scored object by object on a split, next to the height rule.

    python benchmarks/part_probe.py --data DIR --checkpoint RUN/stage2/best.pt \
        [--object-class mug] [--affordance grasp] [--setting seen] [--split test] [--name mug_grasp]

Per test object of the class, every one of its own questions (Question0) is asked, and the map of
the probed affordance's question is scored against that affordance's mask:

- AUC, and the height rule's AUC on the same mask (question-blind: a point's normalised height);
- precision at k: of the k highest-scored points, k = the mask's size (G >= 0.5), the share inside
  the mask. 1 means the part is the top of the map; the mask's share of the cloud is chance;
- the AUC of the object's *other* questions' maps against the same mask (a question-blind model
  scores the same with every question).

Writes <out>/part_probe_<name>.{json,md,png} (default out: benchmarks/results). The PNG shows, per
object, the prediction and the ground truth from the front and from the right side (objects are
turned about the vertical axis, so the part faces a different way in each).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def precision_at_mask_size(scores: np.ndarray, mask: np.ndarray) -> float | None:
    """Share of the k top-scored points inside the mask, k = |mask >= 0.5| (None if the mask is empty)."""
    inside = mask >= 0.5
    k = int(inside.sum())
    if k == 0:
        return None
    top = np.argsort(-scores, kind="stable")[:k]
    return float(inside[top].mean())


def probe(model_predict, dataset, object_class: str, affordance: str) -> dict:
    """Scores of ``model_predict`` on every object of ``dataset`` of ``object_class`` that carries
    ``affordance``; see the module doc. ``model_predict(points [B, N, 3], questions, classes) -> [B, N]``."""
    import torch

    from geal.baselines import normalized_height
    from geal.metrics import sample_metrics

    by_shape = {}
    for index, (shape_id, cls, aff, _mask) in enumerate(dataset.entries):
        if cls == object_class:
            by_shape.setdefault(shape_id, []).append(index)
    rows = []
    for shape_id in sorted(by_shape):
        samples = [dataset[i] for i in by_shape[shape_id]]
        target = next((s for s in samples if s["affordance"] == affordance), None)
        if target is None:
            continue
        points = torch.stack([s["points"] for s in samples])
        with torch.inference_mode():
            scores = model_predict(points, [s["question"] for s in samples], [s["object_class"] for s in samples])
        scores = scores.detach().double().cpu().numpy()
        mask = target["mask"].numpy().astype(np.float64)
        own = scores[[s["affordance"] for s in samples].index(affordance)]
        others = [sample_metrics(scores[j], mask)["auc"] for j, s in enumerate(samples) if s["affordance"] != affordance]
        others = [a for a in others if a is not None]
        height = normalized_height(target["points"][None])[0].double().numpy()
        rows.append({
            "shape_id": shape_id,
            "mask_share": float((mask >= 0.5).mean()),
            "auc": sample_metrics(own, mask)["auc"],
            "height_auc": sample_metrics(height, mask)["auc"],
            "other_questions_auc": float(np.mean(others)) if others else None,
            "precision_at_k": precision_at_mask_size(own, mask),
            "height_precision_at_k": precision_at_mask_size(height, mask),
            "points": target["points"].numpy(), "scores": own, "mask": mask,
        })
    if not rows:
        raise ValueError(f"no {object_class!r} object with {affordance!r} in the dataset")
    return {"objects": rows}


def summary(rows: list) -> dict:
    def mean(key):
        vals = [r[key] for r in rows if r[key] is not None]
        return float(np.mean(vals)) if vals else None

    return {key: mean(key) for key in ("auc", "height_auc", "other_questions_auc", "precision_at_k",
                                        "height_precision_at_k", "mask_share")}


def draw(rows: list, path: str, title: str, max_objects: int = 6) -> None:
    """Per object: prediction and ground truth from the front and from the +x side (views 4 and 6
    of geal.render.VIEWS: azimuth 0 and 90 degrees)."""
    from geal.pictures import score_colors, shaded_views, view_grid

    images, names = [], []
    for r in rows[:max_objects]:
        for label, values in (("prediction", r["scores"]), ("truth", r["mask"])):
            views = shaded_views(r["points"], score_colors(np.clip(values, 0, 1)), image_size=160, views=[4, 6])
            images.extend(views)
            auc = "" if label == "truth" or r["auc"] is None else f", AUC {100 * r['auc']:.0f}"
            short = r["shape_id"].removeprefix("synth_")
            names.extend([f"{short}: {label}{auc}", f"{label}, right side"])
    view_grid(np.stack(images), names, path, title=title, columns=4, colorbar="score")


def markdown(doc: dict) -> str:
    s = doc["summary"]

    def pct(x):
        return "—" if x is None else f"{100 * x:.1f}"

    lines = [f"# Part probe: {doc['object_class']} / {doc['affordance']}", "",
             f"Checkpoint `{doc['checkpoint']}`, data `{doc['data']}` ({doc['split']} split, {doc['setting']} "
             f"setting). Written by `benchmarks/part_probe.py`. *P@k*: share of the k top-scored points inside "
             "the mask, k = the mask's size (chance = the mask's share of the cloud). *other q.*: AUC of the "
             "object's other questions' maps against the same mask.", "",
             "| object | mask share % | AUC % | height AUC % | other q. AUC % | P@k % | height P@k % |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in doc["objects"]:
        lines.append(f"| {r['shape_id']} | {pct(r['mask_share'])} | {pct(r['auc'])} | {pct(r['height_auc'])} | "
                     f"{pct(r['other_questions_auc'])} | {pct(r['precision_at_k'])} | {pct(r['height_precision_at_k'])} |")
    lines.append(f"| **mean** | {pct(s['mask_share'])} | {pct(s['auc'])} | {pct(s['height_auc'])} | "
                 f"{pct(s['other_questions_auc'])} | {pct(s['precision_at_k'])} | {pct(s['height_precision_at_k'])} |")
    lines += ["", f"![maps](part_probe_{doc['name']}.png)", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    sys.path.insert(0, os.path.dirname(HERE))
    from geal.atomic import atomic_write_text
    from geal.checkpoint import load_for_inference
    from geal.data import open_dataset
    from geal.evaluate import predict_batch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset folder (geal-synth or LASO)")
    ap.add_argument("--checkpoint", required=True, help="a stage-2 checkpoint")
    ap.add_argument("--object-class", default="mug")
    ap.add_argument("--affordance", default="grasp")
    ap.add_argument("--setting", default="seen", choices=["seen", "unseen"])
    ap.add_argument("--split", default="test", choices=["train", "val", "test"])
    ap.add_argument("--name", default=None, help="file stem suffix (default: CLASS_AFFORDANCE)")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    name = args.name or f"{args.object_class}_{args.affordance}"

    model, _ = load_for_inference(args.checkpoint)
    model.eval()
    dataset = open_dataset(args.data, args.split, args.setting, training=False)
    result = probe(lambda p, q, c: predict_batch(model, p, q, c, "3d"), dataset, args.object_class, args.affordance)
    rows = result["objects"]
    doc = {"name": name, "object_class": args.object_class, "affordance": args.affordance,
           "checkpoint": os.path.abspath(args.checkpoint), "data": os.path.abspath(args.data), "split": args.split,
           "setting": args.setting, "summary": summary(rows),
           "objects": [{k: v for k, v in r.items() if k not in ("points", "scores", "mask")} for r in rows]}
    os.makedirs(args.out, exist_ok=True)
    draw(rows, os.path.join(args.out, f"part_probe_{name}.png"),
         f"{args.object_class} / {args.affordance}: prediction and truth")
    atomic_write_text(os.path.join(args.out, f"part_probe_{name}.json"), json.dumps(doc, indent=1))
    md = markdown(doc)
    atomic_write_text(os.path.join(args.out, f"part_probe_{name}.md"), md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
