r"""Learning curves of precision-task policies: success and continuous errors against optimiser steps.

Every change to the recipe is judged on the same curve: EMA checkpoints saved every ``--every`` optimiser
steps, each rolled out on the same fixed evaluation episodes (seeds ``--seed`` .. ``--seed + episodes - 1``,
all below the demonstrations' 100000), at one or more ``action_steps`` (actions executed per predicted
chunk before re-planning; an inference-time setting, so one training gives a curve per value).

Four verbs (``probe`` correlates each checkpoint's denoiser estimate with the expert's actions per action
dimension on validation frames, without rollouts: how much the policy has learned from its conditioning;
``study`` evaluates groups of runs, one per training seed, with and without Fourier features (or any
labelled groups, ``--group LABEL RUN ...``, such as a factorial's arms), at several slot clearances and reports through ``fourierpc.analysis``, the bootstrap IQM of ``fourierpc report``:
``study --ff runs/curves/ff_s0 runs/curves/ff_s1 --noff runs/curves/noff_s0 runs/curves/noff_s1
--clearances 2 4 8 16 --out runs/curves/study``)::

    # train: a shipped config (plus any CLI overrides after --), checkpoints every 500 steps
    python studies/learning_curve.py train --name default --config precision.yaml --max-steps 4000
    python studies/learning_curve.py train --name noff --config precision_noff.yaml --max-steps 4000 \
        -- --model.init_args.lr=3e-4
    # evaluate every checkpoint of the runs on the fixed episodes, print the curves, write JSON + a figure
    python studies/learning_curve.py eval runs/curves/default runs/curves/noff --episodes 50 \
        --action-steps 10 4 --figure docs/figures/learning_curves.html
    python studies/learning_curve.py probe runs/curves/default --sigmas 80 2 0.5

``train`` runs ``fourierpc fit`` in a subprocess with the config's own settings, the shipped rollout
callback removed (evaluation happens here, on checkpoints) and a ``ModelCheckpoint`` every ``--every``
steps into ``<out>/<name>/checkpoints/step<N>.ckpt``. For side-by-side runs on a 2-core machine start
two ``train`` commands at once with ``--threads 1`` (``OMP_NUM_THREADS=1``, ``num_workers 0``) each.

``eval`` writes one ``fourierpc.rollout/1`` JSON per checkpoint and ``action_steps`` under
``<run>/curve/`` (skipped when present, so an interrupted evaluation resumes), prints a table per run
(step, success, median final distance of the peg tip to the goal slot's centre in mm, median yaw error
modulo 90 degrees) and, with ``--figure``, draws success and median distance against step (plotly HTML).

``study`` writes the report of ``fourierpc.analysis.write_report`` to ``<out>/report.*`` (the same tables,
JSON and charts as ``fourierpc report``) and the rollouts it was built from, relabelled by group and
clearance, to ``<out>/rollouts/``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

_CKPT = re.compile(r"step(\d+)\.ckpt$")


def train(args: argparse.Namespace) -> int:
    """Train one run with checkpoints every ``--every`` steps (a ``fourierpc fit`` subprocess).

    A run folder that already holds step checkpoints resumes from the newest one (at most ``--max-steps``).
    """
    run = Path(args.out) / args.name
    run.mkdir(parents=True, exist_ok=True)
    cfg = run / "curve_train.yaml"
    cfg.write_text(
        textwrap.dedent(
            f"""\
            # extends: {args.config}
            trainer:
              max_epochs: 100000
              check_val_every_n_epoch: 100000
              enable_progress_bar: false
              callbacks:
                - class_path: lightning.pytorch.callbacks.ModelCheckpoint
                  init_args:
                    dirpath: {run.resolve() / "checkpoints"}
                    every_n_train_steps: {args.every}
                    save_top_k: -1
                    filename: "step{{step:06d}}"
                    auto_insert_metric_name: false
            """
        ),
        encoding="utf-8",
    )
    env = dict(os.environ)
    overrides = [f"--trainer.max_steps={args.max_steps}", f"--trainer.default_root_dir={run.resolve()}"]
    if args.threads is not None:
        env["OMP_NUM_THREADS"] = str(args.threads)
        overrides.append("--data.init_args.num_workers=0")
    done = [path for step, path in _checkpoints(run) if step <= args.max_steps]
    if done and not any(o.startswith("--ckpt_path") for o in args.overrides):
        overrides.append(f"--ckpt_path={done[-1].resolve()}")  # an interrupted run resumes from its newest step
        print(f"resuming {args.name} from {done[-1].name}", flush=True)
    cmd = [sys.executable, "-m", "fourierpc", "fit", "--config", str(cfg), *overrides, *args.overrides]
    (run / "command.txt").write_text(" ".join(cmd) + "\n", encoding="utf-8")
    print("+", " ".join(cmd), flush=True)
    return subprocess.call(cmd, env=env)


def _checkpoints(run: Path) -> list[tuple[int, Path]]:
    found = []
    for path in sorted((run / "checkpoints").glob("step*.ckpt")):
        m = _CKPT.search(path.name)
        if m:
            found.append((int(m.group(1)), path))
    return sorted(found)


def _read(ckpt: Path) -> dict[str, Any]:
    import torch

    return torch.load(ckpt, map_location="cpu", weights_only=True)


def _env_of(data: dict[str, Any]) -> dict[str, Any]:
    """The env spec a loaded checkpoint was trained for (its datamodule state), else the default precision env."""
    for value in data.values():
        if isinstance(value, dict) and isinstance(value.get("eval_env"), dict):
            return dict(value["eval_env"])
    if int(data.get("hyper_parameters", {}).get("target_dim", 0) or 0) == 3:  # an oracle from before eval_env
        return {"name": "precision", "observe_target": True}
    return {"name": "precision"}


def curve_path(
    run: Path, step: int, action_steps: int, seed: int, episodes: int, env_kwargs: dict, ensemble: float | None = None
) -> Path:
    """The rollout JSON of one checkpoint, ``action_steps`` value, episode set and env override of a run."""
    tag = "".join(f"_{key}{value}" for key, value in sorted(env_kwargs.items()))
    tag += f"_te{ensemble:g}" if ensemble is not None else ""
    return run / "curve" / f"step{step:06d}_a{action_steps}_seed{seed}_n{episodes}{tag}.json"


def evaluate_run(run: Path, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Evaluate every checkpoint of ``run`` at every ``--action-steps`` value; returns the curve rows."""
    import torch

    from fourierpc.policy import load
    from fourierpc.sim.evaluate import evaluate
    from fourierpc.sim.results import read_results, write_results

    torch.set_num_threads(args.threads or torch.get_num_threads())
    rows = []
    for step, ckpt in _checkpoints(run):
        if args.steps and step not in args.steps:
            continue
        policy = env = None
        for k in args.action_steps:
            ensemble = getattr(args, "temporal_ensemble", None)
            out = curve_path(run, step, k, args.seed, args.episodes, args.env_kwargs, ensemble)
            if out.exists():
                result = read_results(out)
            else:
                if policy is None:  # the checkpoint is read once, only when something is evaluated
                    data = _read(ckpt)
                    env = {**_env_of(data), **args.env_kwargs}
                    policy = load(data)
                policy.action_steps = min(k, policy.horizon)
                policy.temporal_ensemble = ensemble
                result = evaluate(policy, env, episodes=args.episodes, seed=args.seed, progress=args.progress)
                result.checkpoint = str(ckpt.resolve())
                result.method = run.name
                result.extra.update({"global_step": step, "action_steps": k, "temporal_ensemble": ensemble})
                write_results(result, out)
            s = result.summary
            med = s["tasks"].get("precision", {}).get("median_metrics", {}) if s["tasks"] else {}
            rows.append(
                {
                    "run": run.name,
                    "step": step,
                    "action_steps": k,
                    "success": s["success_rate"],
                    "distance_mm": med.get("distance_mm", float("nan")),
                    "yaw_error_deg": med.get("yaw_error_deg", float("nan")),
                }
            )
            print(
                f"{run.name:>24s}  step {step:6d}  a{k:<2d}  success {s['successes']:3d}/{s['episodes']:<3d}"
                f"  median distance {rows[-1]['distance_mm']:6.1f} mm  median yaw {rows[-1]['yaw_error_deg']:5.1f} deg",
                flush=True,
            )
    return rows


