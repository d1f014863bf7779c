"""Where one training step of a shipped config goes, stage by stage, on the config's own data.

Usage:
    python benchmarks/step_profile.py [--config precision.yaml] [--steps 40] [--warmup 5] [--threads 2]
        [--set KEY=VALUE ...]

Builds the config through the real CLI (``fourierpc fit --config ...`` with ``run=False``), takes batches
from its datamodule (``num_workers 0``, so loading is timed in this process), and runs the steps Lightning
runs: forward (loss), backward, gradient clipping, the optimiser and the EMA update. Forward time is split
with module hooks and a wrapper around the patch grouping: data (loader next), grouping (FPS + kNN), point
features, mini PointNet, encoder transformer, goal encoder, denoiser. Prints the median step (ms and
steps/s) and each stage's mean ms per step with its share of the median step. ``--set`` overrides go to the CLI (``--set
model.init_args.num_steps=10``), so two settings can be compared by running the script twice on an idle
machine (or side by side, one thread each).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import torch


@contextmanager
def _timed(store: dict[str, list[float]], name: str) -> Iterator[None]:
    t0 = time.perf_counter()
    yield
    store[name].append(time.perf_counter() - t0)


def _hook(module: torch.nn.Module, store: dict[str, list[float]], name: str) -> None:
    starts: list[float] = []

    def pre(*_: Any) -> None:
        starts.append(time.perf_counter())

    def post(*_: Any) -> None:
        store[name].append(time.perf_counter() - starts.pop())

    module.register_forward_pre_hook(pre)
    module.register_forward_hook(post)


def _wrap(obj: Any, attr: str, store: dict[str, list[float]], name: str) -> None:
    fn: Callable[..., Any] = getattr(obj, attr)

    def timed(*args: Any, **kwargs: Any) -> Any:
        with _timed(store, name):
            return fn(*args, **kwargs)

    setattr(obj, attr, timed)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", default="precision.yaml")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], help="CLI override KEY=VALUE (repeatable)")
    parser.add_argument(
        "--cache-memory-mb",
        type=float,
        default=None,
        help="BaseDataModule.cache_memory_mb for this run (default: the class default); held episodes are "
        "read once before timing, as after the first epoch",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    import fourierpc.encoders.point_patch as pp
    from fourierpc.cli.main import FourierCLI, resolve_config

    cli_args = ["--config", resolve_config(args.config), "--trainer.logger=false", "--trainer.callbacks=null"]
    cli_args += ["--data.init_args.num_workers=0", *(f"--{s}" for s in args.set)]
    cli = FourierCLI(cli_args, run=False)
    dm, module = cli.datamodule, cli.model
    if args.cache_memory_mb is not None:
        dm.cache_memory_mb = args.cache_memory_mb
    dm.prepare_data()
    dm.setup("fit")
    if dm.cache.memory_mb > 0:
        for i in dm.train_episodes:  # the state after the first epoch: every episode within budget is held
            dm.cache.frame(i, 0)
    module.model.set_normalization(dm.normalization_stats())
    module.ema_model.load_state_dict(module.model.state_dict())
    opt_cfg = module.configure_optimizers()
    opt = opt_cfg["optimizer"] if isinstance(opt_cfg, dict) else opt_cfg
    clip = cli.trainer.gradient_clip_val

    times: dict[str, list[float]] = defaultdict(list)
    policy = module.model
    enc = policy.encoder
    if hasattr(pp, "group") and isinstance(enc, pp.PointPatch):
        _wrap(pp, "group", times, "encoder: grouping (FPS + kNN)")
        _hook(enc.point_features, times, "encoder: point features (x2)")
        _hook(enc.tokenizer, times, "encoder: mini PointNet")
        for block in enc.blocks:
            _hook(block, times, "encoder: transformer")
    _hook(enc, times, "encoder (total)")
    _hook(policy.goal_encoder, times, "goal encoder")
    _hook(policy.denoiser, times, "denoiser")

    loader = iter(dm.train_dataloader())
    module.train()
    steps: list[float] = []
    for i in range(args.warmup + args.steps):
        if i == args.warmup:
            times.clear()
        t0 = time.perf_counter()
        with _timed(times, "data (loader next)"):
            try:
                batch = next(loader)
            except StopIteration:
                loader = iter(dm.train_dataloader())
                batch = next(loader)
        with _timed(times, "forward (loss)"):
            obs, actions, goal = module._unpack(batch)
            loss = policy.loss(obs, actions, goal)
        with _timed(times, "backward"):
            opt.zero_grad(set_to_none=True)
            loss.backward()
        with _timed(times, "clip + optimiser"):
            if clip:
                torch.nn.utils.clip_grad_norm_(module.parameters(), clip)
            opt.step()
        with _timed(times, "EMA update"):
            module.update_ema()
        if i >= args.warmup:
            steps.append(time.perf_counter() - t0)

    step = statistics.median(steps)
    print(
        f"config {args.config} {' '.join(args.set)}: batch {dm.batch_size}, torch threads {torch.get_num_threads()}, "
        f"cache memory {dm.cache.memory_mb:g} MB ({len(dm.cache._held)} episodes held)"
    )
    print(f"median step {1000 * step:.1f} ms = {1 / step:.2f} steps/s over {len(steps)} steps")
    print(f"{'stage':40s} {'ms/step':>8s} {'share':>7s}")
    per_step = {k: sum(v) / len(steps) for k, v in times.items()}  # hooks fire several times per step
    for name, value in sorted(per_step.items(), key=lambda kv: -kv[1]):
        print(f"  {name:38s} {1000 * value:8.1f} {100 * value / step:6.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
