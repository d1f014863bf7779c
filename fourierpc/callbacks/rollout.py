"""``RolloutCallback``: evaluate the EMA policy in simulation during training.

Every ``every_n_epochs`` training epochs (and once more when fitting ends) the callback takes
``pl_module.deployable()`` (the deployable [`Policy`][fourierpc.policy.Policy] sharing the EMA weights),
runs ``episodes_per_task`` episodes of each environment specification with
[`evaluate`][fourierpc.sim.evaluate.evaluate], and

* logs ``rollout/<task>/success``, ``rollout/<task>/length``, ``rollout/<task>/errors`` and
  ``rollout/success_mean`` (the mean of the per-task success rates; a ``ModelCheckpoint`` may monitor it
  with ``save_on_train_epoch_end=True``);
* writes the per-episode JSON of each environment (``fourierpc.rollout/1``, atomically) and a plotly
  animation of the point clouds of one episode to ``<log_dir>/rollouts/<tag>_<env>.{json,html}``;
* prints a per-task success table when fitting ends.

Under DDP rank ``r`` of ``W`` runs episodes ``r, r + W, ...`` of each environment; the records are gathered
on every rank (so every rank logs the same numbers) and only rank 0 writes files and prints. A simulator that
crashes is recorded as a failed episode with its error; an environment that cannot be built at all fails
all its episodes with the build error; training goes on in both cases.
"""

from __future__ import annotations

import math
import os
import re
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.utilities import rank_zero_info
from torch import nn

from fourierpc._io import atomic_write_text
from fourierpc.sim.evaluate import EnvBuildError, EnvSpec, evaluate, resolve_env_spec
from fourierpc.sim.results import EpisodeRecord, EvalResult, format_summary_table, summarize, write_results

__all__ = ["RolloutCallback", "save_episode_animation"]


def save_episode_animation(
    frames: Sequence[np.ndarray],
    path: str | os.PathLike[str],
    title: str = "",
    max_frames: int = 60,
) -> Path:
    """Write a plotly animation of an episode's point clouds as a self-contained HTML page.

    The page loads ``plotly.min.js`` from its own folder (written there once, atomically), so many
    animations in one folder share one copy of the library and open offline.

    Args:
        frames: Point clouds ``[N_t, 3]`` of consecutive steps.
        path: Destination ``.html`` file.
        title: Figure title.
        max_frames: At most this many frames are kept (evenly spaced, first and last included).

    Returns:
        The destination path.

    Raises:
        ValueError: If ``frames`` is empty or a frame is not ``[N, 3]``.
    """
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs

    if not frames:
        raise ValueError(f"save_episode_animation({str(path)!r}): no frames to animate")
    for i, f in enumerate(frames):
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"save_episode_animation: frame {i} has shape {tuple(f.shape)}, expected [N, 3]")
    keep = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round().astype(int))
    clips = [np.asarray(frames[i], dtype=np.float32) for i in keep]
    every = np.concatenate(clips)
    lo, hi = every.min(axis=0), every.max(axis=0)
    pad = 0.05 * float(max(hi - lo).max()) + 1e-6
    zlo, zhi = float(lo[2]), float(hi[2])

    def scatter(pts: np.ndarray) -> Any:
        return go.Scatter3d(
            x=pts[:, 0],
            y=pts[:, 1],
            z=pts[:, 2],
            mode="markers",
            marker={"size": 2, "color": pts[:, 2], "colorscale": "Viridis", "cmin": zlo, "cmax": zhi},
        )

    names = [f"step {int(i)}" for i in keep]
    fig = go.Figure(
        data=[scatter(clips[0])],
        frames=[go.Frame(data=[scatter(c)], name=n) for c, n in zip(clips, names)],
    )
    axis = {k: {"range": [float(lo[j]) - pad, float(hi[j]) + pad]} for j, k in enumerate(("xaxis", "yaxis", "zaxis"))}
    play = {"frame": {"duration": 100, "redraw": True}, "fromcurrent": True}
    fig.update_layout(
        title=title,
        scene={**axis, "aspectmode": "data"},
        updatemenus=[
            {
                "type": "buttons",
                "buttons": [
                    {"label": "Play", "method": "animate", "args": [None, play]},
                    {"label": "Pause", "method": "animate", "args": [[None], {"mode": "immediate"}]},
                ],
            }
        ],
        sliders=[
            {
                "steps": [
                    {"label": n, "method": "animate", "args": [[n], {"mode": "immediate", "frame": {"redraw": True}}]}
                    for n in names
                ]
            }
        ],
    )
    path = Path(path)
    atomic_write_text(path, fig.to_html(include_plotlyjs="directory", full_html=True))
    js = path.parent / "plotly.min.js"
    if not js.exists():
        atomic_write_text(js, get_plotlyjs())
    return path


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_") or "env"


