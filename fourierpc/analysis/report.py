"""Paper-style result tables and bar charts from ``fourierpc rollout`` JSON files.

Grouping rules:

* **Method**: the file's ``method``.
* **Task**: each episode's ``task`` (so multi-task evaluations split per task), else the file's ``env``.
* **Training seed**: the file's ``train_seed`` when present; otherwise the checkpoint's *run folder*, the
  folder holding the checkpoint file, or the one above it when that folder is named ``checkpoints``
  (Lightning's ``<run>/checkpoints/epoch=...ckpt`` layout). Two files are the same seed exactly when they
  name the same run folder. The label shown is the number in a ``seed<N>`` / ``seed_<N>`` / ``seed=<N>``
  folder name when there is one, else the folder name.
* **Checkpoint**: the file's ``checkpoint`` path; episodes of all files of the same checkpoint and task are
  pooled.

Each (method, task) becomes a ``[seeds, checkpoints, episodes]`` success array (``NaN``-padded where
counts differ) for [`bootstrap`][fourierpc.analysis.stats.bootstrap]; the "Overall" row is
[`aggregate_bootstrap`][fourierpc.analysis.stats.aggregate_bootstrap] over the method's tasks.

**Fourier-feature variants** are methods whose name ends in ``+FF``, ``-FF``, ``_FF``, `` FF`` or
``Fourier`` (any case); the baseline is the same name without that suffix, when such a method is present
(or as given by ``pairs``). A cell is **bold** when a pair's 95 % intervals do not overlap; the better
of the two is bold. FF variants are hatched in the bar chart and share their baseline's colour.
"""

from __future__ import annotations

import html
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from fourierpc._io import atomic_write_text
from fourierpc.analysis.stats import BootstrapResult, aggregate_bootstrap, bootstrap, significance

__all__ = [
    "ROLLOUT_SCHEMA",
    "Report",
    "baseline_of",
    "build_report",
    "collect_success",
    "find_rollout_files",
    "load_rollout",
    "training_seed",
    "write_report",
]

ROLLOUT_SCHEMA = "fourierpc.rollout/1"
"""The ``schema`` of rollout JSON files that ``report`` reads."""

OVERALL = "Overall"

_FF_SUFFIX = re.compile(r"(?:\s*[+_\-/]\s*|\s+)(?:ff|fourier(?:[\s_-]?features)?)\s*$", re.IGNORECASE)
_SEED_IN_NAME = re.compile(r"seed[_=\-]?(\d+)", re.IGNORECASE)


def baseline_of(method: str) -> str | None:
    """Name of the baseline a Fourier-feature variant is compared with.

    Args:
        method: A method name, e.g. ``"PointPatch + FF"``.

    Returns:
        The name without the FF suffix (``"PointPatch"``), or ``None`` when ``method`` is not an FF variant.
    """
    m = _FF_SUFFIX.search(method)
    if m is None or m.start() == 0:
        return None
    return method[: m.start()].strip()


