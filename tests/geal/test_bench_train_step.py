"""benchmarks/bench_train_step.py: the speed-ups paired in time (per round, per batch)."""
import pytest

from script_loader import load_script


def test_paired_speedups_pair_each_round_and_batch_and_bound_the_median():
    script = load_script("benchmarks/bench_train_step.py")
    new = [{"step_s": [1.0, 2.0, 1.0]}, {"step_s": [2.0, 4.0, 2.0]}, {"step_s": [1.0, 1.0, 1.0]}]
    old = [{"step_s": [4.0, 8.0, 4.0]}, {"step_s": [6.0, 12.0, 6.0]}, {"step_s": [5.0, 5.0, 5.0]}]
    result = script.paired_speedups(new, old)
    # a slow round (the second: both sides twice as slow) keeps its own ratio instead of mixing
    # with the others' medians
    assert result["per_round_speedups"] == pytest.approx([4.0, 3.0, 5.0])
    assert result["per_round_median"] == pytest.approx(4.0)
    lo, hi = result["per_round_ci"]
    assert 3.0 <= lo <= 4.0 <= hi <= 5.0
    # per batch: the same batch's step on both sides of a round (the five-cloud batch's cost cancels)
    assert result["per_batch_speedups"] == pytest.approx([4.0] * 3 + [3.0] * 3 + [5.0] * 3)
    assert result["per_batch_median"] == pytest.approx(4.0)
