"""The ``fourierpc spectrum`` and ``fourierpc report`` verbs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from fourierpc._names import import_components
from fourierpc.analysis.spectrum import iter_samples
from fourierpc.cli.checkpoint import load_policy

__all__ = ["iter_samples", "load_datamodule", "report_main", "spectrum_main"]


def load_datamodule(config: str) -> Any:
    """Instantiate the datamodule of a config's ``data:`` section (``class_path`` / ``init_args``).

    Args:
        config: A YAML file, or the name of a shipped config.

    Returns:
        The (not yet set up) datamodule.

    Raises:
        ValueError: If the config has no ``data:`` section or it does not instantiate.
    """
    import yaml
    from jsonargparse import ArgumentParser
    from lightning.pytorch import LightningDataModule

    from fourierpc.cli.main import resolve_config

    path = resolve_config(config)
    doc = yaml.safe_load(Path(path).read_text())
    if not isinstance(doc, dict) or not isinstance(doc.get("data"), dict):
        raise ValueError(f"{path}: the config has no 'data:' section (class_path + init_args of a datamodule)")
    import_components()  # short class names in YAML
    parser = ArgumentParser(exit_on_error=False)
    parser.add_subclass_arguments(LightningDataModule, "data", required=True)
    try:
        cfg = parser.parse_object({"data": doc["data"]})
        return parser.instantiate_classes(cfg).data
    except Exception as err:  # jsonargparse raises several types; name the file
        raise ValueError(f"{path}: key 'data' does not instantiate a datamodule: {err}") from err


def _spectrum_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fourierpc spectrum",
        description="Graph-Fourier spectrum of a policy's saliency (JSON + an HTML plot).",
    )
    p.add_argument("--ckpt", nargs="+", action="extend", default=[], help="checkpoint(s); several need --compare")
    p.add_argument("--labels", nargs="+", default=None, help="one label per --ckpt (default: run folder / file)")
    p.add_argument("--data", help="datamodule config (YAML with a data: section); frames come from its validation set")
    p.add_argument("--frames", type=int, default=8, help="validation frames to average (default 8)")
    p.add_argument("--compare", action="store_true", help="overlay several checkpoints in one figure")
    p.add_argument(
        "--sphere", action="store_true", help="run the appendix toy experiment instead (untrained PointNets)"
    )
    p.add_argument("--clouds", type=int, default=100, help="--sphere: number of unit-ball clouds")
    p.add_argument("--points", type=int, default=1024, help="--sphere: points per cloud")
    p.add_argument("--bins", type=int, default=20)
    p.add_argument("--k", type=int, default=8, help="graph neighbours")
    p.add_argument("--scale-k", type=int, default=7, help="Zelnik-Manor scale neighbour")
    p.add_argument("--max-points", type=int, default=2048, help="larger clouds are FPS-subsampled to this")
    p.add_argument("--reduce", default="sum", help="'sum' (whole chunk), 'first' or a chunk index")
    p.add_argument("--seed", type=int, default=0, help="sampler noise seed (and --sphere clouds)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="spectrum", help="output folder (default ./spectrum)")
    p.add_argument("--name", default="spectrum", help="file stem of NAME.json / NAME.html")
    p.add_argument("--plotlyjs", choices=("inline", "cdn"), default="inline", help="embed or link plotly.js")
    return p


def spectrum_main(argv: list[str]) -> int:
    """``fourierpc spectrum``: write the saliency spectrum of checkpoints (or of the sphere toy) as JSON + HTML.

    Args:
        argv: Arguments after the verb.

    Returns:
        Exit code.
    """
    from fourierpc.analysis.spectrum import policy_spectrum, write_spectra
    from fourierpc.analysis.sphere import sphere_sensitivity

    p = _spectrum_parser()
    args = p.parse_args(argv)
    reduce: str | int = int(args.reduce) if args.reduce.lstrip("-").isdigit() else args.reduce
    if args.sphere:
        result = sphere_sensitivity(
            num_points=args.points,
            num_clouds=args.clouds,
            bins=args.bins,
            k=args.k,
            scale_k=args.scale_k,
            seed=args.seed,
        )
        spectra = list(result.values())
    else:
        if not args.ckpt or not args.data:
            p.error("give --ckpt PATH and --data CONFIG (or --sphere)")
        if len(args.ckpt) > 1 and not args.compare:
            p.error(f"{len(args.ckpt)} checkpoints given: add --compare to overlay them")
        if args.labels is not None and len(args.labels) != len(args.ckpt):
            p.error(f"--labels has {len(args.labels)} entries for {len(args.ckpt)} checkpoints")
        for c in args.ckpt:
            if not Path(c).is_file():
                raise FileNotFoundError(f"checkpoint {c} does not exist")
        policies = [load_policy(ckpt, args.device) for ckpt in args.ckpt]  # a bad file fails before any data work
        dm = load_datamodule(args.data)
        dm.prepare_data()
        dm.setup("validate")
        history = int(getattr(dm, "history", 1))
        spectra = []
        for i, (ckpt, policy) in enumerate(zip(args.ckpt, policies)):
            loader = dm.val_dataloader()
            if isinstance(loader, (list, tuple)):
                if not loader:
                    raise ValueError(f"{args.data}: the datamodule has no validation split to take frames from")
                loader = loader[0]
            samples = ((o.to(args.device), g) for o, g in iter_samples(loader, history, args.frames))
            path = Path(ckpt)
            run = path.parent.parent if path.parent.name == "checkpoints" else path.parent
            label = args.labels[i] if args.labels else f"{run.name}/{path.stem}"
            spectra.append(
                policy_spectrum(
                    policy,
                    samples,
                    history=history,
                    seed=args.seed,
                    reduce=reduce,
                    label=label,
                    bins=args.bins,
                    k=args.k,
                    scale_k=args.scale_k,
                    max_points=args.max_points,
                )
            )
    js = "cdn" if args.plotlyjs == "cdn" else True
    json_path, html_path = write_spectra(spectra, args.out, name=args.name, include_plotlyjs=js)
    for s in spectra:
        print(
            f"{s.label}: energy above 1 = {100 * s.fraction_above_one:.1f}%, total = {s.total_energy:.3e} ({s.num_frames} frames)"
        )
    print(f"method: {spectra[0].method}")
    print(f"wrote {json_path} and {html_path}")
    return 0


def report_main(argv: list[str]) -> int:
    """``fourierpc report RESULTS...``: paper-style table (Markdown + HTML) and bar chart from rollout JSON.

    ``--curve`` writes a learning curve instead (success and final distance against the checkpoints'
    optimiser step, [`build_curve`][fourierpc.analysis.curve.build_curve]); ``--as METHOD PATH`` reports the
    files in ``PATH`` as method ``METHOD`` (e.g. two data settings of one model).

    Args:
        argv: Arguments after the verb.

    Returns:
        Exit code.
    """
    from fourierpc.analysis.report import build_report, find_rollout_files, load_rollout, write_report

    p = argparse.ArgumentParser(
        prog="fourierpc report",
        description="Bootstrap IQM table and grouped bar chart from `fourierpc rollout` JSON files.",
    )
    p.add_argument("results", nargs="*", help="rollout JSON files or folders holding them")
    p.add_argument(
        "--as",
        nargs=2,
        action="append",
        default=[],
        dest="named",
        metavar=("METHOD", "PATH"),
        help="the rollout files in PATH (a file or folder) as method METHOD, whatever their own 'method' "
        "(e.g. two data settings of one model); may be repeated",
    )
    p.add_argument(
        "--curve",
        action="store_true",
        help="a learning curve: group the files by their checkpoint's optimiser step (NAME.md, NAME.html, NAME.json)",
    )
    p.add_argument("--out", default="report", help="output folder (default ./report)")
    p.add_argument("--name", default="report", help="file stem")
    p.add_argument("--n-boot", type=int, default=50_000, help="simulated experiments (default 50,000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--errors", choices=("fail", "drop"), default="fail", help="episodes with an error: failure or dropped"
    )
    p.add_argument("--pair", action="append", default=[], metavar="FF=BASE", help="pair an FF method with its baseline")
    p.add_argument("--plotlyjs", choices=("inline", "cdn"), default="inline", help="embed or link plotly.js")
    args = p.parse_args(argv)
    pairs = {}
    for item in args.pair:
        ff, sep, base = item.partition("=")
        if not sep or not ff or not base:
            p.error(f"--pair expects FF=BASE, got {item!r}")
        pairs[ff] = base
    if not args.results and not args.named:
        p.error("give rollout JSON files or folders, or --as METHOD PATH")
    try:
        files = find_rollout_files(args.results)
        renamed: dict[Path, str] = {}
        for method, path in args.named:
            for f in find_rollout_files([path]):
                if f in renamed and renamed[f] != method:
                    raise ValueError(f"{f}: named both {renamed[f]!r} and {method!r} by --as")
                renamed[f] = method
    except (FileNotFoundError, ValueError) as err:
        print(f"fourierpc report: error: {err}", file=sys.stderr)
        return 2
    files = sorted(set(files) | set(renamed))
    if not files:
        print(
            f"fourierpc report: error: no rollout JSON files in {args.results + [p for _, p in args.named]}",
            file=sys.stderr,
        )
        return 2
    plotlyjs = "cdn" if args.plotlyjs == "cdn" else True
    try:
        docs = [load_rollout(f) for f in files]
        for doc, f in zip(docs, files, strict=True):
            if f in renamed:
                doc["method"] = renamed[f]
        order = {m: i for i, m in enumerate(dict.fromkeys(m for m, _ in args.named))}
        docs.sort(key=lambda d: order.get(d["method"], len(order)))  # methods in the order --as names them
        if args.curve:
            from fourierpc.analysis.curve import build_curve, write_curve

            curve = build_curve(docs, n_boot=args.n_boot, seed=args.seed, pairs=pairs, errors=args.errors)
        else:
            report = build_report(docs, n_boot=args.n_boot, seed=args.seed, pairs=pairs, errors=args.errors)
    except ValueError as err:
        print(f"fourierpc report: error: {err}", file=sys.stderr)
        return 2
    if args.curve:
        paths = write_curve(curve, args.out, name=args.name, include_plotlyjs=plotlyjs)
        print(curve.to_markdown())
    else:
        paths = write_report(report, args.out, name=args.name, include_plotlyjs=plotlyjs)
        print(report.to_markdown())
    print(f"{len(files)} files; wrote " + ", ".join(str(v) for v in paths.values()))
    return 0
