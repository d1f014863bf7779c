"""The one timing loop of the benchmark scripts: median wall (and process CPU) seconds of calls.

``median_time`` times one function; ``round_robin`` times several interleaved (A B C A B C ...), so load
from other processes on a shared machine hits every variant alike. On a CUDA device the GPU is synchronised
before and after each timed call, so a call's time includes its kernels and nothing queued before it.

The scripts are run as ``python benchmarks/NAME.py``, which puts this folder on ``sys.path``; each also
inserts it itself (for ``runpy`` or an import from elsewhere) and then does ``from _timing import ...``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import torch

__all__ = ["Timings", "median_time", "round_robin", "synchronize"]


def synchronize(device: str | torch.device) -> None:
    """Wait for the kernels queued on ``device`` (a no-op on a CPU), so that a clock read after it counts them.

    ``round_robin`` does this around every timed call; scripts that read the clock themselves (a data
    loader's wait per step) or a CUDA memory counter call it directly.

    Args:
        device: The device the work runs on.
    """
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


@dataclass
class Timings:
    """Seconds of every timed call, by variant name, in call order.

    Attributes:
        wall: Wall-clock seconds (``time.perf_counter``) of each timed call.
        cpu: Process CPU seconds (``time.process_time``) of the same calls; empty unless timed with
            ``cpu=True``.
    """

    wall: dict[str, list[float]]
    cpu: dict[str, list[float]] = field(default_factory=dict)

    def medians(self) -> dict[str, float]:
        """Median wall seconds of each variant.

        Returns:
            Variant name -> median of its ``wall`` list.

        Raises:
            statistics.StatisticsError: If no call was timed (``repeats=0``).
        """
        return {k: statistics.median(v) for k, v in self.wall.items()}

    def cpu_medians(self) -> dict[str, float]:
        """Median process CPU seconds of each variant (empty unless timed with ``cpu=True``).

        Returns:
            Variant name -> median of its ``cpu`` list.

        Raises:
            statistics.StatisticsError: If no call was timed (``repeats=0``).
        """
        return {k: statistics.median(v) for k, v in self.cpu.items()}


def round_robin(
    fns: Mapping[str, Callable[[], object]],
    repeats: int,
    device: str | torch.device = "cpu",
    warmup: int = 1,
    cpu: bool = False,
) -> Timings:
    """Time several functions interleaved: ``warmup`` untimed rounds, then ``repeats`` timed rounds.

    Each round calls every function once, in the mapping's order. Warm-up rounds are interleaved the same
    way and not synchronised (the synchronisation before the first timed call waits for them).

    Args:
        fns: Variant name -> function of no arguments (its result is discarded).
        repeats: Timed rounds, i.e. timed calls per function.
        device: Where the functions run; on a CUDA device ``torch.cuda.synchronize(device)`` is called
            before and after each timed call (outside the timed interval before, inside it after).
        warmup: Untimed rounds before the timed ones.
        cpu: Also record each timed call's process CPU seconds (``time.process_time``), which other
            processes on a shared machine do not inflate.

    Returns:
        The per-call seconds of each function; ``Timings.medians()`` gives the medians.
    """
    cuda = torch.device(device).type == "cuda"
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu_times: dict[str, list[float]] = {k: [] for k in fns} if cpu else {}
    for _ in range(repeats):
        for name, fn in fns.items():
            times = wall[name]
            if cuda:
                torch.cuda.synchronize(device)
            if cpu:
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                if cuda:
                    torch.cuda.synchronize(device)
                times.append(time.perf_counter() - t0)
                cpu_times[name].append(time.process_time() - c0)
            else:
                t0 = time.perf_counter()
                fn()
                if cuda:
                    torch.cuda.synchronize(device)
                times.append(time.perf_counter() - t0)
    return Timings(wall, cpu_times)


def median_time(fn: Callable[[], object], repeats: int, device: str | torch.device = "cpu", warmup: int = 1) -> float:
    """Median wall seconds of ``fn()`` over ``repeats`` calls after ``warmup`` untimed calls.

    Args:
        fn: Function of no arguments (its result is discarded).
        repeats: Timed calls.
        device: Where ``fn`` runs; on a CUDA device the GPU is synchronised before and after each timed call.
        warmup: Untimed calls first.

    Returns:
        The median of the timed calls' wall seconds.

    Raises:
        statistics.StatisticsError: If ``repeats`` is 0.
    """
    return round_robin({"fn": fn}, repeats, device, warmup).medians()["fn"]
