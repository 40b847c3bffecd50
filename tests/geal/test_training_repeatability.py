"""benchmarks/training_repeatability.py: trace a few training steps; find where two traces drift."""
import pytest

from script_loader import load_script
from training_fixtures import single_thread, tiny_run_config, write_tiny_laso

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def one_thread():
    yield from single_thread()


def test_two_traces_of_the_same_run_agree_and_a_changed_gradient_is_named(tmp_path):
    script = load_script("benchmarks/training_repeatability.py")
    data = write_tiny_laso(tmp_path / "laso", train_objects=(0, 1))  # a mug (4 questions) and a bottle
    config = tiny_run_config(epochs=1, batch_size=4, group_by_object=True)
    config.model = dict(config.model, use_2d=False, use_cam=False)  # 3D only: stage 2 alone, no stage-1 checkpoint
    traces = [script.trace_steps(config, 2, str(tmp_path / f"run{i}"), str(data), steps=2) for i in range(2)]
    steps = {line.split(" ")[1] for line in traces[0] if line.startswith("G")}
    assert steps == {"1", "2"}
    assert any(line.startswith("F 2 pointnet") for line in traces[0])  # module outputs of the second step
    assert traces[0] == traces[1]
    assert script.first_difference(*traces) == {"steps": 2, "step": None, "forward": [], "gradients": []}

    changed = list(traces[1])
    at = next(i for i, line in enumerate(changed) if line.startswith("G 2 "))
    kind, step, name, digest = changed[at].split(" ")
    changed[at] = " ".join((kind, step, name, "0" * len(digest)))
    found = script.first_difference(traces[0], changed)
    assert found["step"] == 2 and found["gradients"] == [name] and found["forward"] == []
