"""Success-at-tolerance curves: the fraction of episodes that end within ``d`` millimetres of the goal.

A success flag says whether a policy got *under* the task's tolerance; the final distance says by how
much it missed. Rollout files store each episode's last-step ``metrics`` (the precision task's
``distance_mm``, a ManiSkill task's ``object_goal_distance_mm``); this module turns them into curves
``fraction(d) = #{episodes with distance <= d} / #episodes`` for ``d`` from 0 to 30 mm, one per method and
task, and draws Fourier-feature variants beside their baselines (same colour, dashed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["DEFAULT_THRESHOLDS_MM", "collect_metric", "distance_metric", "tolerance_curves", "tolerance_figure"]

DEFAULT_THRESHOLDS_MM = np.arange(0.0, 30.5, 0.5)
"""Tolerances (mm) of the curves: 0 to 30 mm in 0.5 mm steps."""


def distance_metric(docs: Sequence[Mapping[str, Any]]) -> str | None:
    """The distance metric the documents' episodes carry: the first name ending in ``_mm``, sorted.

    Args:
        docs: Rollout documents (``fourierpc.rollout/1``).

    Returns:
        The metric name, or ``None`` when no episode has one.
    """
    names = sorted({k for d in docs for ep in d.get("episodes", []) for k in (ep.get("metrics") or {})})
    return next((n for n in names if n.endswith("_mm")), None)


def collect_metric(
    docs: Sequence[Mapping[str, Any]], metric: str, errors: str = "drop"
) -> dict[str, dict[str, np.ndarray]]:
    """Per-episode values of one metric, grouped by method and task.

    Args:
        docs: Rollout documents (each with ``method`` and ``episodes``).
        metric: Metric name (a key of the episodes' ``metrics``).
        errors: ``"drop"`` leaves out episodes with an ``error``; ``"inf"`` counts them as infinitely far.

    Returns:
        ``values[method][task]``: float64 arrays (episodes without the metric are left out).

    Raises:
        ValueError: On an unknown ``errors`` mode.
    """
    if errors not in ("drop", "inf"):
        raise ValueError(f"collect_metric: errors must be 'drop' or 'inf', got {errors!r}")
    out: dict[str, dict[str, list[float]]] = {}
    for doc in docs:
        method = str(doc.get("method") or "policy")
        for ep in doc.get("episodes", []):
            task = ep.get("task") or doc.get("env") or "task"
            if ep.get("error"):
                if errors == "inf":
                    out.setdefault(method, {}).setdefault(task, []).append(float("inf"))
                continue
            value = (ep.get("metrics") or {}).get(metric)
            if value is not None:
                out.setdefault(method, {}).setdefault(task, []).append(float(value))
    return {m: {t: np.asarray(v, dtype=np.float64) for t, v in tasks.items()} for m, tasks in out.items()}


def tolerance_curves(
    values: Mapping[str, Mapping[str, np.ndarray]], thresholds: Sequence[float] | np.ndarray = DEFAULT_THRESHOLDS_MM
) -> dict[str, dict[str, np.ndarray]]:
    """Fraction of episodes within each tolerance.

    Args:
        values: From [`collect_metric`][fourierpc.analysis.tolerance.collect_metric].
        thresholds: Tolerances, in the metric's unit.

    Returns:
        ``curves[method][task]``: ``[len(thresholds)]`` fractions in ``[0, 1]`` (non-decreasing).

    Example:
        >>> import numpy as np
        >>> curves = tolerance_curves({"A": {"t": np.array([0.5, 2.0, 9.0, 40.0])}}, [0, 1, 10])
        >>> curves.get("A").get("t")
        array([0.  , 0.25, 0.75])
    """
    thr = np.asarray(thresholds, dtype=np.float64)
    out: dict[str, dict[str, np.ndarray]] = {}
    for method, tasks in values.items():
        for task, v in tasks.items():
            v = np.asarray(v, dtype=np.float64)
            frac = (v[None, :] <= thr[:, None]).mean(axis=1) if v.size else np.full(thr.shape, np.nan)
            out.setdefault(method, {})[task] = frac
    return out


def tolerance_figure(
    curves: Mapping[str, Mapping[str, np.ndarray]],
    thresholds: Sequence[float] | np.ndarray = DEFAULT_THRESHOLDS_MM,
    pairs: Mapping[str, str] | None = None,
    metric: str = "distance_mm",
) -> Any:
    """Plotly figure of the curves: one panel per task, one line per method.

    Args:
        curves: From [`tolerance_curves`][fourierpc.analysis.tolerance.tolerance_curves].
        thresholds: The tolerances the curves were computed at.
        pairs: ``{ff_method: baseline}``: an FF variant is drawn dashed in its baseline's colour.
        metric: Metric name, for the axis title.

    Returns:
        A ``plotly.graph_objects.Figure``.
    """
    import plotly.graph_objects as go
    from plotly.colors import qualitative
    from plotly.subplots import make_subplots

    pairs = dict(pairs or {})
    tasks = sorted({t for m in curves.values() for t in m})
    methods = list(curves)
    bases = [m for m in methods if m not in pairs]
    colour = {m: qualitative.Plotly[i % len(qualitative.Plotly)] for i, m in enumerate(bases)}
    for ff, base in pairs.items():
        colour[ff] = colour.get(base, qualitative.Plotly[len(colour) % len(qualitative.Plotly)])
    fig = make_subplots(rows=1, cols=max(1, len(tasks)), subplot_titles=tasks, shared_yaxes=True)
    x = np.asarray(thresholds, dtype=np.float64).tolist()
    for col, task in enumerate(tasks, start=1):
        for m in methods:
            if task not in curves[m]:
                continue
            fig.add_trace(
                go.Scatter(
                    x=x,
                    y=curves[m][task].tolist(),
                    name=m,
                    legendgroup=m,
                    showlegend=col == 1,
                    line=dict(color=colour.get(m), dash="dash" if m in pairs else "solid", shape="hv"),
                ),
                1,
                col,
            )
        fig.update_xaxes(title_text=f"tolerance d ({metric.removesuffix('_mm')}, mm)", row=1, col=col)
    fig.update_yaxes(title_text="fraction of episodes within d", range=[0, 1.02], row=1, col=1)
    fig.update_layout(template="plotly_white", legend=dict(orientation="h", y=1.15), height=420)
    return fig
