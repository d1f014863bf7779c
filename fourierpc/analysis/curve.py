"""Learning curves from ``fourierpc rollout`` JSON files: success and final distance against optimiser step.

A change to a recipe is judged by its learning curve, not by one end point. The files of each checkpoint
(one per task, per training seed) are grouped by the checkpoint's optimiser step, and every step becomes one
[`Report`][fourierpc.analysis.report.Report] (bootstrap IQM with its 95 % interval over seeds and episodes,
per task and over the tasks), so a point of the curve is exactly what ``fourierpc report`` says for that
step's files.

The step of a file is its ``extra.global_step`` (written by the fit-end rollouts of ``RolloutCallback``), else
the ``step=N`` of its checkpoint's file name (Lightning's ``epoch=E-step=N.ckpt``, which ``fourierpc rollout``
writes into the file). ``fourierpc report --curve`` writes the figure and tables.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from fourierpc._io import atomic_write_text
from fourierpc.analysis.report import OVERALL, Report, build_report

__all__ = ["LearningCurve", "build_curve", "checkpoint_step", "write_curve"]

_STEP_IN_NAME = re.compile(r"(?:^|[^a-z])step[=_\-]?(\d+)", re.IGNORECASE)


def checkpoint_step(doc: Mapping[str, Any]) -> int:
    """The optimiser step of the checkpoint a rollout file evaluated.

    Args:
        doc: A rollout document (from [`load_rollout`][fourierpc.analysis.report.load_rollout]).

    Returns:
        ``extra.global_step`` when the file has it, else the ``step=N`` of the checkpoint's file name.

    Raises:
        ValueError: Naming the file when neither is there.
    """
    extra = doc.get("extra")
    if isinstance(extra, Mapping) and isinstance(extra.get("global_step"), int) and extra["global_step"] >= 0:
        return int(extra["global_step"])
    m = _STEP_IN_NAME.search(PurePath(str(doc.get("checkpoint", ""))).name)
    if m is None:
        where = doc.get("_path", "a rollout document")
        raise ValueError(
            f"{where}: cannot tell the optimiser step: no 'extra.global_step' and no 'step=N' in the checkpoint "
            f"name {doc.get('checkpoint')!r}"
        )
    return int(m.group(1))


@dataclass
class LearningCurve:
    """One [`Report`][fourierpc.analysis.report.Report] per optimiser step.

    Attributes:
        steps: The steps, ascending.
        reports: ``reports[step]``: the report of that step's files.
        methods: Every method, each baseline followed by its Fourier-feature variant.
        tasks: Every task (the "Overall" row is separate).
        pairs: FF variant -> baseline, over all steps.
        n_boot: Simulated experiments per cell.
    """

    steps: list[int]
    reports: dict[int, Report]
    methods: list[str]
    tasks: list[str]
    pairs: dict[str, str]
    n_boot: int

    def _cell(self, step: int, method: str, task: str) -> str:
        r = self.reports[step].cells.get(method, {}).get(task)
        if r is None:
            return "-"
        text = f"{100 * r.iqm:.1f} [{100 * r.low:.1f}, {100 * r.high:.1f}]"
        return text if task != OVERALL else text + f" ({r.n_seeds} seed{'s' if r.n_seeds != 1 else ''})"

    def median_distance(self, step: int, method: str, task: str) -> float | None:
        """Median final distance of one (step, method, task), ``None`` without a distance metric.

        Args:
            step: Optimiser step.
            method: Method name.
            task: Task name.

        Returns:
            The median in the metric's unit.
        """
        v = self.reports[step].distances.get(method, {}).get(task)
        return None if v is None or not len(v) else float(np.median(v))

    @property
    def metric(self) -> str | None:
        """The episodes' distance metric (the first step's that has one)."""
        return next((r.metric for r in self.reports.values() if r.metric), None)

    def to_markdown(self) -> str:
        """Tables: overall success per step and method, success per task, and the median final distance."""
        head = "| step | " + " | ".join(self.methods) + " |\n|---|" + "---|" * len(self.methods)
        overall = [head] + [
            f"| {s:,} | " + " | ".join(self._cell(s, m, OVERALL) for m in self.methods) + " |" for s in self.steps
        ]
        text = "Success over the tasks (%), IQM [95 % interval]:\n\n" + "\n".join(overall) + "\n"
        head_t = "| task | step | " + " | ".join(self.methods) + " |\n|---|---|" + "---|" * len(self.methods)
        rows = [head_t]
        for t in self.tasks:
            rows += [
                f"| {t} | {s:,} | " + " | ".join(self._cell(s, m, t) for m in self.methods) + " |" for s in self.steps
            ]
        text += "\nSuccess per task (%):\n\n" + "\n".join(rows) + "\n"
        if self.metric:
            rows = [head_t]
            for t in self.tasks:
                for s in self.steps:
                    vals = [self.median_distance(s, m, t) for m in self.methods]
                    rows.append(f"| {t} | {s:,} | " + " | ".join("-" if v is None else f"{v:.1f}" for v in vals) + " |")
            text += f"\nMedian final {self.metric} over all episodes:\n\n" + "\n".join(rows) + "\n"
        return text + (
            f"\nSuccess: interquartile mean and 95 % interval over {self.n_boot:,} bootstrap experiments per "
            "step (seeds resampled, then episodes), from the training seeds that have a checkpoint at that step.\n"
        )

    def figure(self) -> Any:
        """Plotly figure: success (IQM with its 95 % interval) against step, one panel per task and overall.

        With a distance metric a second row shows the median final distance per task. FF variants are dashed
        in their baseline's colour.

        Returns:
            The figure.
        """
        import plotly.graph_objects as go
        from plotly.colors import qualitative
        from plotly.subplots import make_subplots

        panels = [*self.tasks, OVERALL]
        metric = self.metric
        rows = 2 if metric else 1
        fig = make_subplots(
            rows=rows,
            cols=len(panels),
            subplot_titles=panels + (self.tasks if metric else []),
            specs=[[{}] * len(panels)] + ([[{}] * len(self.tasks) + [None]] if metric else []),
            shared_xaxes=True,
            vertical_spacing=0.14,
        )
        palette = qualitative.Plotly
        bases = [m for m in self.methods if m not in self.pairs]
        colour = {m: palette[i % len(palette)] for i, m in enumerate(bases)}
        for ff, base in self.pairs.items():
            colour[ff] = colour.get(base, palette[len(colour) % len(palette)])
        for m in self.methods:
            line = dict(color=colour.get(m), dash="dash" if m in self.pairs else "solid")
            for col, task in enumerate(panels, start=1):
                pts = [(s, self.reports[s].cells.get(m, {}).get(task)) for s in self.steps]
                pts = [(s, r) for s, r in pts if r is not None]
                if not pts:
                    continue
                fig.add_trace(
                    go.Scatter(
                        x=[s for s, _ in pts],
                        y=[100 * r.iqm for _, r in pts],
                        error_y=dict(
                            type="data",
                            symmetric=False,
                            array=[100 * (r.high - r.iqm) for _, r in pts],
                            arrayminus=[100 * (r.iqm - r.low) for _, r in pts],
                            thickness=1,
                        ),
                        mode="lines+markers",
                        name=m,
                        legendgroup=m,
                        showlegend=col == 1,
                        line=line,
                    ),
                    row=1,
                    col=col,
                )
                if metric and task != OVERALL:
                    d = [(s, self.median_distance(s, m, task)) for s in self.steps]
                    d = [(s, v) for s, v in d if v is not None]
                    fig.add_trace(
                        go.Scatter(
                            x=[s for s, _ in d],
                            y=[v for _, v in d],
                            mode="lines+markers",
                            name=m,
                            legendgroup=m,
                            showlegend=False,
                            line=line,
                        ),
                        row=2,
                        col=col,
                    )
        fig.update_yaxes(title_text="success (%)", row=1, col=1)
        if metric:
            fig.update_yaxes(title_text=f"median {metric}", row=2, col=1)
        for col in range(1, len(panels) + 1):
            fig.update_xaxes(title_text="optimiser step", row=rows if col <= len(self.tasks) else 1, col=col)
        fig.update_layout(template="plotly_white", legend=dict(orientation="h", y=-0.18), height=300 * rows + 120)
        return fig

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form: every step's report (see [`Report.to_dict`][fourierpc.analysis.report.Report.to_dict])."""
        return {
            "schema": "fourierpc.curve/1",
            "n_boot": self.n_boot,
            "steps": self.steps,
            "methods": self.methods,
            "tasks": self.tasks,
            "pairs": self.pairs,
            "reports": {str(s): self.reports[s].to_dict() for s in self.steps},
        }


