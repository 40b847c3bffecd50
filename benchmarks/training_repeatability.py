"""Does a training run repeat itself bit for bit, and if not, where does it first drift?

Two runs of the same code, data, seed and thread count must train the same weights: otherwise a
figure moves between identical runs and a comparison of two runs measures noise. This tool traces
a few optimisation steps of a stage and diffs two traces:

    # the same trace twice, in separate processes (another job busy on a core makes a race show)
    python benchmarks/training_repeatability.py trace --data RUN/geal-synth --init RUN/stage1/best.pt \
        --steps 8 --out /tmp/rep_a --trace /tmp/rep_a.txt
    python benchmarks/training_repeatability.py trace ... --out /tmp/rep_b --trace /tmp/rep_b.txt
    python benchmarks/training_repeatability.py diff /tmp/rep_a.txt /tmp/rep_b.txt

A trace holds, in order, a hash of every module output computed with autograd on (the frozen 2D
backbone runs under no_grad and from the feature cache, so it is left out), then a hash of every
parameter gradient at each optimiser step. ``diff`` names the first step whose forward or whose
gradients differ and the parameters whose gradients differ there: a forward that agrees with
gradients that do not points at a backward kernel (found this way: the gather of a cloud's features
back to its samples, geal/models/distinct_clouds.py).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def tensor_hash(value) -> str:
    """A short hash of a tensor's bytes (or of each tensor in a list / tuple / dict)."""
    import torch

    if torch.is_tensor(value):
        t = value.detach().contiguous().reshape(-1)
        return hashlib.blake2b(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"", digest_size=8).hexdigest()
    if isinstance(value, (list, tuple)):
        return ",".join(tensor_hash(v) for v in value)
    if isinstance(value, dict):
        return ",".join(f"{k}:{tensor_hash(v)}" for k, v in value.items())
    return "-"


def trace_steps(run_config, stage: int, out: str, data: str, init=None, cache=None, steps: int = 8) -> list[str]:
    """Train ``steps`` optimisation steps of ``stage`` into ``out`` (emptied first) and trace them.

    Returns:
        the trace lines: "F <step> <module> <hash>" per module output computed with autograd on,
        then "G <step> <parameter> <hash>" per parameter gradient, at each step.
    """
    import copy
    import shutil

    import torch
    from torch.optim.optimizer import register_optimizer_step_pre_hook

    import geal.train as training
    from geal.models import GEAL

    lines: list[str] = []
    names: dict[int, str] = {}
    done = [0]

    def on_forward(module, inputs, output):
        name = names.get(id(module))
        if name is not None and torch.is_grad_enabled():
            lines.append(f"F {done[0] + 1} {name} {tensor_hash(output)}")

    def on_step(optimizer, *_):
        done[0] += 1
        for group in optimizer.param_groups:
            for parameter in group["params"]:
                if parameter.grad is not None:
                    lines.append(f"G {done[0]} {names.get(id(parameter), '?')} {tensor_hash(parameter.grad)}")

    set_stage = GEAL.set_stage

    def naming_set_stage(self, which):  # train_stage builds the model, then calls set_stage once
        trainable = set_stage(self, which)
        names.update({id(m): n or "<model>" for n, m in self.named_modules()})
        names.update({id(p): n for n, p in self.named_parameters()})
        return trainable

    run_config = copy.deepcopy(run_config)
    stage_cfg = run_config.stage(stage)
    stage_cfg.epochs = 1
    stage_cfg.max_steps_per_epoch = steps
    run_config.data.max_val_samples = min(run_config.data.max_val_samples or 8, 8)
    if os.path.isdir(out):
        shutil.rmtree(out)
    GEAL.set_stage = naming_set_stage
    hooks = [torch.nn.modules.module.register_module_forward_hook(on_forward),
             register_optimizer_step_pre_hook(on_step)]
    try:
        training.train_stage(run_config, stage, out, data_root=data, init=init, progress=False, cache_dir=cache,
                             log=lambda message: None)
    finally:
        GEAL.set_stage = set_stage
        for hook in hooks:
            hook.remove()
    return lines


def trace(args) -> None:
    import torch

    from geal import config as config_module
    from geal.atomic import atomic_write_text

    torch.set_num_threads(args.threads)
    path = args.config if os.path.isfile(args.config) else config_module.shipped_config_path(args.config)
    lines = trace_steps(config_module.load(path), args.stage, args.out, args.data, args.init, args.cache, args.steps)
    atomic_write_text(args.trace, "\n".join(lines) + "\n")
    steps = len({line.split(" ")[1] for line in lines if line.startswith("G")})
    print(f"{steps} steps traced ({len(lines)} lines, {args.threads} threads) -> {args.trace}")


def first_difference(a: list[str], b: list[str]) -> dict:
    """The first step at which two traces differ, and what differs there.

    Returns:
        dict with "steps" (steps in both traces), "step" (first differing step, None when the traces
        agree), "forward" (module outputs that differ at that step) and "gradients" (parameters).
    """
    def by_step(lines):
        out: dict[int, dict] = {}
        for line in lines:
            kind, step, name, digest = line.split(" ")
            entry = out.setdefault(int(step), {"F": [], "G": []})
            entry[kind].append((name, digest))
        return out

    sa, sb = by_step(a), by_step(b)
    common = sorted(set(sa) & set(sb))
    for step in common:
        forward = [na for (na, da), (nb, db) in zip(sa[step]["F"], sb[step]["F"]) if da != db or na != nb]
        if len(sa[step]["F"]) != len(sb[step]["F"]):
            forward.append("(a different number of module calls)")
        gb = dict(sb[step]["G"])
        gradients = [name for name, digest in sa[step]["G"] if gb.get(name) != digest]
        if forward or gradients:
            return {"steps": len(common), "step": step, "forward": forward, "gradients": gradients}
    return {"steps": len(common), "step": None, "forward": [], "gradients": []}


def diff(args) -> int:
    with open(args.a) as fa, open(args.b) as fb:
        result = first_difference(fa.read().split("\n")[:-1], fb.read().split("\n")[:-1])
    if result["step"] is None:
        print(f"identical: {result['steps']} steps, every traced module output and gradient the same bits")
        return 0
    print(f"first difference at step {result['step']} of {result['steps']}:")
    print(f"  module outputs that differ: {len(result['forward'])} {result['forward'][:5]}")
    print(f"  parameter gradients that differ: {len(result['gradients'])} {result['gradients'][:8]}")
    return 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("trace", help="train a few steps and write the trace")
    t.add_argument("--config", default="quickstart", help="shipped config name or a YAML path")
    t.add_argument("--data", required=True, help="dataset folder (e.g. RUN/geal-synth)")
    t.add_argument("--init", default=None, help="stage-2 start: a stage-1 checkpoint")
    t.add_argument("--stage", type=int, default=2, choices=(1, 2))
    t.add_argument("--steps", type=int, default=8)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--cache", default=None, help="feature-cache folder (default: inside --out)")
    t.add_argument("--out", required=True, help="run folder (emptied first)")
    t.add_argument("--trace", required=True, help="where the trace is written")
    d = sub.add_parser("diff", help="the first step where two traces differ")
    d.add_argument("a")
    d.add_argument("b")
    args = parser.parse_args(argv)
    if args.command == "trace":
        trace(args)
        return 0
    return diff(args)


if __name__ == "__main__":
    sys.exit(main())