def probe(args: argparse.Namespace) -> int:
    """What each checkpoint has learned from its conditioning, per action dimension, without rollouts.

    For validation frames, the denoiser's estimate ``D(a + sigma n; sigma)`` of the first action of the chunk is
    correlated with the expert's action (in the policy's reference frame, as it is trained) at several noise levels. At large ``sigma`` the noisy input carries no
    information, so the correlation measures how well the policy predicts the action from the observation and
    goal alone (its conditional mean); at small ``sigma`` it approaches 1 for any network (the input is the answer).
    """
    import numpy as np
    import torch

    from fourierpc.integrations.precision.datamodule import PrecisionDataModule
    from fourierpc.policy import load

    torch.set_num_threads(args.threads or torch.get_num_threads())
    names = ["dx", "dy", "dz", "dyaw"]
    for run in args.runs:
        for step, ckpt in _checkpoints(Path(run)):
            data = _read(ckpt)
            env = _env_of(data)
            policy = load(data)
            dm = PrecisionDataModule(
                num_demos=args.demos,
                observe_target=bool(env.get("observe_target")),
                num_workers=0,
                batch_size=args.frames,
                progress=False,
            )
            dm.prepare_data()
            dm.setup("fit")
            batch = next(iter(dm.val_dataloader()))
            gen = torch.Generator().manual_seed(0)
            x0 = policy.action_norm.normalize(policy.labels(batch["actions"].float(), batch["obs"]))  # its frame
            with torch.inference_mode():
                prefix = policy.condition(batch["obs"], batch["goal"])
                cells = []
                for sigma in args.sigmas:
                    noise = torch.randn(x0.shape, generator=gen)
                    s = torch.full((x0.shape[0],), float(sigma))
                    d = policy.edm.denoise(
                        lambda x, c, _p=policy, _pre=prefix: _p.denoiser(x, c, _pre), x0 + sigma * noise, s
                    )
                    corr = [
                        float(np.corrcoef(d[:, 0, k].numpy(), x0[:, 0, k].numpy())[0, 1]) for k in range(x0.shape[-1])
                    ]
                    cells.append(f"sigma {sigma:g}: " + " ".join(f"{n} {c:+.2f}" for n, c in zip(names, corr)))
            print(f"{Path(run).name:>24s}  step {step:6d}  " + " | ".join(cells), flush=True)
    return 0