def load_rollout(path: str | Path) -> dict[str, Any]:
    """Read and validate one ``fourierpc rollout`` JSON file.

    Args:
        path: The file.

    Returns:
        The parsed document.

    Raises:
        ValueError: Naming the file and key when the schema, ``method``, ``checkpoint`` or an episode's
            ``success`` / ``task`` is missing or malformed.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(doc, dict) or doc.get("schema") != ROLLOUT_SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{path}: key 'schema' is {got!r}, expected {ROLLOUT_SCHEMA!r}")
    for key in ("method", "checkpoint"):
        if not isinstance(doc.get(key), str) or not doc[key]:
            raise ValueError(f"{path}: key {key!r} must be a non-empty string, got {doc.get(key)!r}")
    if "train_seed" in doc and doc["train_seed"] is not None:
        if not isinstance(doc["train_seed"], int) or isinstance(doc["train_seed"], bool):
            raise ValueError(f"{path}: key 'train_seed' must be an integer, got {doc['train_seed']!r}")
    episodes = doc.get("episodes")
    if not isinstance(episodes, list):
        raise ValueError(f"{path}: key 'episodes' must be a list, got {type(episodes).__name__}")
    for i, ep in enumerate(episodes):
        if not isinstance(ep, dict) or not isinstance(ep.get("success"), bool):
            raise ValueError(f"{path}: episodes[{i}]['success'] must be true/false")
        if "task" in ep and ep["task"] is not None and not isinstance(ep["task"], str):
            raise ValueError(f"{path}: episodes[{i}]['task'] must be a string")
    doc["_path"] = str(path)
    return doc


def training_seed(doc: Mapping[str, Any]) -> tuple[str, str]:
    """The training seed of a rollout file (see the module rules).

    Args:
        doc: A rollout document.

    Returns:
        ``(key, label)``: the grouping key and a short label.
    """
    if doc.get("train_seed") is not None:
        return f"train_seed={doc['train_seed']}", str(doc["train_seed"])
    run = PurePath(doc["checkpoint"]).parent
    if run.name == "checkpoints":
        run = run.parent
    m = _SEED_IN_NAME.search(run.name)
    return f"run={run}", (m.group(1) if m else run.name or str(run))


def find_rollout_files(paths: Iterable[str | Path]) -> list[Path]:
    """Expand files and folders into rollout JSON files.

    A folder contributes every ``*.json`` below it whose ``schema`` is the rollout schema (other JSON,
    such as spectra or reports, is skipped); a named file must exist.

    Args:
        paths: Files or folders.

    Returns:
        Sorted unique files.
    """
    out: set[Path] = set()
    for p in map(Path, paths):
        if p.is_dir():
            for f in p.rglob("*.json"):
                try:
                    schema = json.loads(f.read_text()).get("schema")
                except (json.JSONDecodeError, AttributeError, UnicodeDecodeError):
                    continue
                if schema == ROLLOUT_SCHEMA:
                    out.add(f)
        elif p.is_file():
            out.add(p)
        else:
            raise FileNotFoundError(f"rollout results {p} do not exist")
    return sorted(out)


@dataclass
class _Cell:
    seeds: dict[str, dict[str, list[float]]] = field(default_factory=dict)  # seed -> checkpoint -> outcomes
    labels: dict[str, str] = field(default_factory=dict)


def collect_success(
    docs: Sequence[Mapping[str, Any]], errors: str = "fail"
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, list[str]]]]:
    """Group rollout documents into success arrays.

    Args:
        docs: Documents from [`load_rollout`][fourierpc.analysis.report.load_rollout].
        errors: ``"fail"`` counts an episode with an ``error`` as a failure whatever its ``success`` (as the
            rollout summaries do); ``"drop"`` leaves it out.

    Returns:
        ``(success, seeds)``: ``success[method][task]`` is ``[seeds, checkpoints, episodes]`` (``NaN``-padded)
        and ``seeds[method][task]`` the seed labels in row order.
    """
    if errors not in ("fail", "drop"):
        raise ValueError(f"collect_success: errors must be 'fail' or 'drop', got {errors!r}")
    cells: dict[str, dict[str, _Cell]] = {}
    for doc in docs:
        key, label = training_seed(doc)
        for ep in doc["episodes"]:
            if errors == "drop" and ep.get("error"):
                continue
            task = ep.get("task") or doc.get("env") or "task"
            cell = cells.setdefault(doc["method"], {}).setdefault(task, _Cell())
            cell.labels[key] = label
            ok = bool(ep["success"]) and not ep.get("error")
            cell.seeds.setdefault(key, {}).setdefault(doc["checkpoint"], []).append(float(ok))
    success: dict[str, dict[str, np.ndarray]] = {}
    seeds: dict[str, dict[str, list[str]]] = {}
    for method, tasks in cells.items():
        for task, cell in tasks.items():
            keys = sorted(cell.seeds)
            n_ckpt = max(len(c) for c in cell.seeds.values())
            n_ep = max(len(v) for c in cell.seeds.values() for v in c.values())
            arr = np.full((len(keys), n_ckpt, n_ep), np.nan)
            for i, k in enumerate(keys):
                for j, ckpt in enumerate(sorted(cell.seeds[k])):
                    v = cell.seeds[k][ckpt]
                    arr[i, j, : len(v)] = v
            success.setdefault(method, {})[task] = arr
            seeds.setdefault(method, {})[task] = [cell.labels[k] for k in keys]
    return success, seeds


@dataclass
class Report:
    """Bootstrap results of methods on tasks, with significance flags.

    Attributes:
        methods: Column order (each baseline followed by its FF variant).
        tasks: Row order (the "Overall" row is separate).
        cells: ``cells[method][task]`` results; ``cells[method]["Overall"]`` the cross-task aggregate.
        bold: ``bold[method][task]`` whether the cell is significantly better than its pair partner.
        pairs: FF variant -> baseline.
        seeds: ``seeds[method][task]`` training-seed labels.
        n_boot: Simulated experiments per cell.
        metric: The episodes' distance metric (e.g. ``"distance_mm"``), ``None`` when they carry none.
        distances: ``distances[method][task]``: final distances of the episodes (the metric's values), for
            the success-at-tolerance curves and the median table.
    """

    methods: list[str]
    tasks: list[str]
    cells: dict[str, dict[str, BootstrapResult]]
    bold: dict[str, dict[str, bool]]
    pairs: dict[str, str]
    seeds: dict[str, dict[str, list[str]]]
    n_boot: int
    metric: str | None = None
    distances: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def _text(self, method: str, task: str, fmt: str) -> str:
        r = self.cells.get(method, {}).get(task)
        if r is None:
            return "-"
        text = f"{100 * r.iqm:.1f} ± {100 * r.half_width:.1f}"
        if self.bold.get(method, {}).get(task):
            return f"**{text}**" if fmt == "md" else f"<b>{text}</b>"
        return text

    @property
    def note(self) -> str:
        """The footnote explaining the numbers."""
        return (
            f"Success rate (%): interquartile mean ± half-width of the 95 % interval over {self.n_boot:,} "
            "bootstrap experiments (seeds resampled, then episodes per checkpoint, best checkpoint per seed). "
            "Bold: the 95 % intervals of a method and its Fourier-feature counterpart do not overlap."
        )

    def to_markdown(self) -> str:
        """The table as GitHub Markdown (tasks as rows, methods as columns, like the paper).

        When the episodes carry a distance metric a second table follows: the median final distance with
        its interquartile range per method and task.
        """
        lines = ["| Task | " + " | ".join(self.methods) + " |", "|---|" + "---|" * len(self.methods)]
        for task in [*self.tasks, OVERALL]:
            name = f"**{task}**" if task == OVERALL else task
            lines.append(f"| {name} | " + " | ".join(self._text(m, task, "md") for m in self.methods) + " |")
        text = "\n".join(lines) + f"\n\n{self.note}\n"
        if self.metric and self.distances:
            rows = [
                f"\n| Task | {' | '.join(self.methods)} |",
                "|---|" + "---|" * len(self.methods),
            ]
            for task in self.tasks:
                cells = []
                for m in self.methods:
                    v = self.distances.get(m, {}).get(task)
                    if v is None or not len(v):
                        cells.append("-")
                        continue
                    q1, med, q3 = np.percentile(v, [25, 50, 75])
                    cells.append(f"{med:.1f} [{q1:.1f}, {q3:.1f}]")
                rows.append(f"| {task} | " + " | ".join(cells) + " |")
            text += "\n".join(rows) + f"\n\nMedian final {self.metric} [interquartile range] over all episodes.\n"
        return text

    def tolerance_figure(self) -> Any:
        """Success-at-tolerance curves (fraction of episodes within ``d`` mm), FF variants dashed.

        Returns:
            A plotly figure, or ``None`` when the episodes carry no distance metric.
        """
        if not self.metric or not self.distances:
            return None
        from fourierpc.analysis.tolerance import DEFAULT_THRESHOLDS_MM, tolerance_curves, tolerance_figure

        curves = tolerance_curves(self.distances, DEFAULT_THRESHOLDS_MM)
        ordered = {m: curves[m] for m in self.methods if m in curves}
        return tolerance_figure(ordered, DEFAULT_THRESHOLDS_MM, pairs=self.pairs, metric=self.metric)

    def to_html_table(self) -> str:
        """The table as an HTML ``<table>``."""
        esc = html.escape
        head = "".join(f"<th>{esc(m)}</th>" for m in self.methods)
        rows = []
        for task in [*self.tasks, OVERALL]:
            cells = "".join(f"<td>{self._text(m, task, 'html')}</td>" for m in self.methods)
            name = f"<b>{esc(task)}</b>" if task == OVERALL else esc(task)
            rows.append(f"<tr><th>{name}</th>{cells}</tr>")
        return f'<table class="fourierpc-report"><tr><th>Task</th>{head}</tr>{"".join(rows)}</table>'

    def figure(self) -> Any:
        """Plotly grouped bar chart (IQM with 95 % error bars; FF variants hatched, in their baseline's colour)."""
        import plotly.graph_objects as go
        from plotly.colors import qualitative

        palette = qualitative.Plotly
        bases = [m for m in self.methods if m not in self.pairs]
        colour = {m: palette[i % len(palette)] for i, m in enumerate(bases)}
        for ff, base in self.pairs.items():
            colour[ff] = colour.get(base, palette[len(colour) % len(palette)])
        x = [*self.tasks, OVERALL]
        fig = go.Figure()
        for m in self.methods:
            res = [self.cells.get(m, {}).get(t) for t in x]
            y = [100 * r.iqm if r else None for r in res]
            fig.add_trace(
                go.Bar(
                    name=m,
                    x=x,
                    y=y,
                    error_y=dict(
                        type="data",
                        symmetric=False,
                        array=[100 * (r.high - r.iqm) if r else None for r in res],
                        arrayminus=[100 * (r.iqm - r.low) if r else None for r in res],
                    ),
                    marker=dict(
                        color=colour.get(m),
                        pattern=dict(shape="/" if m in self.pairs else "", fgcolor="white"),
                        line=dict(color="black", width=0.5),
                    ),
                )
            )
        fig.update_layout(
            barmode="group",
            yaxis_title="success rate (%)",
            template="plotly_white",
            legend=dict(orientation="h", y=1.12),
        )
        return fig

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (every number of every cell)."""
        return {
            "schema": "fourierpc.report/1",
            "n_boot": self.n_boot,
            "methods": self.methods,
            "tasks": self.tasks,
            "pairs": self.pairs,
            "cells": {
                m: {t: {**r.to_dict(), "bold": bool(self.bold.get(m, {}).get(t))} for t, r in tasks.items()}
                for m, tasks in self.cells.items()
            },
            "seeds": self.seeds,
            "metric": self.metric,
            "distances": {
                m: {t: [float(x) for x in v] for t, v in tasks.items()} for m, tasks in self.distances.items()
            },
        }


def _order_methods(methods: Sequence[str], pairs: Mapping[str, str]) -> list[str]:
    order: list[str] = []
    for m in methods:
        if m in pairs and pairs[m] in methods:
            continue  # placed after its baseline
        order.append(m)
        order += [ff for ff, base in pairs.items() if base == m and ff in methods]
    return order


def _natural_key(text: str) -> list[Any]:
    """Sort key that orders numbers by value ("clearance 4 mm" before "clearance 16 mm")."""
    return [int(part) if i % 2 else part for i, part in enumerate(re.split(r"(\d+)", text))]


def build_report(
    docs: Sequence[Mapping[str, Any]],
    n_boot: int = 50_000,
    seed: int = 0,
    pairs: Mapping[str, str] | None = None,
    errors: str = "fail",
) -> Report:
    """Bootstrap every (method, task) of rollout documents and flag significant pairs.

    Args:
        docs: Documents from [`load_rollout`][fourierpc.analysis.report.load_rollout].
        n_boot: Simulated experiments per cell.
        seed: Random seed.
        pairs: Extra or overriding ``{ff_method: baseline_method}`` pairs (names are matched exactly).
        errors: See [`collect_success`][fourierpc.analysis.report.collect_success].

    Returns:
        The [`Report`][fourierpc.analysis.report.Report].
    """
    if not docs:
        raise ValueError("build_report: no rollout results given")
    success, seeds = collect_success(docs, errors=errors)
    methods = list(dict.fromkeys(d["method"] for d in docs if d["method"] in success))
    tasks = sorted({t for m in success.values() for t in m}, key=_natural_key)
    by_lower = {m.lower(): m for m in methods}
    found: dict[str, str] = {}
    for m in methods:
        base = baseline_of(m)
        if base is not None and base.lower() in by_lower and by_lower[base.lower()] != m:
            found[m] = by_lower[base.lower()]
    for ff, base in (pairs or {}).items():
        for name in (ff, base):
            if name not in methods:
                raise ValueError(f"build_report: pair {ff!r}={base!r} names {name!r}, not among methods {methods}")
        found[ff] = base
    cells: dict[str, dict[str, BootstrapResult]] = {}
    for m in methods:
        cells[m] = {t: bootstrap(x, n_boot=n_boot, seed=seed) for t, x in success[m].items()}
        ordered = [success[m][t] for t in tasks if t in success[m]]
        cells[m][OVERALL] = aggregate_bootstrap(ordered, n_boot=n_boot, seed=seed)
    bold: dict[str, dict[str, bool]] = {m: {} for m in methods}
    for ff, base in found.items():
        common = [t for t in tasks if t in cells[ff] and t in cells[base]]
        if set(success[ff]) == set(success[base]):
            common.append(OVERALL)
        for t in common:
            s = significance(cells[ff][t], cells[base][t])
            bold[ff][t] = bold[ff].get(t, False) or s == 1
            bold[base][t] = bold[base].get(t, False) or s == -1
    from fourierpc.analysis.tolerance import collect_metric, distance_metric

    metric = distance_metric(docs)
    return Report(
        methods=_order_methods(methods, found),
        tasks=tasks,
        cells=cells,
        bold=bold,
        pairs=found,
        seeds=seeds,
        n_boot=n_boot,
        metric=metric,
        distances=collect_metric(docs, metric) if metric else {},
    )


_HTML_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; }}
table.fourierpc-report {{ border-collapse: collapse; }}
table.fourierpc-report th, table.fourierpc-report td {{ border: 1px solid #ccc; padding: 4px 10px; text-align: center; }}
</style></head>
<body><h1>{title}</h1>
{table}
<p>{note}</p>
{chart}
{tolerance}
</body></html>
"""


def write_report(
    report: Report, out_dir: str | Path, name: str = "report", include_plotlyjs: bool | str = True
) -> dict[str, Path]:
    """Write ``NAME.md``, ``NAME.html`` (table and chart), ``NAME_chart.html`` and ``NAME.json`` atomically.

    When the episodes carry a distance metric, ``NAME_tolerance.html`` (the success-at-tolerance curves) is
    written too and the curves are part of ``NAME.html``.

    Args:
        report: The report.
        out_dir: Output folder (created if missing).
        name: File stem.
        include_plotlyjs: ``True`` embeds plotly.js (works offline); ``"cdn"`` links it.

    Returns:
        Paths by kind (``"markdown"``, ``"html"``, ``"chart"``, ``"json"`` and, with distances,
        ``"tolerance"``).
    """
    out_dir = Path(out_dir)
    fig = report.figure()
    tol = report.tolerance_figure()
    page = _HTML_PAGE.format(
        title=html.escape(name),
        table=report.to_html_table(),
        note=html.escape(report.note),
        chart=fig.to_html(full_html=False, include_plotlyjs=include_plotlyjs),
        tolerance="" if tol is None else tol.to_html(full_html=False, include_plotlyjs=False),
    )
    extra = {}
    if tol is not None:
        extra["tolerance"] = atomic_write_text(
            out_dir / f"{name}_tolerance.html", tol.to_html(include_plotlyjs=include_plotlyjs)
        )
    return {
        **extra,
        "markdown": atomic_write_text(out_dir / f"{name}.md", report.to_markdown()),
        "html": atomic_write_text(out_dir / f"{name}.html", page),
        "chart": atomic_write_text(out_dir / f"{name}_chart.html", fig.to_html(include_plotlyjs=include_plotlyjs)),
        "json": atomic_write_text(out_dir / f"{name}.json", json.dumps(report.to_dict(), indent=1) + "\n"),
    }