def build_curve(
    docs: Sequence[Mapping[str, Any]],
    n_boot: int = 10_000,
    seed: int = 0,
    pairs: Mapping[str, str] | None = None,
    errors: str = "fail",
) -> LearningCurve:
    """Group rollout documents by optimiser step and bootstrap each step.

    Args:
        docs: Documents from [`load_rollout`][fourierpc.analysis.report.load_rollout].
        n_boot: Simulated experiments per cell.
        seed: Random seed (the same for every step).
        pairs: Extra ``{ff_method: baseline}`` pairs; a pair is applied at the steps where both are present.
        errors: See [`collect_success`][fourierpc.analysis.report.collect_success].

    Returns:
        The [`LearningCurve`][fourierpc.analysis.curve.LearningCurve].

    Raises:
        ValueError: When ``docs`` is empty or a file's step cannot be told (naming the file).
    """
    if not docs:
        raise ValueError("build_curve: no rollout results given")
    by_step: dict[int, list[Mapping[str, Any]]] = {}
    for doc in docs:
        by_step.setdefault(checkpoint_step(doc), []).append(doc)
    reports: dict[int, Report] = {}
    for step in sorted(by_step):
        present = {d["method"] for d in by_step[step]}
        step_pairs = {ff: b for ff, b in (pairs or {}).items() if ff in present and b in present}
        reports[step] = build_report(by_step[step], n_boot=n_boot, seed=seed, pairs=step_pairs, errors=errors)
    all_pairs: dict[str, str] = {}
    for r in reports.values():
        all_pairs.update(r.pairs)
    methods: list[str] = []
    for m in dict.fromkeys(d["method"] for d in docs):
        if m in methods or (m in all_pairs and all_pairs[m] in methods):
            continue
        if m in all_pairs:  # an FF variant first met before its baseline: the baseline goes first
            methods.append(all_pairs[m])
        methods.append(m)
        methods += [ff for ff, base in all_pairs.items() if base == m and ff not in methods]
    methods = list(dict.fromkeys(methods))
    tasks = list(dict.fromkeys(t for s in sorted(reports) for t in reports[s].tasks))
    return LearningCurve(
        steps=sorted(reports), reports=reports, methods=methods, tasks=tasks, pairs=all_pairs, n_boot=n_boot
    )


def write_curve(
    curve: LearningCurve, out_dir: str | Path, name: str = "curve", include_plotlyjs: bool | str = True
) -> dict[str, Path]:
    """Write ``NAME.md`` (the tables), ``NAME.html`` (the figure) and ``NAME.json`` atomically.

    Args:
        curve: The curve.
        out_dir: Output folder (created if missing).
        name: File stem.
        include_plotlyjs: ``True`` embeds plotly.js (works offline); ``"cdn"`` links it.

    Returns:
        Paths by kind (``"markdown"``, ``"html"``, ``"json"``).
    """
    out_dir = Path(out_dir)
    return {
        "markdown": atomic_write_text(out_dir / f"{name}.md", curve.to_markdown()),
        "html": atomic_write_text(out_dir / f"{name}.html", curve.figure().to_html(include_plotlyjs=include_plotlyjs)),
        "json": atomic_write_text(out_dir / f"{name}.json", json.dumps(curve.to_dict(), indent=1) + "\n"),
    }
