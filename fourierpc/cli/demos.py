"""``fourierpc demos SOURCE ...``: generate demonstrations into the episode cache.

Each source is a sub-verb in [`DEMO_SOURCES`][fourierpc.cli.demos.DEMO_SOURCES] (name -> a
``"module:function"`` taking the remaining argv), so simulator adapters add theirs with one line.
The built-in source is ``precision``::

    fourierpc demos precision --num 150 [--out PATH] [--seed S] [--clearance C] [--noise X] [--workers N] [--force]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from fourierpc.cli.main import Command
from fourierpc.integrations.maniskill.demos import SHARD_SIZE, make_maniskill_demos_many
from fourierpc.integrations.maniskill.frames import PAPER_TASKS
from fourierpc.integrations.robosuite.demos import record_robosuite_demos

__all__ = ["DEMO_SOURCES", "demos_main", "maniskill_demos_main", "precision_demos", "robosuite_demos_main"]

DEMO_SOURCES: dict[str, Command] = {
    "precision": Command("fourierpc.cli.demos:precision_demos", "Scripted expert of the built-in precision task."),
    "maniskill": Command("fourierpc.cli.demos:maniskill_demos_main", "ManiSkill3 solvers/experts -> point clouds."),
    "robosuite": Command("fourierpc.cli.demos:robosuite_demos_main", "robosuite experts in robomimic layout."),
}
"""Demonstration sources by name; a simulator adapter adds one line here."""


def _number(kind: type, low: float, high: float | None = None, low_open: bool = False) -> Any:
    """An argparse type: a finite ``kind`` number in ``[low, high]`` (``(low, high]`` with ``low_open``)."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        too_low = value <= low if low_open else value < low
        if not math.isfinite(value) or too_low or (high is not None and value > high):
            span = f"{'(' if low_open else '['}{low:g}, {'inf)' if high is None else f'{high:g}]'}"
            raise argparse.ArgumentTypeError(f"must be in {span}, got {text}")
        return value

    parse.__name__ = kind.__name__
    return parse


def _usage() -> str:
    width = max(len(n) for n in DEMO_SOURCES) + 2
    lines = ["usage: fourierpc demos <source> [options]   (fourierpc demos <source> --help)", "", "sources:"]
    lines += [f"  {name:<{width}}{cmd.help}" for name, cmd in DEMO_SOURCES.items()]
    return "\n".join(lines)


def demos_main(argv: list[str]) -> int:
    """Dispatch ``fourierpc demos <source>`` to the source's function.

    Args:
        argv: Arguments after ``demos``.

    Returns:
        The source's exit code (2 for an unknown source).
    """
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    source = argv[0]
    if source not in DEMO_SOURCES:
        print(f"fourierpc demos: unknown source {source!r} (known: {', '.join(DEMO_SOURCES)})", file=sys.stderr)
        return 2
    return int(DEMO_SOURCES[source].load()(argv[1:]) or 0)


def precision_demos(argv: list[str]) -> int:
    """``fourierpc demos precision``: run the precision expert and write its episodes into the cache.

    Args:
        argv: ``--num N``, ``--out PATH``, ``--seed S``, ``--clearance C`` (m), ``--num-slots K``,
            ``--noise X``, ``--voxel-size V`` (m), ``--workers N`` (expert processes; default one per core, the
            episodes do not depend on it), ``--force`` (rebuild even if a matching cache exists), ``--quiet``.

    Returns:
        Exit code 0.
    """
    from fourierpc.data.episode import EpisodeWriter
    from fourierpc.data.store import EpisodeCache
    from fourierpc.integrations.precision.datamodule import PrecisionDataModule

    parser = argparse.ArgumentParser(
        prog="fourierpc demos precision",
        description="Run the scripted expert of the built-in precision task and write its episodes into the "
        "episode cache (skipped when a cache with the same parameters exists).",
    )
    parser.add_argument("--num", type=_number(int, 1), default=150, help="number of demonstrations (default 150)")
    parser.add_argument("--out", default=None, help="cache folder (default: the user cache folder)")
    parser.add_argument("--seed", type=_number(int, 0), default=0, help="dataset seed (default 0)")
    parser.add_argument(
        "--clearance",
        type=_number(float, 0.0, 0.05, low_open=True),
        default=0.004,
        help="slot clearance in metres, in (0, 0.05] (default 0.004)",
    )
    parser.add_argument("--num-slots", type=_number(int, 1, 6), default=3, help="slots in the fixture (default 3)")
    parser.add_argument("--noise", type=_number(float, 0.0), default=1.0, help="expert noise scale (default 1)")
    parser.add_argument(
        "--voxel-size",
        type=_number(float, 0.0, low_open=True),
        default=0.005,
        help="voxel size in metres (default 0.005)",
    )
    parser.add_argument(
        "--workers",
        type=_number(int, 1),
        default=None,
        help="expert processes (default: one per core, at most one per 8 demos); the episodes do not depend on it",
    )
    parser.add_argument("--force", action="store_true", help="rebuild even if a matching cache exists")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    dm = PrecisionDataModule(
        num_demos=args.num,
        seed=args.seed,
        clearance=args.clearance,
        num_slots=args.num_slots,
        noise=args.noise,
        voxel_size=args.voxel_size,
        cache_dir=args.out,
        progress=not args.quiet,
        demo_workers=args.workers,
    )
    params = dm.cache_params()
    if args.force or not EpisodeCache.is_valid(dm.cache_dir, params):
        with EpisodeWriter(dm.cache_dir, params) as writer:
            dm.build_cache(writer)
        status = "wrote"
    else:
        status = "found"
    cache = EpisodeCache(dm.cache_dir)
    print(
        f"{status} {cache.num_episodes} precision demos ({cache.num_frames} frames, clearance "
        f"{args.clearance * 1000:g} mm) in {dm.cache_dir}"
    )
    return 0


