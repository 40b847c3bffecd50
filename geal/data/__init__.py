"""geal's data layer: PIAD and LASO readers/writers, datasets, splits, questions, geal-synth.

Knows nothing of models. Public API::

    PIAD_AFFORDANCES, LASO_AFFORDANCES, OBJECT_CLASSES, canonical_class, canonical_affordance
    read_piad_file, write_piad_file, write_piad_split, list_piad_files        (geal.data.piad)
    read_laso_split, write_laso_split                                        (geal.data.laso)
    read_question_csv, write_question_csv, template_questions, QuestionBank  (geal.data.questions)
    open_dataset, collate_samples, AffordanceDataset, detect_format          (geal.data.datasets)
    geal.data.synth.generate(out_dir, num_objects, seed=0, fmt="laso")
"""
from geal.data.constants import (CLASS_PHRASES, LASO_AFFORDANCES, LASO_UNSEEN_PAIRS, OBJECT_CLASSES,
                                 PIAD_AFFORDANCES, PIAD_CLASS_NAMES, PIAD_UNSEEN_CLASSES,
                                 POINTS_PER_OBJECT, SETTINGS, SPLITS, canonical_affordance,
                                 canonical_class)
from geal.data.fileio import normalize_to_unit_sphere
from geal.data.laso import read_laso_split, write_laso_split
from geal.data.piad import (list_piad_files, piad_file_path, read_piad_file, write_piad_file,
                            write_piad_split)
from geal.data.questions import (QUESTION_CSV, QuestionBank, read_question_csv, template_questions,
                                 write_question_csv)

# The torch datasets load lazily (PEP 562): readers, writers and geal-synth need only numpy, and
# importing torch costs seconds that `geal data synth` would otherwise spend before any work.
_LAZY = {"AffordanceDataset", "collate_samples", "detect_format", "open_dataset"}


def __getattr__(name):
    if name in _LAZY:
        from geal.data import datasets

        return getattr(datasets, name)
    raise AttributeError(f"module 'geal.data' has no attribute {name!r}")


__all__ = [
    "PIAD_AFFORDANCES", "LASO_AFFORDANCES", "OBJECT_CLASSES", "PIAD_CLASS_NAMES", "CLASS_PHRASES",
    "PIAD_UNSEEN_CLASSES", "LASO_UNSEEN_PAIRS", "POINTS_PER_OBJECT", "SPLITS", "SETTINGS",
    "canonical_class", "canonical_affordance", "AffordanceDataset", "collate_samples",
    "detect_format", "open_dataset", "normalize_to_unit_sphere", "read_laso_split",
    "write_laso_split", "list_piad_files", "piad_file_path", "read_piad_file", "write_piad_file",
    "write_piad_split", "QUESTION_CSV", "QuestionBank", "read_question_csv", "template_questions",
    "write_question_csv",
]
