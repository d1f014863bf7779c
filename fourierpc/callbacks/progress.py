"""`LineProgress`: a progress bar for logs (plain lines), what ``fourierpc fit`` shows when stdout is no terminal.

Rich's and tqdm's bars redraw one line in place; written to a pipe or a file (``make demo | tee log``, a cluster
job's log) they show nothing until the end, or a wall of carriage returns. ``LineProgress`` prints one ordinary
line every ``every_n_steps`` optimiser steps or every ``every_s`` seconds, whichever comes first::

    step 100/2000 (5%)  epoch 1  train/loss 0.2143  2.31 steps/s  elapsed 43s  ETA 13m42s

It is a Lightning [`ProgressBar`](https://lightning.ai/docs/pytorch/stable/api/lightning.pytorch.callbacks.ProgressBar.html),
so the trainer adds no other bar next to it. Test and prediction loops print a line when they end, a validation
when it took 2 s or more (a shorter one's metrics show in the next step line); any of them prints a line every
``every_s`` seconds while it runs.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any, TextIO

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks.progress import ProgressBar

__all__ = ["LineProgress", "format_duration"]


def format_duration(seconds: float) -> str:
    """A short duration: ``"42s"``, ``"13m42s"``, ``"2h05m"``.

    Args:
        seconds: Duration in seconds (negative or non-finite: ``"?"``).

    Returns:
        The duration as text.

    Example:
        >>> format_duration(822), format_duration(7500), format_duration(9.4)
        ('13m42s', '2h05m', '9s')
    """
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def _value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class LineProgress(ProgressBar):
    """Progress as plain lines: step / max steps, the progress-bar metrics, steps/s and the time left.

    Args:
        every_n_steps: Print a line every this many optimiser steps.
        every_s: ... or when this many seconds passed since the last line, whichever comes first.
        stream: Where to write (default ``sys.stdout`` at the time of writing); every line is flushed.

    Example:
        >>> import lightning.pytorch as pl
        >>> trainer = pl.Trainer(callbacks=[LineProgress(every_n_steps=50)], logger=False)
        >>> trainer.progress_bar_callback.__class__.__name__
        'LineProgress'
    """

    MIN_EVAL_S = 2.0
    """A validation that took less time than this prints no line of its own."""

    def __init__(self, every_n_steps: int = 100, every_s: float = 30.0, stream: TextIO | None = None) -> None:
        super().__init__()
        if every_n_steps < 1:
            raise ValueError(f"LineProgress: every_n_steps must be >= 1, got {every_n_steps}")
        if not every_s > 0:
            raise ValueError(f"LineProgress: every_s must be > 0, got {every_s}")
        self.every_n_steps = int(every_n_steps)
        self.every_s = float(every_s)
        self.stream = stream
        self._enabled = True
        self._train_t0 = 0.0
        self._train_step0 = 0
        self._last_t = 0.0
        self._last_step = 0
        self._eval_t0 = 0.0
        self._eval_last_t = 0.0

    # ----- ProgressBar protocol -----
    def disable(self) -> None:
        """Print nothing (Lightning calls this on ranks other than 0)."""
        self._enabled = False

    def enable(self) -> None:
        """Print again."""
        self._enabled = True

    def print(self, *args: Any, **kwargs: Any) -> None:
        """Print a line (what ``trainer.progress_bar_callback.print`` does), flushed."""
        if self._enabled:
            print(*args, file=self.stream or sys.stdout, flush=True, **kwargs)

    # ----- what a line says -----
    def total_steps(self, trainer: Trainer) -> int | None:
        """Optimiser steps of the whole fit (``max_steps``, else the estimate from the epochs), ``None`` if unknown."""
        if trainer.max_steps is not None and trainer.max_steps >= 0:
            return int(trainer.max_steps)
        try:
            total = trainer.estimated_stepping_batches
        except Exception:  # noqa: BLE001 - an estimate that cannot be made is only a missing "/total"
            return None
        return int(total) if math.isfinite(total) else None

    def _metrics(self, trainer: Trainer, pl_module: LightningModule, prefixes: tuple[str, ...] = ()) -> str:
        items = {k: v for k, v in self.get_metrics(trainer, pl_module).items() if k != "v_num"}
        if prefixes:
            items = {k: v for k, v in items.items() if k.startswith(prefixes)}
        return "  ".join(f"{k} {_value(v)}" for k, v in items.items())

    def train_line(self, trainer: Trainer, pl_module: LightningModule, now: float) -> str:
        """The line for the current training step: step / max (percent), metrics, steps/s, ETA."""
        step = trainer.global_step
        total = self.total_steps(trainer)
        head = f"step {step}/{total} ({100 * step / total:.0f}%)" if total else f"step {step}"
        dt, done = now - self._last_t, step - self._last_step
        rate = done / dt if dt > 0 and done > 0 else float("nan")
        parts = [head, f"epoch {trainer.current_epoch}"]
        metrics = self._metrics(trainer, pl_module)
        if metrics:
            parts.append(metrics)
        if math.isfinite(rate):
            parts.append(f"{rate:.2f} steps/s")
            parts.append(f"elapsed {format_duration(now - self._train_t0)}")
            if total:
                parts.append(f"ETA {format_duration(max(total - step, 0) / rate)}")
        return "  ".join(parts)

    # ----- training -----
    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Say what the fit will do and start the clocks."""
        self._train_t0 = self._last_t = time.monotonic()
        self._train_step0 = self._last_step = trainer.global_step
        total = self.total_steps(trainer)
        resumed = f", resuming at step {trainer.global_step}" if trainer.global_step else ""
        target = f"{total} steps" if total else "until stopped"
        batches = self.total_train_batches
        per_epoch = f", {int(batches)} batches per epoch" if math.isfinite(batches) else ""
        self.print(
            f"training: {target}{resumed}{per_epoch}; a line every {self.every_n_steps} steps or {self.every_s:g} s"
        )

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        """Print a line every ``every_n_steps`` steps or ``every_s`` seconds."""
        now = time.monotonic()
        step = trainer.global_step
        if step == self._last_step:
            return
        if step % self.every_n_steps == 0 or now - self._last_t >= self.every_s:
            self.print(self.train_line(trainer, pl_module, now))
            self._last_t, self._last_step = now, step

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Print the last step and the time training took."""
        now = time.monotonic()
        steps = trainer.global_step - self._train_step0
        took = now - self._train_t0
        rate = f", {steps / took:.2f} steps/s" if took > 0 and steps > 0 else ""
        metrics = self._metrics(trainer, pl_module)
        self.print(
            f"training done: step {trainer.global_step} after {format_duration(took)}{rate}"
            + (f"  {metrics}" if metrics else "")
        )

    # ----- validation, test, predict -----
    def _eval_start(self) -> None:
        self._eval_t0 = self._eval_last_t = time.monotonic()

    def _eval_batch(self, what: str, batch_idx: int, totals: list[int | float], dataloader_idx: int) -> None:
        now = time.monotonic()
        if now - self._eval_last_t >= self.every_s:
            total = totals[dataloader_idx] if dataloader_idx < len(totals) else float("inf")
            of = f"/{int(total)}" if math.isfinite(total) else ""
            self.print(f"{what}: batch {batch_idx + 1}{of}")
            self._eval_last_t = now

    def _eval_end(self, what: str, trainer: Trainer, pl_module: LightningModule, prefixes: tuple[str, ...]) -> None:
        metrics = self._metrics(trainer, pl_module, prefixes)
        took = format_duration(time.monotonic() - self._eval_t0)
        self.print(f"{what} done after {took}" + (f"  {metrics}" if metrics else ""))

    def on_validation_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Start the validation clock."""
        self._eval_start()

    def on_validation_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        """A line every ``every_s`` seconds of a long validation."""
        if not trainer.sanity_checking:
            self._eval_batch("validation", batch_idx, trainer.num_val_batches, dataloader_idx)

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Print the validation metrics after a validation of ``MIN_EVAL_S`` seconds or more.

        A shorter one (and the sanity check) prints nothing: its metrics show in the next step line.
        """
        if not trainer.sanity_checking and time.monotonic() - self._eval_t0 >= self.MIN_EVAL_S:
            self._eval_end(f"validation at step {trainer.global_step}", trainer, pl_module, ("val",))

    def on_test_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Start the test clock."""
        self._eval_start()

    def on_test_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        """A line every ``every_s`` seconds of a long test."""
        self._eval_batch("test", batch_idx, trainer.num_test_batches, dataloader_idx)

    def on_test_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Print that the test loop ended."""
        self._eval_end("test", trainer, pl_module, ())

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Start the prediction clock."""
        self._eval_start()

    def on_predict_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        """A line every ``every_s`` seconds of a long prediction."""
        self._eval_batch("predict", batch_idx, trainer.num_predict_batches, dataloader_idx)

    def on_predict_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Print that the prediction loop ended."""
        self._eval_end("predict", trainer, pl_module, ())
