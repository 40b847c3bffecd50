"""geal-synth, the built-in procedural affordance dataset (default data of every geal command).

``generate(out_dir, num_objects, seed=0, fmt="laso") -> Path`` writes it in LASO or PIAD format.
"""
from geal.data.synth.generate import (SYNTH_CLASSES, generate, make_object, object_split,
                                      synth_pairs)
from geal.data.synth.labels import AFFORDANCE_PARTS, trained_part_analogues

__all__ = ["generate", "make_object", "object_split", "synth_pairs", "SYNTH_CLASSES", "AFFORDANCE_PARTS",
           "trained_part_analogues"]
