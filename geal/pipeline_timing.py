"""Timing the GEAL pipeline: where the wall time of one stage-2 training step goes (2D backbone,
rasterizer, PointNet++, the rest of the forward pass, backward, optimizer), and PointNet++'s
sampling / grouping operators at the model's own sizes.

The step is the trainer's own (geal.train.StageRunner.losses_of, then backward and Adam), run on a
real batch. Parts are timed from the inside, without changing what runs:

- the 2D backbone and PointNet++ with forward pre/post hooks on their modules, the text encoder by
  wrapping its ``encode_hidden`` method on the instance (removed afterwards);
- the rasterizer by wrapping ``geal_splat.rasterization`` (the one entry point geal.render calls)
  with a timer that calls the real function;
- regions nest (the depth renders run inside ``backbone_features``), so every region reports its
  exclusive time: a child's time is taken out of its parent's.

The backward pass is timed as one block (autograd runs the rasterizer's and PointNet++'s backward
inside it).
"""
from __future__ import annotations

import contextlib
import statistics
import time
from collections import defaultdict

import torch

PARTS = ("2d_backbone", "rasterizer", "pointnet2", "text_encoder", "other_forward", "backward", "optimizer")
PART_LABELS = {
    "2d_backbone": "2D backbone (frozen, forward)",
    "rasterizer": "rasterizer (depth renders + CAM feature splatting, forward)",
    "pointnet2": "PointNet++ (forward)",
    "text_encoder": "text encoder (forward)",
    "other_forward": "fusion, decoder, CAM convs, loss (forward)",
    "backward": "backward (all parts)",
    "optimizer": "optimizer step",
}


class _RegionTimer:
    """Accumulates exclusive wall time per region; regions may nest."""

    def __init__(self):
        self.totals = defaultdict(float)
        self._stack = []  # [name, start, child_time]

    def enter(self, name: str) -> None:
        self._stack.append([name, time.perf_counter(), 0.0])

    def exit(self) -> None:
        name, start, children = self._stack.pop()
        elapsed = time.perf_counter() - start
        self.totals[name] += elapsed - children
        if self._stack:
            self._stack[-1][2] += elapsed

    @contextlib.contextmanager
    def region(self, name: str):
        self.enter(name)
        try:
            yield
        finally:
            self.exit()


def find_parts(model: torch.nn.Module) -> dict:
    """The modules timed by hooks: {"pointnet2": [...], "2d_backbone": [...], "text_encoder": [...]}.

    PointNet++ is found by class (geal.models.pointnet2.PointNet2MSG); the 2D backbone and the text
    encoder by the class names geal.models uses (the outermost match only, so nothing is counted twice).
    """
    from geal.models.pointnet2 import PointNet2MSG

    def matches(module, part):
        name = type(module).__name__.lower()
        if part == "pointnet2":
            return isinstance(module, PointNet2MSG)
        if part == "2d_backbone":
            return any(key in name for key in ("mobilenet", "dinov2", "imagebackbone", "backbone2d"))
        return name == "textencoder"

    found = {part: [] for part in ("pointnet2", "2d_backbone", "text_encoder")}
    for part in found:
        for module_name, module in model.named_modules():
            if matches(module, part) and not any(module_name.startswith(outer + ".") for outer, _ in found[part]):
                found[part].append((module_name, module))
    return {part: [module for _, module in modules] for part, modules in found.items()}


@contextlib.contextmanager
def instrument(model: torch.nn.Module, timer: _RegionTimer):
    """Hooks the model's parts and the rasterizer into ``timer`` for the duration of the block."""
    import geal_splat

    handles, patched = [], []
    for part, modules in find_parts(model).items():
        for module in modules:
            if hasattr(module, "encode_hidden"):
                # The text encoder is called through encode_hidden, not forward: time that method.
                method = module.encode_hidden

                def timed(*args, _method=method, _part=part, **kwargs):
                    with timer.region(_part):
                        return _method(*args, **kwargs)

                module.encode_hidden = timed
                patched.append(module)
                continue
            handles.append(module.register_forward_pre_hook(lambda m, a, part=part: timer.enter(part)))
            handles.append(module.register_forward_hook(lambda m, a, o: timer.exit()))
    real = geal_splat.rasterization

    def timed_rasterization(*args, **kwargs):
        with timer.region("rasterizer"):
            return real(*args, **kwargs)

    geal_splat.rasterization = timed_rasterization
    try:
        yield
    finally:
        geal_splat.rasterization = real
        for module in patched:
            del module.encode_hidden  # back to the class's method
        for handle in handles:
            handle.remove()


