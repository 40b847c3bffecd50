"""Two processes (gloo on localhost) train with DistributedDataParallel and end with identical weights."""
import os
import socket

import torch
import torch.multiprocessing as mp

from training_fixtures import tiny_run_config, write_tiny_laso


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def worker(rank: int, world_size: int, port: int, data: str, out: str, result_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from geal.train import train_stage

    # the 3D branch with GAFM noise and dropout active: each rank draws its own noise
    config = tiny_run_config(epochs=2, batch_size=2, max_steps_per_epoch=2)
    config.model = dict(config.model, use_2d=False, use_cam=False, dropout=0.1)
    result = train_stage(config, 2, out, data_root=data, progress=False, keep_model=True, log=lambda m: None)
    torch.save({k: v.detach().clone() for k, v in result.model.state_dict().items()},
               os.path.join(result_dir, f"rank{rank}.pt"))


def test_two_ranks_end_with_identical_weights(tmp_path):
    data = write_tiny_laso(tmp_path / "data", train_objects=(0, 1, 2, 3))
    out, results = tmp_path / "run", tmp_path / "weights"
    results.mkdir()
    mp.spawn(worker, args=(2, free_port(), str(data), str(out), str(results)), nprocs=2, join=True)
    rank0 = torch.load(results / "rank0.pt")
    rank1 = torch.load(results / "rank1.pt")
    assert rank0.keys() == rank1.keys()
    diverged = [k for k in rank0 if not torch.equal(rank0[k], rank1[k])]
    assert not diverged, f"the ranks' weights diverged: {diverged[:5]}"
    from geal.checkpoint import load_checkpoint
    from geal.models import GEAL
    from geal.train import derived_seed, seed_everything

    # the weights moved away from the initial ones (the trainer seeds the initialisation this way)
    config = tiny_run_config()
    config.model = dict(config.model, use_2d=False, use_cam=False, dropout=0.1)
    seed_everything(derived_seed(config.seed, 2, 0xC0FFEE))
    initial = GEAL(config.model_config()).state_dict()
    assert any(not torch.equal(initial[k], rank0[k]) for k in rank0)

    last = load_checkpoint(out / "stage2" / "last.pt")
    assert last["epoch"] == 2
    # rank 0 wrote what both hold: every stored tensor, and the frozen wheel weights by hash
    assert all(torch.equal(last["model"][k], rank0[k]) for k in last["model"])
    from geal.checkpoint import state_digest

    for prefix, record in last["external"].items():
        assert record["sha256"] == state_digest({k[len(prefix):]: v for k, v in rank0.items() if k.startswith(prefix)})
    assert set(rank0) == set(last["model"]) | {k for k in rank0 if k.startswith(tuple(last["external"]))}
    steps = [row for row in last["extra"]["history"]["steps"]]
    assert len(steps) == 4  # 2 epochs x 2 steps, each step a global batch of 2 ranks x 2 samples
