"""The seen and unseen splits of LASO and PIAD, as filters over (split, object class, affordance).

- seen: every sample of the split.
- LASO-Unseen (GEAL's definition, SPEC §5): the pairs of :data:`LASO_UNSEEN_PAIRS` are removed from
  training; geal removes them from validation too, so model selection never sees them. The unseen
  test set is the test samples of exactly those held-out pairs (the other test pairs were seen in
  training and would measure nothing new).
- PIAD-Unseen: the classes of :data:`PIAD_UNSEEN_CLASSES` never appear in training or validation; the
  test set holds only them. The real release already ships its Unseen/ folder this way; applying the
  filter again keeps a mislaid file from leaking an unseen class into training.
"""
from geal.data.constants import (LASO_UNSEEN_PAIRS, PIAD_UNSEEN_CLASSES, check_setting, check_split)


def laso_keeps(object_class: str, affordance: str, split: str, setting: str) -> bool:
    """Whether a LASO sample of this (canonical) pair belongs to ``split`` under ``setting``."""
    check_split(split)
    if check_setting(setting) == "seen":
        return True
    held_out = (object_class, affordance) in LASO_UNSEEN_PAIRS
    return held_out if split == "test" else not held_out


def piad_keeps(object_class: str, split: str, setting: str) -> bool:
    """Whether a PIAD object of this (canonical) class belongs to ``split`` under ``setting``."""
    check_split(split)
    if check_setting(setting) == "seen":
        return True
    unseen_class = object_class in PIAD_UNSEEN_CLASSES
    return unseen_class if split == "test" else not unseen_class