def time_stage2_steps(model, batch: dict, steps: int = 3, warmup: int = 1, stage_cfg=None,
                      progress: bool = True) -> dict:
    """Times ``steps`` stage-2 training steps (after ``warmup`` untimed ones) on ``batch``.

    The 2D backbone's features are computed in every step (the cold, uncached step; with the on-disk
    feature cache of `geal train`, later epochs skip the backbone and its depth renders).

    Args:
        model: geal.models.GEAL (its stage-2 trainable parts are trained; weights change).
        batch: collate_samples output: "points" [B, N, 3], "mask" [B, N], "question", "object_class".
        steps: timed steps.
        warmup: untimed steps first (allocations, thread pools).
        stage_cfg: geal.config.StageConfig of stage 2 (loss weights, Adam settings); default SPEC §4's.
        progress: show a tqdm bar.

    Returns:
        {"parts": {part: {"mean_s", "median_s", "share"}}, "step_mean_s", "step_median_s", "steps",
         "batch_size", "num_points", "threads", "labels"}
    """
    from tqdm import tqdm

    from geal.config import StageConfig
    from geal.train import StageRunner, build_optimizer

    stage_cfg = stage_cfg or StageConfig()
    trainable = model.set_stage(2)
    optimizer, _ = build_optimizer(model, trainable, stage_cfg)  # the trainer's own Adam
    runner = StageRunner(model, 2, stage_cfg, cache=None, target_cache=None, device=torch.device("cpu"))
    model.train()  # GEAL.train keeps the parts set_stage froze in eval mode
    per_step = []
    for index in tqdm(range(warmup + steps), desc="stage-2 steps", disable=not progress, leave=False):
        timer = _RegionTimer()
        start = time.perf_counter()
        with instrument(model, timer):
            with timer.region("other_forward"):
                loss = runner.losses_of(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        with timer.region("backward"):
            loss.backward()
        with timer.region("optimizer"):
            optimizer.step()
        total = time.perf_counter() - start
        if index >= warmup:
            per_step.append((total, dict(timer.totals)))
    totals = [t for t, _ in per_step]
    parts = {}
    for part in PARTS:
        values = [parts_of.get(part, 0.0) for _, parts_of in per_step]
        parts[part] = {"mean_s": statistics.fmean(values), "median_s": statistics.median(values),
                       "share": statistics.fmean(values) / statistics.fmean(totals)}
    return {"parts": parts, "step_mean_s": statistics.fmean(totals), "step_median_s": statistics.median(totals),
            "steps": steps, "batch_size": int(batch["points"].shape[0]), "num_points": int(batch["points"].shape[1]),
            "threads": torch.get_num_threads(), "labels": PART_LABELS}


def timing_markdown(result: dict, title: str = "Stage-2 step wall-time split") -> str:
    """A markdown table of ``time_stage2_steps``' result."""
    lines = [f"## {title}", "",
             f"batch {result['batch_size']} x {result['num_points']} points, {result['steps']} timed steps, "
             f"{result['threads']} torch threads; step mean {result['step_mean_s']:.3f} s "
             f"(median {result['step_median_s']:.3f} s)", "",
             "| part | mean s | median s | share |", "|---|---:|---:|---:|"]
    for part, entry in result["parts"].items():
        lines.append(f"| {result['labels'][part]} | {entry['mean_s']:.3f} | {entry['median_s']:.3f} | "
                     f"{100 * entry['share']:.1f}% |")
    return "\n".join(lines) + "\n"


def time_point_ops(config, batch_size: int = 8, num_points: int = 2048, repeats: int = 5, seed: int = 0) -> dict:
    """Median wall time of PointNet++'s point operators (geal.models.point_ops) at the sizes of
    ``config``'s first set-abstraction level: FPS N -> sa1_npoint, ball query per radius, and 3-NN
    interpolation of 512-d features back to N points.

    Args:
        config: geal.models.GEALConfig.
        batch_size: clouds per call.
        num_points: points per cloud.
        repeats: timed calls per operator (median reported; one untimed call first).
        seed: seed of the random clouds.

    Returns:
        {"ops": {name: {"median_s", "min_s"}}, "batch_size", "num_points", "threads"}
    """
    from geal.models.point_ops import ball_query, farthest_point_sample, gather_points, three_nn_interpolate

    generator = torch.Generator().manual_seed(seed)
    points = torch.randn(batch_size, num_points, 3, generator=generator)
    points = points / points.norm(dim=2, keepdim=True)  # on the unit sphere, like a surface
    centre_idx = farthest_point_sample(points, config.sa1_npoint)
    centres = gather_points(points, centre_idx)
    features = torch.randn(batch_size, config.sa1_npoint, 512, generator=generator)
    calls = {f"farthest_point_sample {num_points}->{config.sa1_npoint}":
             lambda: farthest_point_sample(points, config.sa1_npoint)}
    for radius, k in zip(config.sa1_radii, config.sa1_nsample):
        calls[f"ball_query r={radius} k={k} ({config.sa1_npoint} balls)"] = (
            lambda radius=radius, k=k: ball_query(points, centres, radius, k))
    calls[f"three_nn_interpolate {config.sa1_npoint}->{num_points} x 512"] = (
        lambda: three_nn_interpolate(points, centres, features))
    ops = {}
    for name, call in calls.items():
        call()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            call()
            times.append(time.perf_counter() - start)
        ops[name] = {"median_s": statistics.median(times), "min_s": min(times)}
    return {"ops": ops, "batch_size": batch_size, "num_points": num_points, "threads": torch.get_num_threads()}


def point_ops_markdown(result: dict, title: str = "PointNet++ point operators") -> str:
    """A markdown table of ``time_point_ops``' result."""
    lines = [f"## {title}", "", f"batch {result['batch_size']} x {result['num_points']} points, "
             f"{result['threads']} torch threads", "", "| operator | median ms | min ms |", "|---|---:|---:|"]
    for name, entry in result["ops"].items():
        lines.append(f"| {name} | {1000 * entry['median_s']:.2f} | {1000 * entry['min_s']:.2f} |")
    return "\n".join(lines) + "\n"
