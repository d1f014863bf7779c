"""Timing of the paper's bootstrap: 50,000 simulated experiments, both vectorised samplers vs a per-experiment loop.

Paper sizes: 5 seeds x 3 checkpoints x 100 episodes (ManiSkill). The loop is timed on fewer experiments
and extrapolated linearly to 50,000 (it is the same work per experiment).

    .venv/bin/python benchmarks/stats.py [--repeats 3] [--loop-experiments 1000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from collections.abc import Callable

import numpy as np

from fourierpc.analysis.stats import bootstrap_experiments

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:  # the shared timing helper beside this script
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import round_robin  # noqa: E402


def loop_bootstrap(success: np.ndarray, n_boot: int, seed: int = 0) -> np.ndarray:
    """Straightforward implementation: one Python iteration per simulated experiment."""
    rng = np.random.default_rng(seed)
    s, c, e = success.shape
    out = np.empty(n_boot)
    for b in range(n_boot):
        seeds = rng.integers(0, s, size=s)
        best = []
        for si in seeds:
            rates = [success[si, ci, rng.integers(0, e, size=e)].mean() for ci in range(c)]
            best.append(max(rates))
        out[b] = np.mean(best)
    return out


class Seeded:
    """Calls ``fn(seed)`` with seed 0, 1, 2, ... on successive calls (the repeat's index) and keeps the last result."""

    def __init__(self, fn: Callable[[int], np.ndarray]) -> None:
        self.fn = fn
        self.seed = 0
        self.last: np.ndarray | None = None

    def __call__(self) -> None:
        self.last = self.fn(self.seed)
        self.seed += 1


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--loop-experiments", type=int, default=1000)
    p.add_argument("--n-boot", type=int, default=50_000)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    success = (rng.random((5, 3, 100)) < 0.4).astype(np.float64)

    # the two vectorised samplers interleaved (binomial, index, binomial, ...), then the loop; no warm-up
    vec = Seeded(lambda seed: bootstrap_experiments(success, n_boot=args.n_boot, seed=seed))
    idx = Seeded(lambda seed: bootstrap_experiments(success, n_boot=args.n_boot, seed=seed, method="index"))
    med = round_robin({"binomial": vec, "index": idx}, args.repeats, warmup=0).medians()
    v, vi = med["binomial"], med["index"]
    loop = Seeded(lambda seed: loop_bootstrap(success, args.loop_experiments, seed=seed))
    loop_s = round_robin({"loop": loop}, args.repeats, warmup=0).wall["loop"]
    lp = statistics.median(t * args.n_boot / args.loop_experiments for t in loop_s)
    values, ref = vec.last, loop.last
    print(f"data: seeds x checkpoints x episodes = {success.shape}, {args.n_boot:,} simulated experiments")
    print(f"vectorised, binomial sampler (default): median {v:.3f} s over {args.repeats} runs")
    print(f"vectorised, index sampler:              median {vi:.3f} s")
    print(f"per-experiment loop (extrapolated from {args.loop_experiments:,}): median {lp:.1f} s")
    print(f"speed-up vs loop: binomial {lp / v:.0f}x, index {lp / vi:.0f}x")
    print(f"sanity: mean of simulated values {values.mean():.4f} (vectorised) vs {ref.mean():.4f} (loop)")


if __name__ == "__main__":
    main()