def study_groups(args: argparse.Namespace) -> dict[str, list[Path]]:
    """The study's groups of runs by report label (one run per training seed in each group).

    ``--ff`` and ``--noff`` give the groups ``"<method>+FF"`` and ``"<method>"`` (which the report pairs);
    every ``--group LABEL RUN [RUN ...]`` adds a group under its own label (a factorial's arms: a label
    ending in ``+FF`` is paired with the same label without it when both are present).

    Args:
        args: The ``study`` arguments.

    Returns:
        The groups in the order given.

    Raises:
        ValueError: No group was given, a ``--group`` names no run, or two groups share a label.
    """
    groups: dict[str, list[Path]] = {}

    def add(label: str, runs: list[str]) -> None:
        if label in groups:
            raise ValueError(f"study: two groups are labelled {label!r}")
        if not runs:
            raise ValueError(f"study: --group {label!r} names no run folder")
        groups[label] = [Path(r) for r in runs]

    if args.ff:
        add(f"{args.method}+FF", args.ff)
    if args.noff:
        add(args.method, args.noff)
    for label, *runs in args.group or []:
        add(label, runs)
    if not groups:
        raise ValueError("study: give --ff and --noff, or at least one --group LABEL RUN [RUN ...]")
    return groups


def study_documents(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Evaluate the study's runs and relabel their rollouts as ``fourierpc.analysis`` reads them.

    Every run of the groups (``study_groups``) is evaluated at checkpoint ``--step`` on the same fixed
    episodes at every ``--clearances`` value (with ``evaluate_run``, so rollouts already on disk are reused).
    Each rollout is then written again under ``<out>/rollouts/`` with the group's label as its ``method``
    (``"<method>+FF"`` and ``"<method>"`` for ``--ff`` / ``--noff``, which ``fourierpc.analysis.report``
    pairs) and every episode's ``task`` set to the condition (``"clearance 4 mm"``); the run folder of the
    checkpoint is the training seed. ``fourierpc report <out>/rollouts`` rebuilds the study's report from
    these files.

    Args:
        args: The ``study`` arguments.

    Returns:
        The rollout documents, as read back by ``fourierpc.analysis.load_rollout``.
    """
    from dataclasses import replace

    from fourierpc.analysis import load_rollout
    from fourierpc.sim.results import read_results, write_results

    groups = study_groups(args)
    docs = []
    for clearance in args.clearances:
        ns = argparse.Namespace(
            steps=[args.step], action_steps=[args.action_steps], episodes=args.episodes, seed=args.seed,
            env_kwargs={} if clearance == 4 else {"clearance": clearance / 1000.0}, threads=args.threads,
            progress=False,
        )  # fmt: skip
        task = f"clearance {clearance:g} mm"
        for method, runs in groups.items():
            for run in runs:
                evaluate_run(run, ns)
                result = read_results(
                    curve_path(run, args.step, args.action_steps, args.seed, args.episodes, ns.env_kwargs)
                )
                result.method = method
                result.episodes = [replace(e, task=task) for e in result.episodes]
                name = f"{run.name}_step{args.step}_c{clearance:g}mm_seed{args.seed}_n{args.episodes}.json"
                out = Path(args.out) / "rollouts" / name
                docs.append(load_rollout(write_results(result, out)))
    return docs


def study(args: argparse.Namespace) -> int:
    """Fourier features against Cartesian input over training seeds and slot clearances (bootstrap IQM).

    The runs are evaluated and relabelled by ``study_documents``, then reported by
    ``fourierpc.analysis``: ``build_report`` bootstraps each group at each clearance (the paper's protocol:
    seeds, then episodes, 95 % intervals over ``--boot`` simulated experiments; one checkpoint per seed) and
    flags the clearances where the intervals of a paired ``+FF`` group and its partner do not overlap; ``write_report`` writes
    ``<out>/report.md``, ``.html``, ``_chart.html``, ``.json`` and ``_tolerance.html`` (the fraction of
    episodes within each final distance). ``--json`` and ``--figure`` write copies of the report's JSON and
    chart elsewhere (for instance under ``docs/figures``).

    Args:
        args: The ``study`` arguments.

    Returns:
        The exit status (0).
    """
    import json

    from fourierpc._io import atomic_write_text
    from fourierpc.analysis import build_report, write_report

    report = build_report(study_documents(args), n_boot=args.boot, seed=0)
    paths = write_report(report, args.out, name="report", include_plotlyjs="cdn")
    if args.json:
        paths["json copy"] = atomic_write_text(args.json, json.dumps(report.to_dict(), indent=1) + "\n")
    if args.figure:
        paths["chart copy"] = atomic_write_text(args.figure, report.figure().to_html(include_plotlyjs="cdn"))
    print(report.to_markdown())
    print("written:", ", ".join(str(p) for p in paths.values()))
    return 0


def figure(rows: list[dict[str, Any]], path: str) -> None:
    """Success rate and median final distance against optimiser step, one line per run and action_steps."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2, subplot_titles=("success rate", "median final distance (mm)"))
    keys = sorted({(r["run"], r["action_steps"]) for r in rows})
    for run, k in keys:
        pts = sorted((r for r in rows if (r["run"], r["action_steps"]) == (run, k)), key=lambda r: r["step"])
        name = f"{run} (a={k})"
        steps = [r["step"] for r in pts]
        fig.add_trace(go.Scatter(x=steps, y=[r["success"] for r in pts], name=name, legendgroup=name), 1, 1)
        fig.add_trace(
            go.Scatter(x=steps, y=[r["distance_mm"] for r in pts], name=name, legendgroup=name, showlegend=False),
            1,
            2,
        )
    fig.update_xaxes(title_text="optimiser step")
    fig.update_yaxes(range=[0, 1.02], row=1, col=1)
    fig.update_yaxes(type="log", row=1, col=2)
    fig.update_layout(height=420, margin=dict(l=40, r=10, t=40, b=40))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.write_html(path, include_plotlyjs="cdn", full_html=True)
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments and run ``train``, ``eval``, ``probe`` or ``study``.

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    import json

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="verb", required=True)
    t = sub.add_parser("train", help="train one run with periodic checkpoints")
    t.add_argument("--name", required=True, help="run name (folder under --out)")
    t.add_argument("--config", default="precision.yaml", help="shipped config or YAML path")
    t.add_argument("--out", default="runs/curves", help="parent folder of the runs")
    t.add_argument("--max-steps", type=int, default=4000)
    t.add_argument("--every", type=int, default=500, help="checkpoint every N optimiser steps")
    t.add_argument("--threads", type=int, default=None, help="torch threads (sets num_workers 0); default: all")
    t.add_argument("overrides", nargs="*", help="extra fourierpc fit arguments (after --)")
    e = sub.add_parser("eval", help="evaluate every checkpoint of the runs on the fixed episodes")
    e.add_argument("runs", nargs="+", help="run folders (with checkpoints/step*.ckpt)")
    e.add_argument("--episodes", type=int, default=50)
    e.add_argument("--seed", type=int, default=0, help="base evaluation seed (episodes seed..seed+episodes-1)")
    e.add_argument("--action-steps", type=int, nargs="+", default=[10])
    e.add_argument("--steps", type=int, nargs="+", default=None, help="only these checkpoint steps")
    e.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON make_env kwargs (e.g. clearance)")
    e.add_argument(
        "--temporal-ensemble", type=float, default=None, help="ACT temporal ensembling weight m (default: off)"
    )
    e.add_argument("--threads", type=int, default=None)
    e.add_argument("--figure", default=None, help="write the curves as plotly HTML here")
    e.add_argument("--rows", default=None, help="write the curve rows as JSON here")
    e.add_argument("--no-progress", dest="progress", action="store_false")
    q = sub.add_parser("probe", help="correlate the denoiser's estimate with the expert's actions (no rollouts)")
    q.add_argument("runs", nargs="+", help="run folders (with checkpoints/step*.ckpt)")
    q.add_argument("--sigmas", type=float, nargs="+", default=[80.0, 2.0, 0.5])
    q.add_argument("--demos", type=int, default=150, help="num_demos of the data the frames come from")
    q.add_argument("--frames", type=int, default=512, help="validation frames")
    q.add_argument("--threads", type=int, default=None)
    st = sub.add_parser("study", help="groups of runs (FF against no FF) over seeds and clearances (bootstrap IQM)")
    st.add_argument("--ff", nargs="+", default=[], help="runs with Fourier features (one per training seed)")
    st.add_argument("--noff", nargs="+", default=[], help="runs without (one per training seed)")
    st.add_argument(
        "--group", nargs="+", action="append", metavar="LABEL RUN", default=None,
        help="a group under its own report label, then its runs (repeat for a factorial's arms)",
    )  # fmt: skip
    st.add_argument("--step", type=int, default=8000, help="checkpoint evaluated")
    st.add_argument("--clearances", type=float, nargs="+", default=[2, 4, 8, 16], help="slot clearances (mm)")
    st.add_argument("--episodes", type=int, default=50)
    st.add_argument("--seed", type=int, default=0, help="base evaluation seed (episodes seed..seed+episodes-1)")
    st.add_argument("--action-steps", type=int, default=1)
    st.add_argument("--boot", type=int, default=50_000, help="simulated experiments of the bootstrap")
    st.add_argument("--threads", type=int, default=None)
    st.add_argument("--method", default="PointPatch", help="method name in the report (--ff runs get +FF)")
    st.add_argument("--out", default="runs/curves/study", help="folder of the report and relabelled rollouts")
    st.add_argument("--json", default=None, help="also write the report's JSON (fourierpc.report/1) here")
    st.add_argument("--figure", default=None, help="also write the report's chart (plotly HTML) here")
    args = p.parse_args(argv)
    if args.verb == "study":
        if args.seed + args.episodes > 100_000:
            p.error("evaluation seeds must stay below 100000 (the demonstrations' seeds start there)")
        try:
            study_groups(args)
        except ValueError as err:
            p.error(str(err))
        return study(args)
    if args.verb == "train":
        return train(args)
    if args.verb == "probe":
        return probe(args)
    if args.seed + args.episodes > 100_000:
        p.error("evaluation seeds must stay below 100000 (the demonstrations' seeds start there)")
    rows = [row for run in args.runs for row in evaluate_run(Path(run), args)]
    if args.rows:
        Path(args.rows).write_text(json.dumps(rows, indent=1), encoding="utf-8")
    if args.figure and rows:
        figure(rows, args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
