r"""The precision study: does the Fourier-feature gain grow as the clearance shrinks and clouds get denser?

For every encoder (PointPatch, DP3, PCM) with and without Fourier features, every training seed, every
slot clearance and every cloud density (voxel size), this trains a policy on the built-in precision task
from the shipped configs, rolls it out on the same fixed episode seeds, writes one ``fourierpc rollout``
JSON per run and finally a paper-style report (bootstrap IQM with 95% intervals; significant pairs bold)::

    python studies/precision_study.py --out runs/precision_study            # full grid (GPU-sized)
    python studies/precision_study.py --quick --out runs/precision_study    # the CPU-sized subset
    python studies/precision_study.py --clearances 0.004 --eval-clearances 0.004 0.008 0.016 \
        --encoders PointPatch --seeds 0 --voxel-sizes 0.005 --out runs/tolerance   # a tolerance sweep

A tolerance sweep (``--eval-clearances``) trains each policy once and evaluates it at several clearances:
cheaper than training per clearance, it measures how precisely each policy places the peg.

Runs whose JSON already exists are skipped, so an interrupted study resumes where it stopped. The report is
``<out>/report.md`` / ``report.html``; ``fourierpc report <out>/*.json`` rebuilds it.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

CONFIGS = {"PointPatch": "precision", "DP3": "precision_dp3", "PCM": "precision_pcm"}


def condition(clearance: float, voxel: float, trained_at: float | None = None) -> str:
    """Task label of one study condition (the report's column)."""
    label = f"clearance {clearance * 1000:g} mm, voxel {voxel * 1000:g} mm"
    return label if trained_at is None else f"{label} (trained at {trained_at * 1000:g} mm)"


def run_one(encoder: str, ff: bool, seed: int, clearance: float, voxel: float, args: argparse.Namespace) -> dict:
    """Train one policy and roll it out; returns the rollout document."""
    import lightning as L

    from fourierpc.cli.main import FourierCLI
    from fourierpc.sim.evaluate import evaluate

    config = CONFIGS[encoder] + ("" if ff else "_noff") + ".yaml"
    overrides = [
        "--config",
        config,
        f"--seed_everything={seed}",
        f"--data.init_args.num_demos={args.demos}",
        f"--data.init_args.clearance={clearance}",
        f"--data.init_args.voxel_size={voxel}",
        f"--data.init_args.cache_dir={Path(args.out) / 'cache' / f'c{clearance}_v{voxel}'}",
        f"--data.init_args.num_workers={args.workers}",
        f"--trainer.max_epochs={args.epochs}",
        "--trainer.callbacks=null",
        "--trainer.logger=false",
        "--trainer.enable_checkpointing=false",
        "--trainer.enable_progress_bar=false",
        f"--trainer.check_val_every_n_epoch={max(args.epochs, 1)}",
    ]
    L.seed_everything(seed)
    cli = FourierCLI(overrides, run=False)
    t0 = time.perf_counter()
    cli.trainer.fit(cli.model, cli.datamodule)
    train_s = time.perf_counter() - t0
    policy = cli.model.deployable()
    doc: dict = {}
    episodes = []
    for eval_clearance in args.eval_clearances or [clearance]:
        env = {"name": "precision", **cli.datamodule.eval_env_kwargs(), "clearance": eval_clearance}
        result = evaluate(policy, env, episodes=args.episodes, seed=args.eval_seed, progress=False)
        doc = doc or result.to_dict()
        for ep in result.to_dict()["episodes"]:
            ep["task"] = condition(eval_clearance, voxel, trained_at=clearance if args.eval_clearances else None)
            episodes.append(ep)
    doc["episodes"] = episodes
    doc["method"] = encoder + ("+FF" if ff else "")
    doc["train_seed"] = seed
    doc["checkpoint"] = f"{doc['method']}/seed{seed}/{condition(clearance, voxel)}"
    doc["extra"] = {**doc.get("extra", {}), "train_seconds": train_s, "epochs": args.epochs, "demos": args.demos}
    return doc


def main() -> None:
    """Run the study grid, then write the report."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/precision_study")
    p.add_argument("--encoders", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--clearances", nargs="+", type=float, default=[0.002, 0.005, 0.02])
    p.add_argument("--voxel-sizes", nargs="+", type=float, default=[0.005, 0.01])
    p.add_argument("--demos", type=int, default=150)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--eval-seed", type=int, default=0, help="episode i of every run resets with seed eval_seed + i")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--eval-clearances",
        nargs="+",
        type=float,
        default=None,
        help="tolerance sweep: evaluate every policy (trained at each --clearances value) at each of these clearances",
    )
    p.add_argument("--quick", action="store_true", help="PointPatch only, 1 seed, 2 clearances, 1 density, short runs")
    args = p.parse_args()
    if args.quick:
        args.encoders, args.seeds, args.clearances, args.voxel_sizes = ["PointPatch"], [0], [0.002, 0.02], [0.005]
        args.demos, args.epochs, args.episodes = min(args.demos, 60), min(args.epochs, 6), min(args.episodes, 20)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from fourierpc._io import atomic_write_text
    from fourierpc.analysis.report import build_report, write_report

    docs = []
    grid = [
        (e, ff, s, c, v)
        for c in args.clearances
        for v in args.voxel_sizes
        for e in args.encoders
        for ff in (True, False)
        for s in args.seeds
    ]
    for i, (enc, ff, seed, clearance, voxel) in enumerate(grid):
        sweep = "_eval" + "-".join(f"{c:g}" for c in args.eval_clearances) if args.eval_clearances else ""
        name = f"{enc}{'_ff' if ff else ''}_s{seed}_c{clearance}_v{voxel}{sweep}.json"
        path = out / name
        if path.exists():
            doc = json.loads(path.read_text())
        else:
            doc = run_one(enc, ff, seed, clearance, voxel, args)
            atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
        docs.append(doc)
        rates: dict[str, list[bool]] = {}
        for ep in doc["episodes"]:
            rates.setdefault(ep["task"], []).append(bool(ep["success"]))
        for task, ok in rates.items():
            print(
                f"[{i + 1}/{len(grid)}] {doc['method']:>14} seed {seed} {task}: success {sum(ok) / len(ok):.2f}",
                flush=True,
            )
    report = build_report(docs, n_boot=50_000, seed=0)
    paths = write_report(report, out, name="report", include_plotlyjs="cdn")
    print(report.to_markdown())
    print("written:", ", ".join(str(p) for p in paths.values()))


if __name__ == "__main__":
    main()