def _gather(obj: Any) -> list[Any]:
    """All ranks' ``obj`` (a list with one entry per rank; ``[obj]`` without distributed training)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        world = torch.distributed.get_world_size()
        if world > 1:
            out: list[Any] = [None] * world
            torch.distributed.all_gather_object(out, obj)
            return out
    return [obj]


class RolloutCallback(Callback):
    """Evaluate the EMA policy in simulated environments during and after training.

    Args:
        envs: Environment specifications: names (``"precision"``) or dicts with ``name`` plus keyword
            arguments for [`make_env`][fourierpc.sim.make_env] (``{"name": "precision", "clearance": 0.003}``).
            ``None``: the tasks the datamodule trains on, from its ``eval_envs()`` (multi-task ManiSkill and
            RoboCasa configs), so that a run is evaluated on exactly what it learned.
        every_n_epochs: Evaluate after every ``n``-th training epoch (``0``: only at fit end).
        episodes_per_task: Episodes per environment specification (split across DDP ranks).
        seed: Base episode seed (episode ``i`` uses ``seed + i``: every evaluation faces the same states).
        num_workers: Worker processes per evaluation (``0``: environments in the training process).
        num_envs: Environments stepped side by side (default: see [`evaluate`][fourierpc.sim.evaluate.evaluate]).
        max_steps: Step limit per episode (default: the env's ``max_episode_steps``).
        episode_timeout: Simulator-time limit per episode in seconds.
        at_fit_end: Also evaluate when fitting ends (reusing the last evaluation if it was at the same step).
        print_table: Print the per-task success table at fit end (rank 0).
        save_json: Write the per-episode JSON of every evaluation to ``<log_dir>/rollouts/``.
        save_visual: Write a plotly animation of episode 0 of every environment to ``<log_dir>/rollouts/``.
        visual_points: Points per frame kept for the animation.
        method: ``method`` field of the JSON files (default: the module's ``method`` attribute, else a label made
            from its encoder such as ``"PointPatch+FF"``).
        obs_transform: Applied to every observation batch before the policy sees it (e.g.
            ``GaussianJitter(sigma=0.05, train_only=False)``, the paper's rollout-time noise ablation).
        progress: Show a progress bar (episodes done, running success) on rank 0 while evaluating.
        stop_on_success: End each episode at its first success (``True``), or run every episode to its step
            limit (``False``: ManiSkill's protocol, which reports ``success_once`` and ``success_at_end``;
            the table's ``at end`` column then says whether the task was still solved at the last step).

    Attributes:
        history: One entry per evaluation: ``{"tag", "epoch", "global_step", "metrics"}``.
        last_results: The [`EvalResult`][fourierpc.sim.results.EvalResult] of each environment of the last
            evaluation.
        last_files: Paths written by the last evaluation (rank 0).
        elapsed_s: Wall seconds spent in all evaluations so far (read by
            [`StageTimes`][fourierpc.callbacks.StageTimes]).
        episodes_run: Episodes evaluated so far, over all evaluations and environments.
    """

    def __init__(
        self,
        envs: Sequence[str | Mapping[str, Any]] | None = None,
        every_n_epochs: int = 10,
        episodes_per_task: int = 10,
        seed: int = 0,
        num_workers: int = 0,
        num_envs: int | None = None,
        max_steps: int | None = None,
        episode_timeout: float | None = 1200.0,
        at_fit_end: bool = True,
        print_table: bool = True,
        save_json: bool = True,
        save_visual: bool = True,
        visual_points: int = 1024,
        method: str | None = None,
        obs_transform: nn.Module | None = None,
        progress: bool = True,
        stop_on_success: bool = True,
    ) -> None:
        super().__init__()
        if envs is not None and (isinstance(envs, str | Mapping) or not envs):
            raise ValueError(f"RolloutCallback: envs must be a non-empty list of env specs (or null), got {envs!r}")
        if every_n_epochs < 0:
            raise ValueError(f"RolloutCallback: every_n_epochs must be >= 0, got {every_n_epochs}")
        if episodes_per_task < 1:
            raise ValueError(f"RolloutCallback: episodes_per_task must be >= 1, got {episodes_per_task}")
        self.envs: list[EnvSpec] = []
        self._specs: list[Any] = []
        self.labels: list[str] = []
        self._from_data = envs is None
        if envs is not None:
            self._set_envs(envs)  # validates early
        self.every_n_epochs = every_n_epochs
        self.episodes_per_task = episodes_per_task
        self.seed = seed
        self.num_workers = num_workers
        self.num_envs = num_envs
        self.max_steps = max_steps
        self.episode_timeout = episode_timeout
        self.at_fit_end = at_fit_end
        self.print_table = print_table
        self.save_json = save_json
        self.save_visual = save_visual
        self.visual_points = visual_points
        self.method = method
        self.obs_transform = obs_transform
        self.progress = progress
        self.stop_on_success = bool(stop_on_success)
        self.history: list[dict[str, Any]] = []
        self.last_results: list[EvalResult] = []
        self.last_files: list[Path] = []
        self._last_step: int | None = None
        self.elapsed_s = 0.0
        self.episodes_run = 0

    def _set_envs(self, envs: Sequence[str | Mapping[str, Any]]) -> None:
        self.envs = [dict(e) if isinstance(e, Mapping) else e for e in envs]
        self._specs = [resolve_env_spec(e) for e in self.envs]
        base = [_safe_name(self._label_of(spec, name, f)) for spec, (name, _, f) in zip(self.envs, self._specs)]
        self.labels = [b if base.count(b) == 1 else f"{b}-{i}" for i, b in enumerate(base)]

    @staticmethod
    def _label_of(spec: EnvSpec, name: str | None, factory: Any) -> str:
        """``precision``, or ``maniskill-PushCube-v1`` where a spec names a task of a multi-task simulator."""
        label = name or getattr(factory, "__name__", "env")
        if isinstance(spec, dict):
            task = spec.get("env_id") or spec.get("env_name")
            if task:
                label = f"{label}-{task}"
        return label

    # ------------------------------------------------------------------------------------------ hooks

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Match envs to the data: a spec named like the datamodule's ``env_name`` gets its ``eval_env_kwargs()``.

        So ``envs: [precision]`` evaluates at the clearance, voxel size, step limit and observation keys
        (e.g. the oracle's ``observe_target``) the demonstrations were made with; keyword arguments written in
        the spec itself win.
        """
        dm = getattr(trainer, "datamodule", None)
        if self._from_data and not self.envs:
            eval_envs = getattr(dm, "eval_envs", None)
            if not callable(eval_envs):
                raise ValueError(
                    f"RolloutCallback: envs is null, which takes the tasks from the datamodule, but "
                    f"{type(dm).__name__} has no eval_envs(); list the envs in the callback's init_args"
                )
            self._set_envs(eval_envs())
        self._warn_on_demo_seeds(dm)
        env_name = getattr(dm, "env_name", None)
        kwargs_of = getattr(dm, "eval_env_kwargs", None)
        if not env_name or not callable(kwargs_of):
            return
        for i, spec in enumerate(self.envs):
            if isinstance(spec, str) and spec == env_name:
                self.envs[i] = {"name": spec, **kwargs_of()}
            elif isinstance(spec, dict) and spec.get("name") == env_name:
                self.envs[i] = {"name": env_name, **kwargs_of(), **spec}
            else:
                continue
            self._specs[i] = resolve_env_spec(self.envs[i])

    def _warn_on_demo_seeds(self, dm: Any) -> None:
        """Warn when an evaluation episode resets with the seed of a demonstration the policy trains on."""
        demo_seeds = getattr(dm, "demo_seeds", None)
        if not callable(demo_seeds):
            return
        used = demo_seeds()
        evaluated = set(range(self.seed, self.seed + self.episodes_per_task))
        for spec in self.envs:
            task = (spec.get("env_id") or spec.get("env_name")) if isinstance(spec, dict) else None
            both = sorted(evaluated & set(used.get(str(task), ()))) if task else []
            if both:
                warnings.warn(
                    f"RolloutCallback: {len(both)} of the {self.episodes_per_task} evaluation episodes of {task} "
                    f"(seeds {self.seed}-{self.seed + self.episodes_per_task - 1}) replay demonstration seeds "
                    f"({both[0]}..{both[-1]}): they measure training states; set the callback's seed above "
                    f"{max(used[str(task)])}",
                    stacklevel=2,
                )

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Evaluate after every ``every_n_epochs``-th epoch and log the metrics."""
        if trainer.sanity_checking or self.every_n_epochs == 0:
            return
        if (trainer.current_epoch + 1) % self.every_n_epochs != 0:
            return
        metrics = self.run_evaluation(trainer, pl_module, tag=f"epoch={trainer.current_epoch:04d}")
        for key, value in metrics.items():
            pl_module.log(key, value, on_step=False, on_epoch=True, sync_dist=True)

    def on_fit_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Evaluate once more (unless the last evaluation was at this step) and print the success table."""
        if not self.at_fit_end:
            return
        if self._last_step != trainer.global_step or not self.last_results:
            metrics = self.run_evaluation(trainer, pl_module, tag="final")
            if trainer.is_global_zero:
                for logger in trainer.loggers:
                    logger.log_metrics(metrics, step=trainer.global_step)
                    logger.save()
        if self.print_table and trainer.is_global_zero:
            print(self.table())

    def state_dict(self) -> dict[str, Any]:
        """Evaluation history (saved in checkpoints)."""
        return {"history": self.history}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the evaluation history."""
        self.history = list(state_dict.get("history", []))

    # ------------------------------------------------------------------------------------- evaluation

    def table(self) -> str:
        """The per-task success table of the last evaluation (with a header line)."""
        if not self.last_results:
            return "rollout: no evaluation has run"
        last = self.history[-1] if self.history else {}
        head = (
            f"Rollout success ({last.get('tag', '?')}, step {last.get('global_step', '?')}, "
            f"{self.episodes_per_task} episodes per env)"
        )
        return head + "\n" + format_summary_table(self.last_results)

    def _policy(self, pl_module: LightningModule) -> Any:
        deployable = getattr(pl_module, "deployable", None)
        if callable(deployable):
            return deployable()
        if callable(getattr(pl_module, "select_action", None)) and callable(getattr(pl_module, "reset", None)):
            return pl_module
        raise TypeError(
            f"RolloutCallback: {type(pl_module).__name__} has no deployable() (nor reset/select_action) to evaluate"
        )

    def run_evaluation(self, trainer: Trainer, pl_module: LightningModule, tag: str) -> dict[str, float]:
        """Evaluate every environment now (all ranks must call this).

        Args:
            trainer: The trainer.
            pl_module: The module; its ``deployable()`` policy is evaluated.
            tag: Name of this evaluation in file names (``"epoch=0009"``, ``"final"``).

        Returns:
            The metrics (identical on every rank).
        """
        log_dir = trainer.log_dir  # a collective call under DDP: every rank asks
        rank, world = trainer.global_rank, trainer.world_size
        was_training = pl_module.training
        t0 = time.monotonic()
        results: list[EvalResult] = []
        try:
            policy = self._policy(pl_module)
            for spec, (name, kwargs, _factory), label in zip(self.envs, self._specs, self.labels):
                ids = list(range(rank, self.episodes_per_task, world))
                record = 0 if (rank == 0 and self.save_visual) else None
                try:
                    local = evaluate(
                        policy, spec, episode_ids=ids, seed=self.seed, num_workers=self.num_workers,
                        num_envs=self.num_envs, max_steps=self.max_steps, episode_timeout=self.episode_timeout,
                        progress=self.progress and rank == 0, record_episode=record, record_points=self.visual_points,
                        obs_transform=self.obs_transform, stop_on_success=self.stop_on_success,
                    )  # fmt: skip
                except EnvBuildError as err:
                    warnings.warn(f"RolloutCallback: env {label!r} could not be built: {err}", stacklevel=2)
                    failed = [EpisodeRecord(i, self.seed + i, False, 0, label, "", error=str(err)) for i in ids]
                    local = EvalResult(env=name or label, env_kwargs=kwargs, seed=self.seed, episodes=failed)
                gathered = _gather([r.to_dict() for r in local.episodes])
                episodes = sorted(
                    (EpisodeRecord.from_dict(d) for part in gathered for d in part), key=lambda r: r.episode
                )
                results.append(
                    EvalResult(
                        env=local.env,
                        env_kwargs=kwargs,
                        seed=self.seed,
                        episodes=episodes,
                        method=self.method or _method_of(pl_module),
                        checkpoint=_model_label(trainer),
                        extra={"tag": tag, "epoch": trainer.current_epoch, "global_step": trainer.global_step},
                        frames=local.frames,
                    )
                )
        finally:
            pl_module.train(was_training)
        metrics = self._metrics(results)
        self.elapsed_s += time.monotonic() - t0
        self.episodes_run += sum(len(r.episodes) for r in results)
        self.last_results = results
        self._last_step = trainer.global_step
        self.history.append(
            {"tag": tag, "epoch": trainer.current_epoch, "global_step": trainer.global_step, "metrics": metrics}
        )
        self.last_files = []
        if rank == 0 and log_dir is not None:
            self.last_files = self._write(Path(log_dir) / "rollouts", tag, results, trainer)
        if rank == 0:
            rank_zero_info(
                f"rollout {tag}: success_mean={metrics['rollout/success_mean']:.3f} "
                f"({time.monotonic() - t0:.1f} s)" + "".join(f"\n  wrote {p}" for p in self.last_files)
            )
        return metrics

    def _metrics(self, results: Sequence[EvalResult]) -> dict[str, float]:
        metrics: dict[str, float] = {}
        rates: list[float] = []
        for res, label in zip(results, self.labels):
            for task, stats in summarize(res.episodes)["tasks"].items():
                key = task if f"rollout/{task}/success" not in metrics else f"{task}@{label}"
                metrics[f"rollout/{key}/success"] = float(stats["success_rate"])
                if "success_at_end_rate" in stats:
                    metrics[f"rollout/{key}/success_at_end"] = float(stats["success_at_end_rate"])
                metrics[f"rollout/{key}/length"] = float(stats["mean_length"])
                metrics[f"rollout/{key}/errors"] = float(stats["errors"])
                for name, value in stats.get("median_metrics", {}).items():
                    metrics[f"rollout/{key}/median_{name}"] = float(value)
                rates.append(float(stats["success_rate"]))
        metrics["rollout/success_mean"] = float(np.mean(rates)) if rates else math.nan
        return metrics

    def _write(self, folder: Path, tag: str, results: Sequence[EvalResult], trainer: Trainer) -> list[Path]:
        written: list[Path] = []
        for res, label in zip(results, self.labels):
            stem = f"{_safe_name(tag)}_{label}"
            if self.save_json:
                written.append(write_results(res, folder / f"{stem}.json"))
            if self.save_visual and res.frames:
                ep = res.episodes[0] if res.episodes else None
                title = f"{label} {tag}" + (f": {ep.goal!r}, success={ep.success}" if ep else "")
                path = save_episode_animation(res.frames, folder / f"{stem}.html", title=title)
                written.append(path)
                for logger in trainer.loggers:
                    experiment = getattr(logger, "experiment", None)
                    if hasattr(experiment, "add_text"):
                        experiment.add_text(f"rollout/{label}/visual", str(path), trainer.global_step)
        return written


def _model_label(trainer: Trainer) -> str:
    """``<run>/checkpoints/step=N``: the evaluated model, named as its run's checkpoint of that step.

    ``fourierpc report`` groups files by checkpoint and takes the training seed from the run folder, so
    the fit-end tables of several runs (``trainer.default_root_dir`` each) can be reported together.
    """
    root = getattr(trainer, "default_root_dir", None) or getattr(trainer, "log_dir", None) or "."
    return str(Path(root).resolve() / "checkpoints" / f"step={trainer.global_step}")


def _method_of(pl_module: LightningModule) -> str | None:
    """The module's ``method`` attribute, else a label from its encoder (e.g. ``"PointPatch+FF"``)."""
    method = getattr(pl_module, "method", None)
    if isinstance(method, str):
        return method
    from fourierpc._names import method_label

    hparams = getattr(pl_module, "hparams", None) or {}
    encoder = hparams.get("encoder") if hasattr(hparams, "get") else None
    if encoder is None:
        encoder = getattr(getattr(pl_module, "model", None), "encoder", None)
    return method_label(encoder) if encoder is not None else None
