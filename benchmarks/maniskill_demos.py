"""Demonstrations per second of ``fourierpc demos maniskill`` with one worker and with every core, side by side.

Usage::

    eval "$(bash .ci/setup-sim.sh)"
    python benchmarks/maniskill_demos.py --env PushCube-v1 --num 8 --workers 1 2 [--repeats 1]

Each setting makes the same ``--num`` demonstrations (expert, replay to point clouds, merge) into a fresh
folder; the script prints the wall time and demos per second of each, the ratio to one worker, and checks
that every setting produced the same episodes (seeds and replayed actions). Needs ManiSkill3 and a
Vulkan driver (see docs: Simulation).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from fourierpc.integrations.maniskill import make_maniskill_demos_many


def _episodes(path: str) -> tuple[list[int], list[np.ndarray]]:
    meta = json.loads(Path(path).with_suffix(".json").read_text())
    with h5py.File(path) as f:
        actions = [np.asarray(f[f"traj_{i}/actions"]) for i in range(len(meta["episodes"]))]
    return [e["episode_seed"] for e in meta["episodes"]], actions


def main() -> None:
    """Run the comparison and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="PushCube-v1", help="ManiSkill env id")
    parser.add_argument("--num", type=int, default=8, help="demonstrations per run")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to compare")
    parser.add_argument("--shard-size", type=int, default=2, help="seeds per shard")
    parser.add_argument("--repeats", type=int, default=1, help="runs per setting (the median is reported)")
    args = parser.parse_args()
    times: dict[int, list[float]] = {w: [] for w in args.workers}
    reference = None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for w in args.workers:
                out = Path(tmp) / f"w{w}_r{r}"
                start = time.perf_counter()
                info = make_maniskill_demos_many(
                    [args.env], args.num, out, workers=w, shard_size=args.shard_size, progress=False
                )[args.env]
                times[w].append(time.perf_counter() - start)
                seeds, actions = _episodes(info["replayed"])
                if reference is None:
                    reference = (seeds, actions)
                same = seeds == reference[0] and all(
                    np.array_equal(a, b) for a, b in zip(actions, reference[1], strict=True)
                )
                print(f"run {r} workers {w}: {times[w][-1]:.1f} s, same episodes as the first run: {same}")
    base = statistics.median(times[args.workers[0]])
    print(f"\n{args.env}, {args.num} demos, shard size {args.shard_size}, median of {args.repeats} run(s)")
    print("| workers | wall (s) | demos/s | speed-up |")
    print("|---|---|---|---|")
    for w in args.workers:
        t = statistics.median(times[w])
        print(f"| {w} | {t:.1f} | {args.num / t:.3f} | {base / t:.2f}x |")


if __name__ == "__main__":
    main()
