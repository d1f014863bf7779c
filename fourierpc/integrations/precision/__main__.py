"""``python -m fourierpc.integrations.precision``: measure the task's speed and the expert's success rate.

Prints the median env steps per second with observations (ray casting plus preprocessing) in wall time
and per CPU-second (robust to other jobs on the machine), the same without observations (dynamics only),
the cloud sizes and the expert's success rate, all measured in one run on one thread.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from fourierpc.integrations.precision.env import PrecisionEnv
from fourierpc.integrations.precision.expert import PrecisionExpert, run_expert


def main(argv: list[str] | None = None) -> int:
    """Run the measurement.

    Args:
        argv: Command-line arguments (``--episodes``, ``--clearance``, ``--threads``).

    Returns:
        Exit code 0.
    """
    parser = argparse.ArgumentParser(prog="python -m fourierpc.integrations.precision", description=__doc__)
    parser.add_argument("--episodes", type=int, default=20, help="expert episodes per measurement")
    parser.add_argument("--clearance", type=float, default=None, help="slot clearance in metres")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    kwargs = {} if args.clearance is None else {"clearance": args.clearance}
    env = PrecisionEnv(**kwargs)
    expert = PrecisionExpert()
    run_expert(env, 10_000)  # warm-up
    rates, cpu_rates, sizes, successes = [], [], [], []
    for seed in range(args.episodes):
        t0, c0 = time.perf_counter(), time.process_time()
        ep = run_expert(env, seed, expert)
        rates.append(len(ep.actions) / (time.perf_counter() - t0))
        cpu_rates.append(len(ep.actions) / max(time.process_time() - c0, 1e-9))
        sizes += [p.shape[0] for p in ep.points]
        successes.append(ep.success)
    blind = []
    for seed in range(args.episodes):
        t0 = time.perf_counter()
        ep = run_expert(env, seed, expert, observe=False)
        blind.append(len(ep.actions) / (time.perf_counter() - t0))
    print(f"precision task, clearance {env.config.clearance * 1000:.1f} mm, {args.threads} thread(s)")
    print(
        f"  steps/s with observations (median over {args.episodes} episodes, incl. reset): {statistics.median(rates):.0f}"
    )
    print(f"  steps per CPU-second with observations (what one free core gives): {statistics.median(cpu_rates):.0f}")
    print(f"  steps/s without observations: {statistics.median(blind):.0f}")
    print(f"  points per cloud: mean {np.mean(sizes):.0f}, min {np.min(sizes)}, max {np.max(sizes)}")
    print(f"  expert success: {np.mean(successes) * 100:.0f}% of {len(successes)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
