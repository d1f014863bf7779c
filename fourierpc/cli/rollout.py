"""``fourierpc rollout``: evaluate a checkpoint in simulation and write the per-episode JSON.

```
fourierpc rollout --ckpt runs/pp-ff/seed0/last.ckpt --env precision --episodes 100 --seed 0
fourierpc rollout --ckpt last.ckpt --env precision --env-kwargs '{"clearance": 0.003}' --workers 4 --out r.json
fourierpc rollout last.ckpt --env-kwargs '{"clearance": 0.003}'   # the env the checkpoint was trained for
```

The policy is built with `fourierpc.policy.load` (EMA weights). Without ``--env`` the env is the one the
checkpoint names ([`checkpoint_env`][fourierpc.cli.checkpoint.checkpoint_env]: the ``eval_env`` its
datamodule stored, with ``--env-kwargs`` applied on top). A tqdm progress bar
runs while episodes finish and a per-task summary table is printed at the end. The results go to ``--out``
(default ``<checkpoint folder>/rollouts/<checkpoint stem>_<env>_seed<S>.json``) in the
``fourierpc.rollout/1`` schema that ``fourierpc report`` reads.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fourierpc._names import method_label
from fourierpc.cli.checkpoint import checkpoint_env, load_policy

__all__ = ["build_parser", "default_output_path", "method_label", "rollout_main"]


def default_output_path(checkpoint: str | os.PathLike[str], env: str, seed: int) -> Path:
    """Default ``--out``: ``<checkpoint folder>/rollouts/<checkpoint stem>_<env>_seed<S>.json``.

    Args:
        checkpoint: Checkpoint path.
        env: Environment name (``fourierpc rollout`` appends the task of a multi-task simulator, e.g.
            ``maniskill-PushCube-v1``).
        seed: Base seed.

    Returns:
        The path.
    """
    ckpt = Path(checkpoint)
    env_part = re.sub(r"[^A-Za-z0-9_.=-]+", "_", env).strip("_")
    return ckpt.parent / "rollouts" / f"{ckpt.stem}_{env_part}_seed{seed}.json"


def _jitter(sigma: float) -> Any:
    """A rollout-time ``GaussianJitter`` for ``--obs-jitter`` (``None`` for 0)."""
    if sigma < 0:
        raise ValueError(f"--obs-jitter must be >= 0, got {sigma}")
    if sigma == 0:
        return None
    from fourierpc.transforms import GaussianJitter

    return GaussianJitter(sigma, train_only=False).eval()


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``fourierpc rollout``."""
    p = argparse.ArgumentParser(
        prog="fourierpc rollout",
        description="Evaluate a checkpoint in a simulated environment and write per-episode results (JSON).",
    )
    p.add_argument(
        "checkpoint", nargs="?", default=None, metavar="CKPT", help="DiffusionPolicy checkpoint (EMA weights are used)."
    )
    p.add_argument("--ckpt", default=None, help="The checkpoint, as an option (instead of CKPT).")
    p.add_argument(
        "--env",
        default=None,
        help="Registered env name or import path (see fourierpc.sim.list_envs); "
        "default: the env the checkpoint was trained for (its datamodule's eval_env).",
    )
    p.add_argument(
        "--env-kwargs",
        default="{}",
        help="JSON object of keyword arguments for make_env (without --env: overrides the checkpoint's).",
    )
    p.add_argument("--episodes", type=int, default=100, help="Number of episodes (default 100).")
    p.add_argument("--seed", type=int, default=0, help="Base seed: episode i resets with seed S+i (default 0).")
    p.add_argument("--workers", type=int, default=0, help="Worker processes for the envs (0: in-process).")
    p.add_argument("--num-envs", type=int, default=None, help="Envs stepped side by side (policy batch size).")
    p.add_argument("--max-steps", type=int, default=None, help="Step limit per episode (default: the env's).")
    p.add_argument(
        "--episode-timeout", type=float, default=1200.0, help="Simulator seconds per episode before it fails."
    )
    p.add_argument("--out", default=None, help="Output JSON (default: next to the checkpoint, under rollouts/).")
    p.add_argument(
        "--obs-jitter",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="Gaussian noise (metres) added to every observed point at rollout time (the paper's 5 cm ablation).",
    )
    p.add_argument("--method", default=None, help="Method label stored in the JSON (default: from the checkpoint).")
    p.add_argument("--device", default="cpu", help="Device of the policy (default cpu).")
    p.add_argument("--animation", default=None, help="Also write a plotly animation of episode 0 to this .html.")
    p.add_argument(
        "--trust-checkpoint",
        dest="weights_only",
        action="store_false",
        help="Load checkpoints that hold pickled objects (runs their code: only for files you trust).",
    )
    p.add_argument(
        "--run-to-end",
        dest="stop_on_success",
        action="store_false",
        help="Run every episode to its step limit instead of ending it at its first success (ManiSkill's "
        "protocol: the table's 'at end' column is success at the last step, 'success' ManiSkill's success_once).",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="Hide the progress bar.")
    p.set_defaults(weights_only=True)
    return p


