"""benchmarks/object_word_ablation.py: the copy of a geal-synth folder whose questions name a
generic noun instead of the object (issue 10: is the class word what keeps new affordances of known
classes from being found?)."""
import pytest

from script_loader import load_script

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_generic_copy_changes_the_questions_only(tmp_path):
    import numpy as np

    from geal.data import open_dataset
    from geal.data.questions import CLASS_PHRASES, TEMPLATES
    from geal.data.synth import generate

    script = load_script("benchmarks/object_word_ablation.py")
    data = generate(str(tmp_path / "synth"), num_objects=69, seed=0, fmt="laso", progress=False)
    copy = script.generic_copy(str(data), str(tmp_path / "generic"), noun="thing")
    for split in ("train", "test"):
        before = open_dataset(str(data), split, setting="unseen", training=False)
        after = open_dataset(copy, split, setting="unseen", training=False)
        assert len(before) == len(after) > 0
        for i in range(0, len(before), 7):
            a, b = before[i], after[i]
            assert np.array_equal(a["points"].numpy(), b["points"].numpy())
            assert np.array_equal(a["mask"].numpy(), b["mask"].numpy())
            assert (a["object_class"], a["affordance"]) == (b["object_class"], b["affordance"])
            # evaluation asks Question0: the same template, with the noun in place of the object
            template = TEMPLATES[a["affordance"]][0]
            assert a["question"] == template.format(obj=CLASS_PHRASES[a["object_class"]])
            assert b["question"] == template.format(obj="thing") != a["question"]
