"""Negative questions: ask a training object about an affordance its class does not have.

A LASO-style training split only ever asks an object about the affordances it has, so a model can
answer every question on an earphone with the ear cups and still fit its training data: the shape
alone predicts the map. Adding samples "Where would you sit on this earphone?" with an all-zero mask
makes the question matter on every object (the same cloud now has question-dependent targets even
where the class has a single trained affordance). Issue 10 asks why the model answers held-out pairs
of known classes with the parts of the class's trained affordances; this is one candidate fix.

Which affordances count as absent: every LASO affordance except those of the class's training pairs
and those of the benchmark's held-out pairs (:data:`LASO_UNSEEN_PAIRS`, which the class does afford).
No test annotation is read.
"""
import numpy as np

from geal.data.constants import LASO_AFFORDANCES, LASO_UNSEEN_PAIRS


def absent_affordances(trained_pairs, object_class: str) -> list:
    """LASO affordances that ``object_class`` affords neither in training nor in a held-out pair."""
    present = {a for c, a in trained_pairs if c == object_class}
    present |= {a for c, a in LASO_UNSEEN_PAIRS if c == object_class}
    return [a for a in LASO_AFFORDANCES if a not in present]


def add_negative_questions(dataset, per_object: int, seed: int) -> int:
    """Append ``per_object`` negative samples per training object to ``dataset.entries`` in place.

    Each negative is (shape_id, object_class, absent affordance, zeros [N]); its question is drawn
    like any training sample's (one of Question1..14 of that pair, per epoch). The affordances are
    drawn without replacement per object, seeded by ``seed``, so a run is reproducible.

    Args:
        dataset: a training :class:`~geal.data.datasets.AffordanceDataset`.
        per_object: negatives per object (0 adds none); capped at the class's absent affordances.
        seed: seed of the draws.

    Returns:
        The number of samples added.
    """
    if int(per_object) != per_object or per_object < 0:
        raise ValueError(f"per_object must be a non-negative integer, got {per_object!r}")
    if per_object == 0:
        return 0
    trained_pairs = {(entry[1], entry[2]) for entry in dataset.entries}
    first = {}
    for entry in dataset.entries:
        first.setdefault(entry[0], entry)
    rng = np.random.default_rng([int(seed), 0x4E6])
    added = []
    for shape_id in sorted(first):
        _, object_class, _, mask = first[shape_id]
        pool = absent_affordances(trained_pairs, object_class)
        if not pool:
            continue
        picks = rng.choice(len(pool), size=min(int(per_object), len(pool)), replace=False)
        zeros = np.zeros_like(mask)
        added.extend((shape_id, object_class, pool[int(i)], zeros) for i in picks)
    dataset.entries = list(dataset.entries) + added
    return len(added)
