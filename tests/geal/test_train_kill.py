"""geal.train under kill -9: a child process trains and is killed with SIGKILL at a chosen instant
(a random step of an epoch, or between two of the files an epoch writes); the resumed run must end
with exactly the checkpoints of an uninterrupted run (every tensor compared with torch.equal), keep
best.pt, and clean the temporaries a killed write leaves.

The data is three geal-synth mugs (12 samples) at 256 points, batch 4 (3 steps per epoch), so the
frozen text encoder meets the questions in batches of 4 and a resumed process meets them in another
order than the uninterrupted one did. The model is the 3D branch of training_fixtures' tiny model.
The random kill step is printed on failure; GEAL_TEST_SEED or GEAL_TEST_NTH (1, 2, 4, 5) replay one.
"""
import json
import os
import random
import signal
import subprocess
import sys

import pytest
import torch

from geal.checkpoint import load_checkpoint
from geal.data.questions import QUESTION_CSV, read_question_csv, write_question_csv
from geal.train import read_csv, train_stage
from training_fixtures import single_thread, tiny_run_config, write_tiny_laso

HERE = os.path.dirname(os.path.abspath(__file__))
STEPS_PER_EPOCH = 3  # 12 samples, batch 4

CHILD = r"""
import json, os, signal, sys
import torch
torch.set_num_threads(1)
sys.path.insert(0, {here!r})
from test_train_kill import run_config
from geal.train import train_stage

spec = json.loads(sys.argv[1])
seen = {{}}

def after_write(path):
    name = os.path.basename(path)
    seen[name] = seen.get(name, 0) + 1
    if name == spec["kill_after"] and seen[name] == spec["nth"]:
        os.kill(os.getpid(), signal.SIGKILL)  # a real kill -9, at this instant

train_stage(run_config(), 2, spec["out"], data_root=spec["data"], progress=False, log=lambda m: None,
            after_write=after_write)
print("not killed")
"""


def run_config():
    config = tiny_run_config(epochs=2, batch_size=4, checkpoint_every_steps=1, max_val_samples=4)
    config.model = dict(config.model, use_2d=False, use_cam=False)
    return config


def quiet(message):
    pass


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    yield from single_thread()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # Three mugs (4 affordances each) for training, and a question table whose training questions
    # alternate between two wordings per pair: questions come back within and across epochs, so an
    # uninterrupted run meets some alone (the one new string of a batch) that a resumed process
    # meets next to others, and a batched transformer call rounds a string's features differently
    # from a call on that string alone.
    root = write_tiny_laso(tmp_path_factory.mktemp("laso"), train_objects=(0, 19, 38), val_objects=(57,))
    table = {}
    for pair, questions in read_question_csv(root / QUESTION_CSV).items():
        table[pair] = [questions[0]] + [questions[1 + k % 2] for k in range(len(questions) - 1)]
    write_question_csv(root / QUESTION_CSV, table)
    return root


@pytest.fixture(scope="module")
def straight(data, tmp_path_factory):
    """The uninterrupted run: its stage folder."""
    out = tmp_path_factory.mktemp("straight")
    result = train_stage(run_config(), 2, str(out), data_root=str(data), progress=False, log=quiet)
    assert result.best_path is not None and result.epochs_done == 2
    return out / "stage2"


