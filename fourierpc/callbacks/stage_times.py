"""``StageTimes``: how long each stage of a fit took, printed when it ends.

``fourierpc fit`` adds it to every run, so the main job (``make demo``) ends with a line such as::

    stage times: data 3m36s, training 15m12s (2,000 steps, 2.19 steps/s), rollouts 1m00s (50 episodes), total 19m48s

*data* is everything between the trainer's creation and the ``setup`` hook (the datamodule's
``prepare_data`` and ``setup``: demonstrations generated, the cache built or checked), *training* the training
loop less the evaluations made inside it, *rollouts* the time [`RolloutCallback`][fourierpc.callbacks.RolloutCallback]
spent evaluating (during and at the end of the fit), *total* from the trainer's creation to the end.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.utilities import rank_zero_only

from fourierpc.callbacks.progress import format_duration

__all__ = ["StageTimes", "format_stage_times"]


def format_stage_times(stages: Mapping[str, float], steps: int | None = None, episodes: int | None = None) -> str:
    """The one line ``StageTimes`` prints.

    Args:
        stages: Stage name -> seconds, in print order (``"data"``, ``"training"``, ``"rollouts"``, ``"total"``;
            a missing stage is left out).
        steps: Optimiser steps the training stage made (shown with its steps/s).
        episodes: Episodes the rollouts stage ran.

    Returns:
        ``"stage times: data 3m36s, training 15m12s (2,000 steps, 2.19 steps/s), ..."``.

    Example:
        >>> format_stage_times({"data": 216, "training": 912, "rollouts": 60, "total": 1188}, steps=2000, episodes=50)
        'stage times: data 3m36s, training 15m12s (2,000 steps, 2.19 steps/s), rollouts 1m00s (50 episodes), total 19m48s'
    """
    parts = []
    for name, seconds in stages.items():
        text = f"{name} {format_duration(seconds)}"
        if name == "training" and steps:
            text += f" ({steps:,} steps, {steps / seconds:.2f} steps/s)" if seconds > 0 else f" ({steps:,} steps)"
        if name == "rollouts" and episodes:
            text += f" ({episodes:,} episodes)"
        parts.append(text)
    return "stage times: " + ", ".join(parts)


class StageTimes(Callback):
    """Measures the stages of a fit (data, training, rollouts) and prints them in one line at its end.

    The clock starts when the callback is created (``fourierpc fit`` creates it with the trainer, just before
    fitting). Rollout time is read from every [`RolloutCallback`][fourierpc.callbacks.RolloutCallback] of the
    trainer (its ``elapsed_s`` and ``episodes_run``) and subtracted from the training loop's time when the
    evaluations ran inside it. Nothing is printed when the training loop never started (a failed setup) or
    on ranks other than 0; ``stages`` holds the figures either way.

    Args:
        verbose: Print the line at the end of the fit (``False``: only record ``stages``).
    """

    def __init__(self, verbose: bool = True) -> None:
        self.verbose = verbose
        self.stages: dict[str, float] = {}
        self.steps: int | None = None
        self.episodes: int | None = None
        self._t0 = time.monotonic()
        self._setup_at: float | None = None
        self._train_start: float | None = None
        self._train_end: float | None = None
        self._rollout_at_train_start = 0.0
        self._rollout_at_train_end = 0.0
        self._step_at_train_start = 0

    @staticmethod
    def _rollouts(trainer: Trainer) -> tuple[float, int]:
        from fourierpc.callbacks.rollout import RolloutCallback

        callbacks = [cb for cb in trainer.callbacks if isinstance(cb, RolloutCallback)]
        return sum(cb.elapsed_s for cb in callbacks), sum(cb.episodes_run for cb in callbacks)

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Ends the data stage (the datamodule's ``prepare_data`` and ``setup`` ran before this hook)."""
        if self._setup_at is None:
            self._setup_at = time.monotonic()

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Starts the training stage."""
        self._train_start = time.monotonic()
        self._rollout_at_train_start = self._rollouts(trainer)[0]
        self._step_at_train_start = trainer.global_step

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Ends the training stage."""
        self._train_end = time.monotonic()
        self._rollout_at_train_end = self._rollouts(trainer)[0]
        self.steps = trainer.global_step - self._step_at_train_start

    def teardown(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Computes ``stages`` and prints the line (after every ``on_fit_end``, the fit-end rollouts included)."""
        if stage != "fit" or self._train_start is None:
            return
        end = time.monotonic()
        rollout_s, episodes = self._rollouts(trainer)
        train_end = self._train_end if self._train_end is not None else end
        stages: dict[str, float] = {}
        if self._setup_at is not None:
            stages["data"] = self._setup_at - self._t0
        in_loop = self._rollout_at_train_end - self._rollout_at_train_start
        stages["training"] = max(0.0, train_end - self._train_start - in_loop)
        if episodes:
            stages["rollouts"] = rollout_s
            self.episodes = episodes
        stages["total"] = end - self._t0
        self.stages = stages
        if self.verbose:
            self._print(format_stage_times(stages, self.steps, self.episodes))

    @staticmethod
    @rank_zero_only
    def _print(line: str) -> None:
        print(line, flush=True)
