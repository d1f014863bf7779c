"""Rollout results: per-episode records, per-task summaries and the ``fourierpc.rollout/1`` JSON file.

One rollout JSON holds the episodes of one policy (``checkpoint``, ``method``) on one environment
(``env``, ``env_kwargs``) from one base ``seed``; episode ``i`` runs from seed ``seed + i``, so two policies
evaluated with the same base seed face the same initial states. ``fourierpc report`` reads these files and
groups them by method, checkpoint and training seed.

```json
{
  "schema": "fourierpc.rollout/1",
  "checkpoint": "/runs/pointpatch-ff/seed0/epoch=99.ckpt",
  "method": "PointPatch+FF",
  "env": "precision",
  "env_kwargs": {"clearance": 0.003},
  "seed": 0,
  "episodes": [
    {"episode": 0, "seed": 0, "success": true, "length": 41, "task": "precision", "goal": "insert the peg",
     "error": null, "total_reward": 1.0, "metrics": {}, "success_at_end": null}
  ],
  "summary": {"episodes": 1, "successes": 1, "success_rate": 1.0, "success_mean": 1.0, "mean_length": 41.0,
              "errors": 0, "tasks": {"precision": {"episodes": 1, "successes": 1, "success_rate": 1.0,
                                                    "mean_length": 41.0, "errors": 0}}}
}
```

A failed episode caused by the simulator (an exception, a crashed worker, the per-episode time limit) has
``success: false`` and its message in ``error``; it counts as a failure in every rate.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc._io import atomic_write_text

__all__ = [
    "SCHEMA",
    "EpisodeRecord",
    "EvalResult",
    "format_summary_table",
    "read_results",
    "summarize",
    "write_results",
]

SCHEMA = "fourierpc.rollout/1"
"""The ``schema`` value of rollout JSON files written by this version."""

_EPISODE_KEYS = ("seed", "success", "length", "task", "goal", "error")


@dataclass
class EpisodeRecord:
    """The outcome of one evaluation episode.

    Attributes:
        episode: Episode index ``i`` within the evaluation (its seed is ``base seed + i``).
        seed: The seed passed to ``env.reset``.
        success: Whether the environment reported ``info["success"]`` during the episode.
        length: Number of environment steps taken.
        task: The environment's ``task`` for this episode.
        goal: The goal text the policy was given.
        error: ``None``, or why the episode failed outside the policy's control (simulator exception,
            crashed worker, time limit).
        total_reward: Sum of the rewards of the episode.
        metrics: Continuous measures of the episode's last step that the env reports in
            ``info["metrics"]`` (e.g. the precision task's ``distance_mm`` and ``yaw_error_deg``, a ManiSkill
            task's ``object_goal_distance_mm``); empty when the env reports none.
        success_at_end: Whether ``info["success"]`` held at the episode's last step (ManiSkill's
            ``success_at_end``, where ``success`` is its ``success_once``), recorded when episodes run to
            their step limit (``stop_on_success=False``); ``None`` when the evaluation ended each episode at
            its first success (the two would agree) and in files written before it was recorded.
    """

    episode: int
    seed: int
    success: bool
    length: int
    task: str
    goal: str
    error: str | None = None
    total_reward: float = 0.0
    metrics: dict[str, float] = field(default_factory=dict)
    success_at_end: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (the keys of the ``episodes`` entries)."""
        out = asdict(self)
        out["total_reward"] = float(out["total_reward"]) if math.isfinite(out["total_reward"]) else None
        return out

    @staticmethod
    def from_dict(data: Mapping[str, Any], where: str = "episode") -> EpisodeRecord:
        """Build a record from its JSON form.

        Args:
            data: One entry of ``episodes``.
            where: Location used in error messages (e.g. ``"results.json: episodes[3]"``).

        Returns:
            The record.

        Raises:
            ValueError: If a required key is missing or has the wrong type.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
        missing = [k for k in _EPISODE_KEYS if k not in data]
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        if not isinstance(data["success"], bool):
            raise ValueError(f"{where}: 'success' must be true/false, got {data['success']!r}")
        for key in ("seed", "length"):
            if not isinstance(data[key], int) or isinstance(data[key], bool):
                raise ValueError(f"{where}: {key!r} must be an integer, got {data[key]!r}")
        if data["error"] is not None and not isinstance(data["error"], str):
            raise ValueError(f"{where}: 'error' must be a string or null, got {data['error']!r}")
        at_end = data.get("success_at_end")
        if at_end is not None and not isinstance(at_end, bool):
            raise ValueError(f"{where}: 'success_at_end' must be true/false or null, got {at_end!r}")
        reward = data.get("total_reward")
        metrics = data.get("metrics") or {}
        if not isinstance(metrics, Mapping) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in metrics.values()
        ):
            raise ValueError(f"{where}: 'metrics' must map names to numbers, got {metrics!r}")
        return EpisodeRecord(
            episode=int(data.get("episode", -1)),
            seed=int(data["seed"]),
            success=bool(data["success"]),
            length=int(data["length"]),
            task=str(data["task"]),
            goal=str(data["goal"]),
            error=data["error"],
            total_reward=float("nan") if reward is None else float(reward),
            metrics={str(k): float(v) for k, v in metrics.items()},
            success_at_end=at_end,
        )


def _task_stats(records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    n = len(records)
    successes = sum(r.success for r in records)
    names = sorted({k for r in records for k in r.metrics})
    medians = {}
    for name in names:
        vals = [r.metrics[name] for r in records if name in r.metrics and r.error is None]
        if vals:
            medians[name] = float(np.median(vals))
    out: dict[str, Any] = {
        "episodes": n,
        "successes": int(successes),
        "success_rate": successes / n if n else 0.0,
        "mean_length": float(np.mean([r.length for r in records])) if n else 0.0,
        "errors": sum(r.error is not None for r in records),
        "median_metrics": medians,
    }
    if n and all(r.success_at_end is not None for r in records):
        at_end = sum(bool(r.success_at_end) for r in records)
        out["successes_at_end"] = int(at_end)
        out["success_at_end_rate"] = at_end / n
    return out


def summarize(records: Iterable[EpisodeRecord]) -> dict[str, Any]:
    """Summarise episodes overall and per task.

    Args:
        records: Episode records (any order).

    Returns:
        ``{"episodes", "successes", "success_rate", "mean_length", "errors", "success_mean", "tasks"}``;
        ``success_rate`` is over all episodes, ``success_mean`` is the mean of the per-task success rates
        (they differ when tasks have different episode counts), ``tasks`` maps each task to its own
        ``episodes``, ``successes``, ``success_rate``, ``mean_length``, ``errors`` and ``median_metrics``
        (the median over episodes without an error of each ``EpisodeRecord.metrics`` entry); where every
        record has ``success_at_end``, also ``successes_at_end`` and ``success_at_end_rate`` (overall too).
    """
    records = list(records)
    by_task: dict[str, list[EpisodeRecord]] = {}
    for r in records:
        by_task.setdefault(r.task, []).append(r)
    tasks = {task: _task_stats(rs) for task, rs in sorted(by_task.items())}
    out = _task_stats(records)
    out["success_mean"] = float(np.mean([t["success_rate"] for t in tasks.values()])) if tasks else 0.0
    if "success_at_end_rate" in out:
        out["success_at_end_mean"] = float(np.mean([t["success_at_end_rate"] for t in tasks.values()]))
    out["tasks"] = tasks
    return out


@dataclass
class EvalResult:
    """The result of evaluating one policy on one environment specification.

    Attributes:
        env: Environment name (as given to ``make_env``, or the env's ``name`` for a factory).
        env_kwargs: Keyword arguments the environment was built with.
        seed: Base seed; episode ``i`` used seed ``seed + i``.
        episodes: Per-episode records, sorted by episode index.
        checkpoint: Checkpoint path of the policy, when known.
        method: Method label (e.g. ``"PointPatch+FF"``), when known.
        extra: Free-form metadata stored under ``"extra"`` (e.g. epoch, global step).
        frames: Recorded point clouds of one episode (``[N, 3]`` arrays per step), for visuals; never
            written to JSON.
    """

    env: str
    env_kwargs: dict[str, Any]
    seed: int
    episodes: list[EpisodeRecord]
    checkpoint: str | None = None
    method: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list, repr=False)

    @property
    def summary(self) -> dict[str, Any]:
        """Overall and per-task statistics, see [`summarize`][fourierpc.sim.results.summarize]."""
        return summarize(self.episodes)

    @property
    def success_rate(self) -> float:
        """Fraction of successful episodes."""
        return float(self.summary["success_rate"])

    def to_dict(self) -> dict[str, Any]:
        """The ``fourierpc.rollout/1`` JSON object."""
        out: dict[str, Any] = {
            "schema": SCHEMA,
            "checkpoint": self.checkpoint,
            "method": self.method,
            "env": self.env,
            "env_kwargs": _jsonable(self.env_kwargs),
            "seed": int(self.seed),
            "episodes": [r.to_dict() for r in sorted(self.episodes, key=lambda r: (r.episode, r.seed))],
            "summary": self.summary,
        }
        if self.extra:
            out["extra"] = _jsonable(self.extra)
        return out

    @staticmethod
    def from_dict(data: Mapping[str, Any], where: str = "rollout results") -> EvalResult:
        """Build a result from its JSON object, validating it.

        Args:
            data: The parsed JSON.
            where: Location used in error messages (usually the file name).

        Returns:
            The result (its summary is recomputed from the episodes).

        Raises:
            ValueError: If the schema is unknown or a required key is missing or malformed.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected a JSON object, got {type(data).__name__}")
        schema = data.get("schema")
        if schema != SCHEMA:
            raise ValueError(f"{where}: key 'schema' is {schema!r}, expected {SCHEMA!r}")
        for key in ("env", "seed", "episodes"):
            if key not in data:
                raise ValueError(f"{where}: missing key {key!r}")
        if not isinstance(data["episodes"], list):
            raise ValueError(f"{where}: key 'episodes' must be a list, got {type(data['episodes']).__name__}")
        env_kwargs = data.get("env_kwargs") or {}
        if not isinstance(env_kwargs, Mapping):
            raise ValueError(f"{where}: key 'env_kwargs' must be an object, got {type(env_kwargs).__name__}")
        episodes = [EpisodeRecord.from_dict(e, where=f"{where}: episodes[{i}]") for i, e in enumerate(data["episodes"])]
        return EvalResult(
            env=str(data["env"]),
            env_kwargs=dict(env_kwargs),
            seed=int(data["seed"]),
            episodes=episodes,
            checkpoint=data.get("checkpoint"),
            method=data.get("method"),
            extra=dict(data.get("extra") or {}),
        )


def _jsonable(value: Any) -> Any:
    """Convert numpy/torch scalars, tuples and paths into plain JSON values."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist") and callable(value.tolist):  # torch tensors
        return value.tolist()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def write_results(result: EvalResult, path: str | os.PathLike[str]) -> Path:
    """Write a rollout JSON file atomically.

    Args:
        result: The evaluation result.
        path: Destination ``.json`` file.

    Returns:
        The destination path.
    """
    return atomic_write_text(path, json.dumps(result.to_dict(), indent=2) + "\n")


def read_results(path: str | os.PathLike[str]) -> EvalResult:
    """Read and validate a rollout JSON file.

    Args:
        path: A file written by [`write_results`][fourierpc.sim.results.write_results].

    Returns:
        The result.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not valid JSON or not a ``fourierpc.rollout/1`` object (the message names the
            file and the key).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rollout results file {str(path)!r} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    return EvalResult.from_dict(data, where=str(path))


def format_summary_table(results: Sequence[EvalResult] | Mapping[str, Mapping[str, Any]]) -> str:
    """Format a per-task success table.

    Args:
        results: Evaluation results (their tasks are merged), or a precomputed ``summary["tasks"]`` mapping.

    Returns:
        A plain-text table with one row per task and a final mean row, e.g.::

            task         episodes  success  rate   mean len  errors
            precision          10        7  0.700      41.3       0
            mean (tasks)       10        7  0.700      41.3       0

        Where every episode recorded ``success_at_end``, an ``at end`` column (successes at the last step)
        and ``rate at end`` follow ``rate``. Envs that report continuous metrics (``EpisodeRecord.metrics``)
        get one ``median <name>`` column each (e.g. ``median distance_mm``, ``median yaw_error_deg`` for the
        precision task). The mean row's rates are the means of the per-task rates.
    """
    if isinstance(results, Mapping):
        tasks = dict(results)
    else:
        records = [r for res in results for r in res.episodes]
        tasks = summarize(records)["tasks"]
    metric_names = sorted({m for t in tasks.values() for m in t.get("median_metrics", {})})
    at_end = bool(tasks) and all("success_at_end_rate" in t for t in tasks.values())
    end_head = ("at end", "rate at end") if at_end else ()
    header = (
        "task",
        "episodes",
        "success",
        "rate",
        *end_head,
        "mean len",
        "errors",
        *(f"median {m}" for m in metric_names),
    )

    def ends(t: Mapping[str, Any]) -> tuple[str, ...]:
        return (str(t["successes_at_end"]), f"{t['success_at_end_rate']:.3f}") if at_end else ()

    def medians(t: Mapping[str, Any]) -> tuple[str, ...]:
        got = t.get("median_metrics", {})
        return tuple(f"{got[m]:.1f}" if m in got else "-" for m in metric_names)

    rows = [
        (
            name,
            str(t["episodes"]),
            str(t["successes"]),
            f"{t['success_rate']:.3f}",
            *ends(t),
            f"{t['mean_length']:.1f}",
            str(t["errors"]),
            *medians(t),
        )
        for name, t in tasks.items()
    ]
    if tasks:
        vals = list(tasks.values())
        rows.append(
            (
                "mean (tasks)",
                str(sum(t["episodes"] for t in vals)),
                str(sum(t["successes"] for t in vals)),
                f"{np.mean([t['success_rate'] for t in vals]):.3f}",
                *(
                    (
                        str(sum(t["successes_at_end"] for t in vals)),
                        f"{np.mean([t['success_at_end_rate'] for t in vals]):.3f}",
                    )
                    if at_end
                    else ()
                ),
                f"{np.mean([t['mean_length'] for t in vals]):.1f}",
                str(sum(t["errors"] for t in vals)),
                *("" for _ in metric_names),
            )
        )
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = []
    for row in [header, *rows]:
        cells = [row[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(row[1:], widths[1:])]
        lines.append("  ".join(cells))
    return "\n".join(lines)