def kill_child(data, out, kill_after: str, nth: int) -> None:
    """Train in a child process that SIGKILLs itself right after the nth write of ``kill_after``."""
    spec = json.dumps({"data": str(data), "out": str(out), "kill_after": kill_after, "nth": nth})
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run([sys.executable, "-c", CHILD.format(here=HERE), spec], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == -signal.SIGKILL, (done.returncode, done.stdout[-2000:], done.stderr[-4000:])


def assert_same_tensors(a, b, where):
    """Every tensor of two nested checkpoint values equal (torch.equal), every other leaf ==."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (where, sorted(set(a) ^ set(b))[:5])
        for key in a:
            assert_same_tensors(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_tensors(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def assert_same_checkpoint(a_path, b_path):
    a, b = load_checkpoint(a_path), load_checkpoint(b_path)
    # the RNG state and the per-epoch wall times differ between runs by nature; everything else,
    # model, optimizer, scheduler, position, best record and the loss history, is identical
    for key in ("model", "external", "optimizer", "scheduler", "stage", "epoch", "step", "best_metric",
                "best_epoch", "config", "model_hash"):
        assert_same_tensors(a[key], b[key], f"{os.path.basename(a_path)}:{key}")
    strip = [{k: v for k, v in row.items() if k != "seconds"} for row in a["extra"]["history"]["epochs"]]
    assert strip == [{k: v for k, v in row.items() if k != "seconds"} for row in b["extra"]["history"]["epochs"]]
    assert a["extra"]["history"]["steps"] == b["extra"]["history"]["steps"]


def test_resume_after_kill_9_at_a_random_step_is_exact(data, straight, tmp_path):
    seed = int(os.environ.get("GEAL_TEST_SEED", random.SystemRandom().randrange(1 << 30)))
    # last.pt is written after every step but an epoch's last; a mid-epoch step of either epoch
    mid_epoch = [n for n in range(1, 2 * STEPS_PER_EPOCH + 1) if n % STEPS_PER_EPOCH != 0]
    nth = int(os.environ.get("GEAL_TEST_NTH", 0)) or random.Random(seed).choice(mid_epoch)
    assert nth in mid_epoch
    out = tmp_path / "killed"
    kill_child(data, out, "last.pt", nth)
    state = load_checkpoint(out / "stage2" / "last.pt")
    assert state["step"] > 0, "the kill landed inside an epoch"
    train_stage(run_config(), 2, str(out), data_root=str(data), resume=True, progress=False, log=quiet)
    message = f"(GEAL_TEST_SEED={seed}: killed after write {nth} of last.pt)"
    for name in ("last.pt", "best.pt"):
        try:
            assert_same_checkpoint(straight / name, out / "stage2" / name)
        except AssertionError as error:
            raise AssertionError(f"{error} {message}") from None
    assert read_csv(straight / "steps.csv") == read_csv(out / "stage2" / "steps.csv"), message


@pytest.mark.parametrize("kill_after", ["best.pt", "last.pt", "epochs.csv"])
def test_a_kill_between_the_writes_of_an_epoch_never_loses_best_pt(data, straight, tmp_path, kill_after):
    # epoch 1 is always the best so far (nothing before it), so its end writes best.pt, last.pt,
    # epochs.csv and steps.csv; the child dies right after one of them
    out = tmp_path / "killed"
    nth = 1 if kill_after == "best.pt" else STEPS_PER_EPOCH  # last.pt and the CSVs also follow steps 1, 2
    kill_child(data, out, kill_after, nth)
    folder = out / "stage2"
    last = load_checkpoint(folder / "last.pt")
    if last["best_epoch"] is not None:  # whatever last.pt calls the best is on disk
        assert load_checkpoint(folder / "best.pt")["epoch"] == last["best_epoch"]
    # a killed atomic write leaves a temporary of its own naming; the next start removes those only
    stale = [".best.pt.k1ll3d.tmp", ".last.pt.x7q2.tmp", ".epochs.csv.a1b2.tmp"]
    foreign = ["notes.tmp", ".mine.tmp", ".best.pt.tmp"]
    for name in stale + foreign:
        (folder / name).write_bytes(b"x" * 1000)
    result = train_stage(run_config(), 2, str(out), data_root=str(data), resume=True, progress=False, log=quiet)
    assert result.best_path is not None and result.best_epoch == load_checkpoint(straight / "best.pt")["epoch"]
    for name in ("best.pt", "last.pt"):
        assert_same_checkpoint(straight / name, folder / name)
    assert read_csv(straight / "steps.csv") == read_csv(folder / "steps.csv")
    assert [r["val_aiou"] for r in read_csv(straight / "epochs.csv")] == \
        [r["val_aiou"] for r in read_csv(folder / "epochs.csv")]
    names = set(os.listdir(folder))
    assert not names & set(stale), sorted(names & set(stale))
    assert set(foreign) <= names  # not ours: left alone


def test_best_pt_is_small_and_refers_to_the_frozen_weights_by_hash(straight):
    best, last = load_checkpoint(straight / "best.pt"), load_checkpoint(straight / "last.pt")
    assert best["optimizer"] is None and best["scheduler"] is None and last["optimizer"] is not None
    for state in (best, last):
        assert "text_encoder.transformer." in state["external"]
        assert not any(k.startswith("text_encoder.transformer.") for k in state["model"])
    assert os.path.getsize(straight / "best.pt") < os.path.getsize(straight / "last.pt") / 2