def maniskill_demos_main(argv: list[str]) -> int:
    """``fourierpc demos maniskill``: demonstrations -> point-cloud replay -> episode cache.

    Args:
        argv: Command-line arguments (see ``--help``).

    Returns:
        Exit code.
    """
    parser = argparse.ArgumentParser(
        prog="fourierpc demos maniskill",
        description=(
            "Make ManiSkill3 demonstrations (motion-planning solver or scripted expert), replay them to point "
            "clouds with ManiSkill's replay tool and build the episode cache."
        ),
    )
    parser.add_argument(
        "--env",
        default="PushCube-v1",
        help="ManiSkill3 env id, a comma-separated list of ids, or 'all' (the paper's four tasks: "
        + ", ".join(PAPER_TASKS)
        + ")",
    )
    parser.add_argument("--num", type=int, default=100, help="successful demonstrations to make (per task)")
    parser.add_argument("--out", default="data/maniskill", help="output folder")
    parser.add_argument("--cache-dir", default=None, help="episode cache of one task (default <out>/<env>/cache)")
    parser.add_argument("--workers", type=_number(int, 1), default=None, help="worker processes (default: every core)")
    parser.add_argument(
        "--shard-size",
        type=_number(int, 1),
        default=SHARD_SIZE,
        help=f"consecutive seeds per unit of work and of resuming (default {SHARD_SIZE})",
    )
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--no-cache", action="store_true", help="stop after the point-cloud replay")
    args = parser.parse_args(argv)
    envs = list(PAPER_TASKS) if args.env.strip() == "all" else [e.strip() for e in args.env.split(",") if e.strip()]
    if not envs:
        parser.error("--env: give an env id, a comma-separated list or 'all'")
    if args.num < 1:
        parser.error(f"--num must be >= 1, got {args.num}")
    if args.cache_dir is not None and len(envs) > 1:
        parser.error("--cache-dir names one task's cache; leave it out with several tasks (<out>/<env>/cache each)")
    made = make_maniskill_demos_many(
        envs, args.num, args.out, workers=args.workers, seed=args.seed, shard_size=args.shard_size
    )
    for env_id in envs:
        info = made[env_id]
        resumed = f", {info['resumed_shards']} shards resumed" if info["resumed_shards"] else ""
        if info["replay_dropped"]:
            resumed += f", {info['replay_dropped']} expert successes the replay could not convert"
        print(
            f"{env_id}: {args.num} demos ({info['attempts']} attempts, expert success rate "
            f"{info['success_rate']:.2f}{resumed}); point clouds in {info['replayed']}"
        )
    for env_id in envs:
        if not args.no_cache:
            info = made[env_id]
            from fourierpc.integrations.maniskill import ManiSkillDataModule

            cache_dir = args.cache_dir or str(Path(args.out) / env_id / "cache")
            dm = ManiSkillDataModule(paths=[info["replayed"]], cache_dir=cache_dir, num_demos=None)
            dm.prepare_data()
            print(f"episode cache: {cache_dir}")
    return 0


def robosuite_demos_main(argv: list[str]) -> int:
    """``fourierpc demos robosuite``: scripted demos in robomimic layout -> replay to depth -> episode cache.

    Args:
        argv: Command-line arguments (see ``--help``).

    Returns:
        Exit code.
    """
    parser = argparse.ArgumentParser(
        prog="fourierpc demos robosuite",
        description=(
            "Record scripted-expert demonstrations of a robosuite task in RoboCasa's robomimic HDF5 layout, "
            "replay their states to depth point clouds and build the episode cache."
        ),
    )
    parser.add_argument(
        "--env", default="Lift", help="robosuite task with a scripted expert (Lift, Door, NutAssemblySquare)"
    )
    parser.add_argument("--num", type=int, default=50, help="successful demonstrations to record")
    parser.add_argument("--out", default="data/robosuite", help="output folder")
    parser.add_argument("--cache-dir", default=None, help="episode cache (default <out>/<env>/cache)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--camera-size", type=int, default=128, help="depth render size")
    parser.add_argument("--no-cache", action="store_true", help="stop after recording the demos")
    args = parser.parse_args(argv)
    path = Path(args.out) / args.env / "demo.hdf5"
    info = record_robosuite_demos(args.env, args.num, path, seed=args.seed)
    print(
        f"{args.env}: {info['successes']} demos in {path} ({info['attempts']} attempts, "
        f"expert success rate {info['success_rate']:.2f})"
    )
    if not args.no_cache:
        from fourierpc.integrations.robosuite import RoboCasaDataModule

        cache_dir = args.cache_dir or str(Path(args.out) / args.env / "cache")
        dm = RoboCasaDataModule(paths=[str(path)], cache_dir=cache_dir, camera_size=args.camera_size, num_demos=None)
        dm.prepare_data()
        print(f"episode cache: {cache_dir}")
    return 0
