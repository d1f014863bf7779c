"""``fourierpc demos SOURCE ...``: generate demonstrations into the episode cache.

Each source is a sub-verb in [`DEMO_SOURCES`][fourierpc.sim.demos.DEMO_SOURCES] (name -> a
``"module:function"`` taking the remaining argv), so simulator adapters add theirs with one line.
The built-in source is ``precision``::

    fourierpc demos precision --num 150 [--out PATH] [--seed S] [--clearance C] [--noise X] [--force]
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from fourierpc.cli import Command

__all__ = ["DEMO_SOURCES", "demos_main", "precision_demos"]

DEMO_SOURCES: dict[str, Command] = {
    "precision": Command("fourierpc.sim.demos:precision_demos", "Scripted expert of the built-in precision task."),
    "maniskill": Command("fourierpc.sim.maniskill:maniskill_demos_main", "ManiSkill3 solvers/experts -> point clouds."),
    "robosuite": Command("fourierpc.sim.robosuite:robosuite_demos_main", "robosuite experts in robomimic layout."),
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
            ``--noise X``, ``--voxel-size V`` (m), ``--force`` (rebuild even if a matching cache exists),
            ``--quiet``.

    Returns:
        Exit code 0.
    """
    from fourierpc.data.precision import PrecisionDataModule
    from fourierpc.data.store import EpisodeCache, EpisodeWriter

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
