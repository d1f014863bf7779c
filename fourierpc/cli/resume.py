"""What ``fourierpc fit`` checks before it trains into a run folder, so that no run is silently changed or lost.

One run per folder: a fit whose checkpoint folder already holds a checkpoint is either the resume of that run
(same model, data and optimiser settings; Lightning resumes it by itself when ``PreemptionCheckpoint`` is
configured, as in every shipped config) or refused with the settings that differ. A resume
([`prepare_fit`][fourierpc.cli.resume.prepare_fit]):

* starts from the newest *complete* checkpoint of the run (``last.ckpt``, ``preempted.ckpt`` and the numbered
  ones, by optimiser step; a torn or unreadable file is skipped and named) and says which;
* is refused when the checkpoint was trained with other settings (``--ckpt_path`` of another config's run, or
  an override such as ``--model.init_args.lr`` that the restored optimiser state would silently undo), when the
  run already reached ``trainer.max_steps``, and when ``--ckpt_path last`` finds no checkpoint.

Checkpoints are written by [`AtomicCheckpointIO`][fourierpc.cli.resume.AtomicCheckpointIO]: to a temporary
file beside the target, renamed onto it when complete (Lightning's own writer stages the file in ``$TMPDIR``
and leaves it there when killed). The temporary file of a killed writer is removed by the next fit.
[`RunRecord`][fourierpc.cli.resume.RunRecord] stores the datamodule's config in every checkpoint (so a
resume can compare the data too) and keeps ``last.ckpt`` the file that is updated when a copied run folder is
resumed.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.fabric.utilities.rank_zero import rank_zero_only
from lightning.pytorch.callbacks import ModelCheckpoint, OnExceptionCheckpoint

from fourierpc._io import atomic_path
from fourierpc.policy.checkpoint import PickledCheckpointError, read_checkpoint, upgrade_hyperparameters

__all__ = [
    "NOT_COMPARED",
    "OPTIMISER_SETTINGS",
    "RUN_RECORD_KEY",
    "AtomicCheckpointIO",
    "RunFolderError",
    "RunRecord",
    "check_ckpt_path",
    "differing_settings",
    "install",
    "newest_checkpoint",
    "prepare_fit",
]

RUN_RECORD_KEY = "fourierpc_run"
"""Top-level checkpoint key of [`RunRecord`][fourierpc.cli.resume.RunRecord]'s data (``{"data": config}``)."""

NOT_COMPARED = frozenset({"num_workers", "persistent_workers", "pin_memory", "prefetch_factor", "cache_dir"})
"""Datamodule settings a resume may change: how and where the data is read, not what it is."""

OPTIMISER_SETTINGS = frozenset({"lr", "betas", "weight_decay", "lr_schedule", "warmup_steps", "ema_decay"})
"""Model settings that live in the optimiser, scheduler and EMA state, which a resume restores."""

_PARTIAL = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{32}\.ckpt-part$")
_SHOWN = 4


