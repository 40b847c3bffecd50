"""Tiny data and configurations for the training tests (test_train*.py, test_checkpoint.py,
test_ddp.py): a LASO-format folder of a few geal-synth objects at 256 points each, and a run
configuration whose model is small enough that a step takes well under a second on one core."""
import numpy as np

from geal.config import from_dict
from geal.data import write_laso_split
from geal.data.questions import QUESTION_CSV, template_questions, write_question_csv
from geal.data.synth.generate import make_object

POINTS = 256

TINY_MODEL = dict(
    num_points=POINTS, sa1_npoint=32, sa2_npoint=16, sa3_npoint=8,
    sa1_nsample=[8, 8, 8], sa2_nsample=[8, 8], sa3_nsample=[4, 4],
    ffn_dim=64, decoder_ffn_dim=64, mixer_channel_hidden=64, mixer_token_hidden=16,
    cam_dims=[32, 8], cam_up_channels=[16, 8, 8], text_finetune=False,
)


def write_tiny_laso(root, train_objects=(0,), val_objects=(19,), test_objects=(38,), seed=0):
    """geal-synth objects (by index: 0 mug, 1 bottle, 2 bowl, 19 a second mug, 38 a third ...; a mug
    has 4 affordances, so 4 samples) written as a LASO folder with POINTS points per cloud.
    Returns the folder."""
    pairs = set()
    for split, indices in (("train", train_objects), ("val", val_objects), ("test", test_objects)):
        annotations, clouds = [], {}
        for index in indices:
            obj = make_object(index, seed, num_points=POINTS)
            clouds[obj["shape_id"]] = obj["points"].astype(np.float32)
            for affordance, mask in obj["masks"].items():
                annotations.append({"shape_id": obj["shape_id"], "object_class": obj["object_class"],
                                    "affordance": affordance, "mask": mask})
                pairs.add((obj["object_class"], affordance))
        write_laso_split(root, split, annotations, clouds)
    write_question_csv(root / QUESTION_CSV, {pair: template_questions(*pair) for pair in sorted(pairs)})
    return root


def tiny_run_config(epochs=2, batch_size=2, max_val_samples=2, **stage_overrides):
    """A RunConfig with the tiny model; both stages get ``epochs`` and ``stage_overrides``."""
    stage = dict(epochs=epochs, batch_size=batch_size, lr=1e-3, lr_step_size=1, lr_gamma=0.5, text_encoder_lr=0.0)
    stage.update(stage_overrides)
    return from_dict({"model": dict(TINY_MODEL), "stage1": dict(stage, consistency_weight=0.0),
                      "stage2": dict(stage), "data": {"feature_cache": True, "max_val_samples": max_val_samples},
                      "seed": 3})


def single_thread():
    """Generator for a module-scoped fixture: torch on one thread while the module's tests run.

    On a small shared CPU, torch's OpenMP threads competing with other processes slow these tiny
    models down by an order of magnitude; one thread is both faster and steadier."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
