"""The training step of a shipped config before and after the step speed-ups, side by side in one run.

Usage:
    python benchmarks/step_speed.py [--config precision.yaml] [--repeats 30] [--threads 2]
        [--compare pointnet|denoiser|old|grouping|bf16|config] [--set KEY=VALUE ...]
        [--before-set KEY=VALUE ...] [--json FILE]

Builds the config through the real CLI (``fourierpc fit --config ...`` with ``run=False``, ``num_workers 0``),
takes a few batches from its datamodule and times the whole optimiser step Lightning runs (forward and loss,
backward, gradient clipping, AdamW, the EMA update) for two copies of the policy with the same weights,
interleaved A B A B (``_timing.round_robin``) on the same batches, so load on a shared machine hits both
alike:

* ``before``: ``MiniPointNet`` as Point-MAE writes it (``reference_forward``: the pooled feature
  concatenated to every point's, then the second MLP);
* ``after``: the shipped ``forward`` (the second MLP's first layer split into a per-point and a per-patch
  part, no concatenation).

``--compare denoiser`` times ``TransformerDenoiser.reference_forward`` (every block over the whole token
sequence, ``before``) against the shipped ``forward`` (the last block on the action tokens alone, ``after``);
``--compare old`` both references together against the shipped step (the step before both speed-ups).

``--compare grouping`` times the patch grouping's index backends: FPS and kNN through the native
libraries on every CPU batch (``fpsample``, one call per cloud, and ``scipy``'s cKDTree: what ``"auto"``
chose before, ``before``) against the shipped ``"auto"`` (batched torch for a training batch of small
clouds, ``after``); both select the same indices (FPS exactly, kNN up to ties at equal distance).

``--compare config`` times another model against the config's: ``before`` is the config with the
``--before-set`` overrides as well (e.g. the main job as it was, ``--before-set
model.init_args.encoder.init_args.num_patches=32 --before-set model.init_args.num_blocks=4``), ``after``
the config itself, on the same batches; a lever that changes what the step computes, so the two have
different weights and no loss or gradient is compared.

``--compare bf16`` times instead the shipped step in float32 (``before``) against the same step with the
forward pass and loss under ``torch.autocast(dtype=torch.bfloat16)`` (``after``; backward and AdamW as
Lightning's ``bf16-mixed`` precision runs them), a lever that changes what the step computes.

Prints the median step of each (ms, steps/s), the ratio, process CPU medians, and the largest difference of
the two losses and gradients on the same batch (for ``pointnet``, ``denoiser`` and ``old`` the two compute the
same function, so float rounding only).
``--set`` overrides go to the CLI, e.g. ``--set data.init_args.num_demos=16`` to time the step without
generating the config's whole demonstration set (the step does not depend on how many demos there are).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import round_robin  # noqa: E402


def _use_reference(module: torch.nn.Module, kind: type) -> int:
    """Route every ``kind`` submodule of ``module`` through its ``reference_forward``; returns how many."""
    n = 0
    for sub in module.modules():
        if isinstance(sub, kind):
            sub.forward = sub.reference_forward  # type: ignore[method-assign]
            n += 1
    return n


@contextlib.contextmanager
def _native_grouping(enabled: bool) -> Iterator[None]:
    """While ``enabled``, the geometry ops' ``"auto"`` backend takes the native libraries on every CPU batch."""
    from fourierpc.geometry import sampling

    saved = sampling._NATIVE_BATCH, sampling._NATIVE_POINTS
    if enabled:
        sampling._NATIVE_BATCH, sampling._NATIVE_POINTS = 1 << 62, -1
    try:
        yield
    finally:
        sampling._NATIVE_BATCH, sampling._NATIVE_POINTS = saved


_LABELS = {
    "pointnet": "Point-MAE's concatenating MiniPointNet / the shipped split one",
    "denoiser": "every denoiser block over the whole sequence / the last block on the action tokens alone",
    "old": "both references (concatenating MiniPointNet, whole-sequence last block) / the shipped step",
    "grouping": "FPS and kNN through fpsample and cKDTree / the shipped auto backend (batched torch here)",
    "bf16": "float32 / bfloat16 autocast of the forward pass and loss",
    "config": "the config with --before-set overrides / the config",
}