class RunFolderError(ValueError):
    """A fit that would change or lose a run (printed as one ``error:`` line, exit code 2)."""


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` writing each checkpoint to a temporary file beside its target, renamed when complete.

    A kill during the write leaves the previous file intact and a ``.NAME.<pid>.<random>.ckpt-part`` file in the
    same folder, which the next ``fourierpc fit`` into that folder removes; nothing is staged in ``$TMPDIR``.
    Remote paths (``s3://...``) are written by Lightning's own writer.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        """Write ``checkpoint`` to ``path`` atomically (flushed to disk before the rename).

        Args:
            checkpoint: The checkpoint dict.
            path: Destination file.
            storage_options: Not supported (as in ``TorchCheckpointIO``).
        """
        if storage_options is not None or "://" in str(path):
            super().save_checkpoint(checkpoint, path, storage_options)
            return
        with atomic_path(path, ".ckpt-part") as tmp:
            with open(tmp, "xb") as f:
                torch.save(checkpoint, f)
                f.flush()
                os.fsync(f.fileno())


class RunRecord(pl.Callback):
    """Store the datamodule's config in every checkpoint; keep a copied run folder's ``last.ckpt`` current.

    Args:
        data: The datamodule's config (``{"class_path": ..., "init_args": {...}}``), plain data.
    """

    def __init__(self, data: Mapping[str, Any] | None) -> None:
        self.data = _plain(data) if data is not None else None
        self.resumed_from: str | None = None

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict) -> None:
        """Add ``{"data": config}`` under [`RUN_RECORD_KEY`][fourierpc.cli.resume.RUN_RECORD_KEY]."""
        if self.data is not None:
            checkpoint[RUN_RECORD_KEY] = {"data": self.data}

    def on_load_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict) -> None:
        """Point ``ModelCheckpoint``'s stored paths at the folder the run was resumed in, when it was moved.

        ``ModelCheckpoint`` forgets its ``last_model_path`` when the stored folder differs from its own (a copied
        run folder) and then writes ``last-v1.ckpt`` beside the stale ``last.ckpt``. The stored paths are
        relocated (in memory) when the resumed checkpoint lies in the callback's folder.
        """
        if self.resumed_from is None:
            return
        states = checkpoint.get("callbacks") or {}
        here = os.path.dirname(os.path.realpath(self.resumed_from))
        for cb in trainer.checkpoint_callbacks:
            if not isinstance(cb, ModelCheckpoint) or not cb.dirpath or os.path.realpath(cb.dirpath) != here:
                continue
            state = states.get(cb.state_key)
            old = state.get("dirpath") if isinstance(state, dict) else None
            if not old or os.path.realpath(old) == here:
                continue

            def move(p: Any, old: str = old, new: str = cb.dirpath) -> Any:
                if isinstance(p, str) and p.startswith(old.rstrip(os.sep) + os.sep):
                    return os.path.join(new, os.path.relpath(p, old))
                return p

            for key in ("best_model_path", "kth_best_model_path", "last_model_path"):
                if key in state:
                    state[key] = move(state[key])
            if isinstance(state.get("best_k_models"), dict):
                state["best_k_models"] = {move(k): v for k, v in state["best_k_models"].items()}
            state["dirpath"] = cb.dirpath


def install(trainer: pl.Trainer, data_config: Mapping[str, Any] | None) -> RunRecord:
    """Give ``trainer`` the atomic checkpoint writer and a [`RunRecord`][fourierpc.cli.resume.RunRecord].

    Args:
        trainer: A trainer built by the CLI.
        data_config: The datamodule's config.

    Returns:
        The ``RunRecord`` callback (appended to ``trainer.callbacks``).
    """
    strategy = trainer.strategy
    if type(strategy.checkpoint_io) is TorchCheckpointIO:
        strategy.checkpoint_io = AtomicCheckpointIO()
    record = RunRecord(data_config)
    trainer.callbacks.append(record)
    return record


# ---------------------------------------------------------------------------------------- comparison
def _plain(value: Any) -> Any:
    """``value`` as JSON-like data (tuples become lists, paths and other objects strings)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, torch.Tensor):
        return value.tolist()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "as_dict"):
        return _plain(value.as_dict())
    return str(value)


def _class_name(path: Any) -> Any:
    return path.rpartition(".")[2] if isinstance(path, str) else path


def _show(value: Any) -> str:
    if isinstance(value, Mapping):
        if "class_path" in value:
            return str(_class_name(value["class_path"]))
        return json.dumps(value, sort_keys=True)[:60]
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _diff(old: Any, new: Any, key: str, skip: frozenset[str], out: list[str]) -> None:
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        if ("class_path" in old or "class_path" in new) and _class_name(old.get("class_path")) != _class_name(
            new.get("class_path")
        ):
            out.append(f"{key}.class_path: {_show(_class_name(old.get('class_path')))} vs "
                       f"{_show(_class_name(new.get('class_path')))}")  # fmt: skip
            return
        for k in old:
            if k in new and k != "class_path" and k not in skip:
                _diff(old[k], new[k], f"{key}.{k}", skip, out)
        return
    if old != new:
        out.append(f"{key}: {_show(old)} vs {_show(new)}")


def differing_settings(checkpoint: Mapping[str, Any], model_hparams: Mapping[str, Any], data: Any) -> list[str]:
    """The settings a checkpoint was trained with that differ from this run's, as ``key: old vs new``.

    Keys are the command-line keys (``model.init_args.lr``, ``data.init_args.num_demos``); a changed
    ``class_path`` is one entry (its ``init_args`` are not listed). Settings only one side has are not compared
    (checkpoints of older versions), nor the datamodule's [`NOT_COMPARED`][fourierpc.cli.resume.NOT_COMPARED].

    Args:
        checkpoint: The loaded checkpoint (``hyper_parameters`` and, when written by ``fourierpc fit``, the
            datamodule config under [`RUN_RECORD_KEY`][fourierpc.cli.resume.RUN_RECORD_KEY]).
        model_hparams: This run's model hyper-parameters.
        data: This run's datamodule config.

    Returns:
        The differences, model first; empty when the checkpoint is this run's.

    Example:
        >>> ckpt = {"hyper_parameters": {"lr": 1e-3, "embed_dim": 16}}
        >>> differing_settings(ckpt, {"lr": 1e-6, "embed_dim": 16}, None)
        ['model.init_args.lr: 0.001 vs 1e-06']
    """
    out: list[str] = []
    old_hp = _plain(upgrade_hyperparameters(dict(checkpoint.get("hyper_parameters") or {})))
    new_hp = _plain(dict(model_hparams))
    for hp in (old_hp, new_hp):
        hp.pop("_instantiator", None)
    if _class_name(old_hp.pop("_class_path", None)) not in (None, _class_name(new_hp.get("_class_path"))):
        out.append(f"model.class_path: {_class_name(checkpoint['hyper_parameters']['_class_path'])} vs "
                   f"{_class_name(new_hp.get('_class_path'))}")  # fmt: skip
        return out
    new_hp.pop("_class_path", None)
    _diff(old_hp, new_hp, "model.init_args", frozenset(), out)
    record = checkpoint.get(RUN_RECORD_KEY)
    old_data = record.get("data") if isinstance(record, Mapping) else None
    if isinstance(old_data, Mapping) and data is not None:
        new_data = _plain(data)
        if _class_name(old_data.get("class_path")) != _class_name(new_data.get("class_path")):
            out.append(f"data.class_path: {_class_name(old_data.get('class_path'))} vs "
                       f"{_class_name(new_data.get('class_path'))}")  # fmt: skip
        else:
            _diff(old_data.get("init_args") or {}, new_data.get("init_args") or {}, "data.init_args", NOT_COMPARED,
                  out)  # fmt: skip
    return out


def _listing(diffs: list[str]) -> str:
    more = f"; and {len(diffs) - _SHOWN} more" if len(diffs) > _SHOWN else ""
    return "; ".join(diffs[:_SHOWN]) + more


def _only_optimiser(diffs: list[str]) -> bool:
    keys = [d.split(":", 1)[0].split(".") for d in diffs]
    return all(len(k) == 3 and k[:2] == ["model", "init_args"] and k[2] in OPTIMISER_SETTINGS for k in keys)


# ---------------------------------------------------------------------------------------- run folder
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_partials(folder: Path) -> list[Path]:
    """Delete the temporary files of checkpoint writers that were killed (their process is gone)."""
    removed = []
    for path in folder.iterdir():
        match = _PARTIAL.match(path.name)
        if match and int(match.group(1)) != os.getpid() and not _pid_alive(int(match.group(1))):
            try:
                path.unlink()
                removed.append(path)
            except FileNotFoundError:
                pass
    return removed


def newest_checkpoint(folders: list[Path]) -> tuple[tuple[Path, dict] | None, list[tuple[Path, str]]]:
    """The newest complete checkpoint in ``folders`` (by optimiser step, then time) and the unusable ones.

    Args:
        folders: Checkpoint folders of a run (missing ones are skipped).

    Returns:
        ``((path, checkpoint) or None, [(path, why), ...])``: the checkpoint is loaded with ``mmap``.

    Raises:
        RunFolderError: If a file holds pickled Python objects (never loaded; it may be malicious).
    """
    found: list[tuple[int, float, int, Path, dict]] = []
    bad: list[tuple[Path, str]] = []
    for folder in dict.fromkeys(folders):
        if not folder.is_dir():
            continue
        _remove_stale_partials(folder)
        for path in sorted(folder.glob("*.ckpt")):
            try:
                ckpt = read_checkpoint(path, mmap=True)
            except PickledCheckpointError as err:
                raise RunFolderError(
                    f"{err}: fourierpc fit does not resume from it (move it away, or train into another "
                    "--trainer.default_root_dir)"
                ) from None
            except (ValueError, FileNotFoundError) as err:
                bad.append((path, str(err)))
                continue
            found.append((int(ckpt.get("global_step", 0)), path.stat().st_mtime, path.name == "last.ckpt", path, ckpt))
    if not found:
        return None, bad
    *_, path, ckpt = max(found, key=lambda item: item[:3])
    return (path, ckpt), bad


def _folders(trainer: pl.Trainer) -> list[Path]:
    out = []
    for cb in trainer.callbacks:
        if isinstance(cb, (ModelCheckpoint, OnExceptionCheckpoint)) and getattr(cb, "dirpath", None):
            out.append(Path(cb.dirpath))
    return out


def _finished(trainer: pl.Trainer, ckpt: Mapping[str, Any]) -> str | None:
    step = int(ckpt.get("global_step", 0))
    if trainer.max_steps is not None and trainer.max_steps > 0 and step >= trainer.max_steps:
        return f"trainer.max_steps={trainer.max_steps}"
    if trainer.max_steps in (None, -1) and trainer.max_epochs is not None and trainer.max_epochs > 0:
        progress = ckpt.get("loops", {}).get("fit_loop", {}).get("epoch_progress", {}).get("current", {})
        if int(progress.get("completed", 0)) >= trainer.max_epochs:
            return f"trainer.max_epochs={trainer.max_epochs}"
    return None


@rank_zero_only
def _notice(text: str) -> None:
    print(f"fourierpc fit: {text}", file=sys.stderr, flush=True)


def check_ckpt_path(ckpt_path: str | None) -> None:
    """Check that a ``--ckpt_path`` file is a checkpoint that loads without running code (special values pass).

    Args:
        ckpt_path: The ``--ckpt_path`` value.

    Raises:
        RunFolderError: If the file holds pickled Python objects (never run).
        ValueError: If it is no checkpoint file (text, truncated, not Lightning's).
        FileNotFoundError: If it does not exist.
    """
    if not ckpt_path or ckpt_path in ("last", "best", "hpc") or str(ckpt_path).startswith("registry"):
        return
    try:
        read_checkpoint(ckpt_path, mmap=True)
    except PickledCheckpointError as err:
        raise RunFolderError(f"--ckpt_path {err}: fourierpc does not load it") from None
    except FileNotFoundError as err:
        raise FileNotFoundError(f"--ckpt_path: {err}") from None


def prepare_fit(
    trainer: pl.Trainer, model: pl.LightningModule, data_config: Any, ckpt_path: str | None, record: Any = None
) -> str | None:
    """Decide what ``trainer.fit`` resumes from, or refuse a fit that would change or lose a run.

    Args:
        trainer: The run's trainer (its checkpoint callbacks name the run's checkpoint folders).
        model: The run's model (its ``hparams`` are compared with the checkpoint's).
        data_config: The run's datamodule config.
        ckpt_path: ``--ckpt_path`` (``None``, ``"last"``, a path, or Lightning's ``"best"`` / ``"hpc"`` ...).
        record: The trainer's [`RunRecord`][fourierpc.cli.resume.RunRecord], told which file is resumed.

    Returns:
        The checkpoint path to resume from, or ``None`` to start the run.

    Raises:
        RunFolderError: One line naming the folder or file, what is wrong and the ways on.
        ValueError: If ``--ckpt_path`` is no (readable) checkpoint file.
        FileNotFoundError: If ``--ckpt_path`` does not exist.
    """
    root = trainer.default_root_dir
    new_run = f"another --trainer.default_root_dir (e.g. --trainer.default_root_dir={root}-2)"
    if ckpt_path is not None and ckpt_path != "last":
        if ckpt_path in ("best", "hpc") or str(ckpt_path).startswith("registry"):
            return ckpt_path
        path = Path(ckpt_path)
        try:
            ckpt = read_checkpoint(path, mmap=True)
        except PickledCheckpointError as err:
            raise RunFolderError(f"--ckpt_path {err}: fourierpc fit does not resume from it") from None
        diffs = differing_settings(ckpt, model.hparams, data_config)
        if diffs:
            raise RunFolderError(
                f"--ckpt_path {path} was trained with other settings (checkpoint vs this run): {_listing(diffs)}; "
                "a resume continues that run as it was trained: give its config (its config.yaml) without those "
                "overrides, or start a new run without --ckpt_path"
            )
        return _resume(trainer, path, ckpt, [], new_run, record)
    folders = _folders(trainer)
    auto = any(isinstance(cb, OnExceptionCheckpoint) for cb in trainer.callbacks)
    if not folders:
        if ckpt_path == "last":
            raise RunFolderError(
                "--ckpt_path last: this run writes no checkpoint folder (no ModelCheckpoint or PreemptionCheckpoint "
                "with a dirpath in trainer.callbacks); give the checkpoint file to --ckpt_path"
            )
        return None
    where = ", ".join(dict.fromkeys(str(f) for f in folders))
    newest, bad = newest_checkpoint(folders)
    if newest is None:
        if bad:
            names = ", ".join(p.name for p, _ in bad)
            raise RunFolderError(
                f"{where}: no complete checkpoint to resume from ({names}: {bad[0][1]}); delete "
                f"{'it' if len(bad) == 1 else 'them'} to start the run again, or train into {new_run}"
            )
        if ckpt_path == "last":
            raise RunFolderError(
                f"--ckpt_path last: no checkpoint in {where} to resume from; leave out --ckpt_path to start the run, "
                "or give --trainer.default_root_dir of the run to resume"
            )
        return None
    path, ckpt = newest
    diffs = differing_settings(ckpt, model.hparams, data_config)
    if diffs:
        if _only_optimiser(diffs):
            raise RunFolderError(
                f"{path}: a resume cannot honour {_listing(diffs)} (checkpoint vs this run): the optimiser, "
                f"scheduler and EMA state restore the checkpoint's; drop the override to resume, or train into "
                f"{new_run}"
            )
        lead = "--ckpt_path last: " if ckpt_path == "last" else ""
        raise RunFolderError(
            f"{lead}{where} holds a checkpoint of another run ({path.name}, step {ckpt.get('global_step', 0)}), whose "
            f"settings differ (checkpoint vs this run): {_listing(diffs)}; train this one into {new_run}, or resume "
            "that run on purpose with --ckpt_path last and its own config"
        )
    if ckpt_path is None and not auto:
        raise RunFolderError(
            f"{where} holds a checkpoint of this run ({path.name}, step {ckpt.get('global_step', 0)}); a new fit "
            f"would write over it: resume it with --ckpt_path last, or train into {new_run}"
        )
    return _resume(trainer, path, ckpt, bad, new_run, record)


def _resume(
    trainer: pl.Trainer, path: Path, ckpt: Mapping[str, Any], bad: list[tuple[Path, str]], new_run: str, record: Any
) -> str:
    done = _finished(trainer, ckpt)
    if done is not None:
        raise RunFolderError(
            f"{trainer.default_root_dir}: this run already reached {done} ({path} is at step "
            f"{ckpt.get('global_step', 0)}): nothing to train; raise --trainer.max_steps to train on, or train a new "
            f"run into {new_run}"
        )
    skipped = f"; skipped {', '.join(p.name for p, _ in bad)} (incomplete or not a checkpoint)" if bad else ""
    _notice(f"resuming from {path} (step {ckpt.get('global_step', 0)}){skipped}")
    if record is not None:
        record.resumed_from = str(path)
    return str(path)
