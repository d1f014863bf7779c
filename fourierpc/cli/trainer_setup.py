"""What the ``fourierpc`` CLI sets up around Lightning's trainer (not the library's business).

* [`default_loggers`][fourierpc.cli.trainer_setup.default_loggers]: what ``logger: true`` (or no ``logger``)
  gives, a CSV and a TensorBoard logger in one folder;
* [`line_progress`][fourierpc.cli.trainer_setup.line_progress]: the plain-line progress bar when stdout is no
  terminal ([`LineProgress`][fourierpc.callbacks.LineProgress]);
* [`quiet_notices`][fourierpc.cli.trainer_setup.quiet_notices]: silences Lightning's and torch's notices that
  say nothing to a user of the CLI;
* [`stage_times`][fourierpc.cli.trainer_setup.stage_times]: the line of stage times at the end of a fit
  ([`StageTimes`][fourierpc.callbacks.StageTimes]);

all four applied by [`TrainerSetup`][fourierpc.cli.trainer_setup.TrainerSetup], a base of the CLI class.
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any

from fourierpc._notices import QUIET_ENV, drop_messages, quiet_sim_notices

__all__ = ["TrainerSetup", "default_loggers", "line_progress", "quiet_notices", "stage_times"]


class TrainerSetup:
    """Mixin of fourierpc's LightningCLI: quiet notices, CSV + TensorBoard loggers, progress lines, stage times.

    Placed before ``LightningCLI`` among the bases; everything else is LightningCLI's.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        quiet_notices()  # before LightningCLI parses, instantiates and runs
        super().__init__(*args, **kwargs)

    def _instantiate_trainer(self, config: dict[str, Any], callbacks: list[Any]) -> Any:
        """``logger: true`` (or unset) -> ``default_loggers``; plus ``line_progress``'s bar."""
        config = dict(config)
        if config.get("logger") is None or config.get("logger") is True:
            config["logger"] = default_loggers(config.get("default_root_dir"))
        extra = [*line_progress(config, callbacks), *stage_times(config, callbacks)]
        return super()._instantiate_trainer(config, [*callbacks, *extra])  # type: ignore[misc]


def default_loggers(root: str | None) -> list:
    """What ``logger: true`` gives: a ``CSVLogger`` and (when installed) a ``TensorBoardLogger``, one folder.

    Both write ``<root>/lightning_logs/version_N/`` (``metrics.csv`` and the TensorBoard event file side by
    side, so ``tensorboard --logdir runs`` shows every run); the CSV logger comes first so it creates the folder
    (the TensorBoard logger's next free version is the one both use).

    Args:
        root: The trainer's ``default_root_dir`` (``None``: the working folder).

    Returns:
        ``[CSVLogger, TensorBoardLogger]``, or ``[CSVLogger]`` where neither tensorboard nor tensorboardX is
        installed.
    """
    from lightning.fabric.loggers.tensorboard import _TENSORBOARD_AVAILABLE, _TENSORBOARDX_AVAILABLE
    from lightning.fabric.plugins.environments import SLURMEnvironment
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    save_dir = root if root is not None else os.getcwd()
    if not (_TENSORBOARD_AVAILABLE or _TENSORBOARDX_AVAILABLE):
        return [CSVLogger(save_dir=save_dir)]
    tensorboard = TensorBoardLogger(save_dir=save_dir, version=SLURMEnvironment.job_id())
    return [CSVLogger(save_dir=save_dir, name=tensorboard.name, version=tensorboard.version), tensorboard]


def stage_times(config: dict, callbacks: list) -> list:
    """The stage clock the CLI adds: ``[StageTimes()]`` unless one is configured already.

    Args:
        config: The trainer's keyword arguments (``callbacks``).
        callbacks: The other callbacks the CLI passes to the trainer.

    Returns:
        ``[StageTimes()]``, or ``[]`` when the config lists a [`StageTimes`][fourierpc.callbacks.StageTimes].
    """
    from fourierpc.callbacks.stage_times import StageTimes

    configured = config.get("callbacks") or []
    configured = configured if isinstance(configured, list) else [configured]
    if any(isinstance(cb, StageTimes) for cb in [*configured, *callbacks]):
        return []
    return [StageTimes()]


def line_progress(config: dict, callbacks: list) -> list:
    """The progress bar the CLI adds: plain lines when stdout is no terminal.

    Args:
        config: The trainer's keyword arguments (``enable_progress_bar``, ``callbacks``).
        callbacks: The other callbacks the CLI passes to the trainer.

    Returns:
        ``[LineProgress()]`` when stdout is no terminal, the progress bar is enabled and no other progress bar
        is configured; else ``[]`` (Lightning's own bar).
    """
    from lightning.pytorch.callbacks.progress import ProgressBar

    from fourierpc.callbacks.progress import LineProgress

    if config.get("enable_progress_bar") is False or sys.stdout.isatty():
        return []
    configured = config.get("callbacks") or []
    configured = configured if isinstance(configured, list) else [configured]
    if any(isinstance(cb, ProgressBar) for cb in [*configured, *callbacks]):
        return []
    return [LineProgress()]


def quiet_notices() -> None:
    """Silence the notices of Lightning and torch that say nothing to a user of the CLI (not the library's).

    Lightning's "tensorboardX has been removed" notice and its litlogger and litmodels tips, torch's deprecation of
    ``isinstance(treespec, LeafSpec)`` (Lightning's own call) and "The number of training batches ... is smaller
    than the logging interval" (a short epoch logs at its end all the same). Also the simulators' notices of
    [`fourierpc._notices`][fourierpc._notices], here and in every worker process started after this call (it
    sets [`QUIET_ENV`][fourierpc._notices.QUIET_ENV], which they inherit). Called by ``fourierpc``'s
    ``main`` before any verb runs and when the LightningCLI is built.
    """
    os.environ[QUIET_ENV] = "1"
    quiet_sim_notices()
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        drop_messages(name, substrings=("litlogger", "litmodels"))  # tips for Lightning's cloud services
    warnings.filterwarnings("ignore", message=r".*`tensorboardX` has been removed as a dependency")
    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated")
    warnings.filterwarnings("ignore", message=r"The number of training batches \(\d+\) is smaller than the logging")