def main() -> int:
    """Run the benchmark; returns the process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", default="precision.yaml")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--batches", type=int, default=4, help="distinct batches cycled through")
    parser.add_argument("--set", action="append", default=[], help="CLI override KEY=VALUE (repeatable)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    parser.add_argument(
        "--compare",
        choices=("pointnet", "denoiser", "old", "grouping", "bf16", "config"),
        default="pointnet",
        help="pointnet: Point-MAE's concatenating MiniPointNet (before) against the shipped split one (after); "
        "denoiser: every denoiser block over the whole sequence (before) against the last block on the action "
        "tokens alone (after); old: both references together (before) against the shipped step; "
        "grouping: FPS and kNN through the native libraries (before) against the shipped auto backend (after); "
        "bf16: float32 (before) against bfloat16 autocast of the forward pass (after); "
        "config: the config with the --before-set overrides (before) against the config (after)",
    )
    parser.add_argument(
        "--before-set", action="append", default=[], help="with --compare config: CLI override of before only"
    )
    args = parser.parse_args()
    if (args.compare == "config") != bool(args.before_set):
        parser.error("--before-set goes with --compare config, and --compare config needs at least one")
    if args.threads:
        torch.set_num_threads(args.threads)

    from fourierpc.cli.main import FourierCLI, resolve_config

    cli_args = ["--config", resolve_config(args.config), "--trainer.logger=false", "--trainer.callbacks=null"]
    cli_args += ["--data.init_args.num_workers=0", *(f"--{s}" for s in args.set)]
    cli = FourierCLI(cli_args, run=False)
    dm, module = cli.datamodule, cli.model
    dm.prepare_data()
    dm.setup("fit")
    module.model.set_normalization(dm.normalization_stats())
    module.ema_model.load_state_dict(module.model.state_dict())
    clip = cli.trainer.gradient_clip_val
    loader = iter(dm.train_dataloader())
    batches = [next(loader) for _ in range(args.batches)]

    if args.compare == "config":
        other = FourierCLI(cli_args + [f"--{s}" for s in args.before_set], run=False).model
        other.model.set_normalization(dm.normalization_stats())
        other.ema_model.load_state_dict(other.model.state_dict())
        variants: dict[str, Any] = {"before": other, "after": module}
    else:
        variants = {"before": copy.deepcopy(module), "after": module}
    from fourierpc.diffusion import TransformerDenoiser
    from fourierpc.encoders.point_patch import MiniPointNet

    if args.compare in ("pointnet", "old") and _use_reference(variants["before"], MiniPointNet) == 0:
        print(f"{args.config}: the encoder has no MiniPointNet; nothing to compare")
        return 1
    if args.compare in ("denoiser", "old") and _use_reference(variants["before"], TransformerDenoiser) == 0:
        print(f"{args.config}: the policy has no TransformerDenoiser; nothing to compare")
        return 1
    device_type = next(module.parameters()).device.type
    autocast = {
        "before": {"enabled": False},
        "after": {"enabled": args.compare == "bf16", "dtype": torch.bfloat16},
    }

    def loss_of(name: str, batch: Any) -> torch.Tensor:
        mod = variants[name]
        obs, actions, goal = mod._unpack(batch)
        with (
            torch.autocast(device_type, **autocast[name]),
            _native_grouping(args.compare == "grouping" and name == "before"),
        ):
            return mod.model.loss(obs, actions, goal).float()

    # the same function: loss and gradients of both copies on one batch
    grads: dict[str, list[torch.Tensor]] = {}
    losses: dict[str, float] = {}
    for name, mod in variants.items():
        torch.manual_seed(0)
        loss = loss_of(name, batches[0])
        mod.zero_grad(set_to_none=True)
        loss.backward()
        losses[name] = float(loss.detach())
        grads[name] = [p.grad.detach().clone() for p in mod.parameters() if p.grad is not None]
        mod.zero_grad(set_to_none=True)
    same_model = args.compare != "config"
    grad_diff = (
        max(float((a - b).abs().max()) for a, b in zip(grads["before"], grads["after"], strict=True))
        if same_model
        else float("nan")
    )
    grad_scale = max(float(a.abs().max()) for a in grads["before"])

    counters = {name: 0 for name in variants}

    def make_step(name: str) -> Any:
        mod = variants[name]
        opt_cfg = mod.configure_optimizers()
        opt = opt_cfg["optimizer"] if isinstance(opt_cfg, dict) else opt_cfg

        def step() -> None:
            batch = batches[counters[name] % len(batches)]
            counters[name] += 1
            loss = loss_of(name, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if clip:
                torch.nn.utils.clip_grad_norm_(mod.parameters(), clip)
            opt.step()
            mod.update_ema()

        return step

    for mod in variants.values():
        mod.train()
    timings = round_robin({n: make_step(n) for n in variants}, args.repeats, warmup=args.warmup, cpu=True)
    wall, cpu = timings.medians(), timings.cpu_medians()
    ratio = wall["before"] / wall["after"]
    print(
        f"config {args.config} {' '.join(args.set)}: batch {dm.batch_size}, torch threads {torch.get_num_threads()}, "
        f"{args.repeats} interleaved steps each; before/after = {_LABELS[args.compare]}"
    )
    for name in variants:
        print(
            f"  {name:7s} median step {1000 * wall[name]:7.1f} ms = {1 / wall[name]:5.2f} steps/s "
            f"(process CPU {1000 * cpu[name]:7.1f} ms)"
        )
    print(f"  speed-up before/after: {ratio:.3f}x wall, {cpu['before'] / cpu['after']:.3f}x CPU")
    if same_model:
        print(
            f"  on one batch: loss {losses['before']:.6f} vs {losses['after']:.6f}; "
            f"largest gradient difference {grad_diff:.2e} (largest gradient {grad_scale:.2e})"
        )
    else:
        n_params = {n: sum(p.numel() for p in m.model.parameters()) for n, m in variants.items()}
        print(f"  two models ({n_params['before']:,} / {n_params['after']:,} parameters): losses not compared")
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "config": args.config,
                    "compare": args.compare,
                    "set": args.set,
                    "before_set": args.before_set,
                    "threads": torch.get_num_threads(),
                    "wall_median_s": wall,
                    "cpu_median_s": cpu,
                    "speedup_wall": ratio,
                    "loss": losses,
                    "max_grad_difference": grad_diff if same_model else None,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
