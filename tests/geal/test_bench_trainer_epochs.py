"""benchmarks/bench_trainer_epochs.py: how the trainer's step and epoch timings are summarised."""
import pytest

from script_loader import load_script


def _run(step_walls, first_epoch_walls, validations, epoch_seconds, losses):
    steps = [{"epoch": 0, "wall": w, "cpu": 2 * w} for w in first_epoch_walls]
    steps += [{"epoch": 1, "wall": w, "cpu": 2 * w} for w in step_walls]
    return {"steps": steps, "validations": validations, "epoch_seconds": epoch_seconds, "first_losses": losses}


def test_summary_keeps_the_first_epoch_apart_and_takes_medians():
    script = load_script("benchmarks/bench_trainer_epochs.py")
    runs = [_run([0.4, 0.5, 0.6], [2.0, 2.0], [0.3, 0.2], [10.0, 7.0], [3.5, 3.4]),
            _run([0.5, 0.5, 0.7], [1.0, 1.0], [0.3, 0.4], [9.0, 8.0], [3.6, 3.3])]
    s = script.summarise(runs)
    assert s["warm_steps"] == 6
    assert s["step_wall_s"] == pytest.approx(0.5)  # the slow first-epoch steps do not count
    assert s["step_cpu_s"] == pytest.approx(1.0)
    assert s["first_epoch_step_wall_s"] == pytest.approx(1.5)
    assert s["validation_s"] == pytest.approx(0.3)
    assert s["epoch_s_after_first"] == pytest.approx(7.5)
    assert s["first_epoch_s"] == pytest.approx(9.5)
    assert s["first_losses"] == [3.5, 3.4]


def test_worker_refuses_a_geal_from_another_checkout(tmp_path):
    script = load_script("benchmarks/bench_trainer_epochs.py")
    with pytest.raises(SystemExit, match="not from the checkout"):
        script.worker(str(tmp_path), str(tmp_path), 2, 1, str(tmp_path / "out.json"))