def rollout_main(argv: Sequence[str]) -> int:
    """``fourierpc rollout``: evaluate a checkpoint, print a summary table and write the results JSON.

    Args:
        argv: Arguments after ``rollout``.

    Returns:
        Exit code: 0 on success, 1 when the checkpoint file cannot be loaded, 2 on bad arguments (also:
        no ``--env`` and a checkpoint that names no env).

    Raises:
        FileNotFoundError: If the checkpoint does not exist (the CLI prints it as an error).
    """
    parser = build_parser()
    args = parser.parse_args(list(argv))
    if args.ckpt is not None and args.checkpoint is not None and args.ckpt != args.checkpoint:
        parser.error(f"two checkpoints given (CKPT {args.checkpoint!r} and --ckpt {args.ckpt!r}): give one")
    args.ckpt = args.ckpt if args.ckpt is not None else args.checkpoint
    if args.ckpt is None:
        parser.error("give the checkpoint: fourierpc rollout CKPT (or --ckpt CKPT)")
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as err:
        print(f"fourierpc rollout: error: --env-kwargs is not valid JSON ({err})", file=sys.stderr)
        return 2
    if not isinstance(env_kwargs, dict):
        print("fourierpc rollout: error: --env-kwargs must be a JSON object", file=sys.stderr)
        return 2
    if args.episodes < 1:
        print(f"fourierpc rollout: error: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    if not os.path.isfile(args.ckpt):
        raise FileNotFoundError(f"checkpoint {args.ckpt!r} does not exist")

    from fourierpc.sim.evaluate import EnvBuildError, evaluate
    from fourierpc.sim.results import format_summary_table, write_results

    try:
        policy = load_policy(args.ckpt, args.device, args.weights_only)
    except (ValueError, ImportError, TypeError) as err:  # the file is there but unusable: a data error
        print(f"fourierpc rollout: error: cannot load {args.ckpt!r}: {err}", file=sys.stderr)
        return 2 if "weights_only=False" in str(err) else 1  # needing --trust-checkpoint is a usage error
    if args.env is not None:
        env = {"name": args.env, **env_kwargs}
    else:
        try:
            task = env_kwargs.get("env_id") or env_kwargs.get("env_name")
            trained = checkpoint_env(args.ckpt, weights_only=args.weights_only, task=task)
        except ValueError as err:
            print(f"fourierpc rollout: error: {args.ckpt!r}: {err}", file=sys.stderr)
            return 2
        if trained is None:
            print(
                f"fourierpc rollout: error: {args.ckpt!r} does not name the env it was trained for "
                "(its datamodule stored no eval_env): give --env",
                file=sys.stderr,
            )
            return 2
        env = {**trained, **env_kwargs}
        changed = f", --env-kwargs {sorted(env_kwargs)} changed" if env_kwargs else ""
        print(f"env from the checkpoint: {env['name']} ({len(env) - 1} keyword arguments stored with it{changed})")
    try:
        result = evaluate(
            policy,
            env,
            episodes=args.episodes,
            seed=args.seed,
            num_workers=args.workers,
            num_envs=args.num_envs,
            max_steps=args.max_steps,
            episode_timeout=args.episode_timeout,
            progress=args.progress,
            record_episode=0 if args.animation else None,
            obs_transform=_jitter(args.obs_jitter),
            stop_on_success=args.stop_on_success,
        )
    except (EnvBuildError, ValueError) as err:  # ValueError: the checkpoint does not fit the env
        print(f"fourierpc rollout: error: {err}", file=sys.stderr)
        return 2
    result.checkpoint = str(Path(args.ckpt).resolve())
    result.method = args.method or method_label(policy.encoder)
    task = env.get("env_id") or env.get("env_name")  # a multi-task simulator: one file per task
    label = f"{env['name']}-{task}" if task else env["name"]
    out = Path(args.out) if args.out else default_output_path(args.ckpt, label, args.seed)
    write_results(result, out)
    s = result.summary
    print(format_summary_table([result]))
    print(
        f"{s['successes']}/{s['episodes']} successful ({s['success_rate']:.1%}), {s['errors']} errors, "
        f"{result.extra.get('wall_time_s', 0):.1f} s; wrote {out}"
    )
    if args.animation and result.frames:
        from fourierpc.callbacks.rollout import save_episode_animation

        ep = result.episodes[0]
        title = f"{result.env} seed {ep.seed}: {ep.goal!r}, success={ep.success}"
        print(f"wrote {save_episode_animation(result.frames, args.animation, title=title)}")
    return 0
