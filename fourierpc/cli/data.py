"""``fourierpc data info|show|check|convert``: inspect, view, validate and convert datasets.

``PATH`` is an episode cache (a folder with ``manifest.json``) or a real-robot recording (either layout of
[`fourierpc.integrations.real`][fourierpc.integrations.real]).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc._io import atomic_path
from fourierpc.data.store import CorruptCacheError, EpisodeCache

__all__ = ["data_main", "info_text", "show_html"]


def _is_cache(path: Path) -> bool:
    return (path / "manifest.json").is_file()


def _find(params: Any, key: str) -> Any:
    """Depth-first search of a nested stamp for ``key``."""
    if isinstance(params, dict):
        if key in params:
            return params[key]
        for value in params.values():
            found = _find(value, key)
            if found is not None:
                return found
    return None


def _range_lines(name: str, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    return [f"  {name}[{i}]: [{a:.4g}, {b:.4g}]" for i, (a, b) in enumerate(zip(lo, hi))]


def info_text(path: str | os.PathLike[str]) -> str:
    """Summary of a cache or recording: episodes, frames, tasks, goal texts, action ranges, cloud sizes.

    Args:
        path: Cache folder or recording.

    Returns:
        The printable summary.
    """
    root = Path(path)
    if _is_cache(root):
        cache = EpisodeCache(root)
        lines = [f"episode cache {root}", f"episodes: {cache.num_episodes}", f"frames: {cache.num_frames}"]
        lengths = np.array(cache.episode_lengths)
        lines.append(f"episode length: min {lengths.min()}, median {int(np.median(lengths))}, max {lengths.max()}")
        tasks, goals = Counter(cache.tasks), Counter(cache.goals)
        lines.append(f"tasks ({len(tasks)}):")
        lines += [f"  {t or '(none)'}: {n} episodes" for t, n in sorted(tasks.items())]
        lines.append(f"goal texts ({len(goals)}):")
        lines += [f"  {g!r}: {n} episodes" for g, n in sorted(goals.items())]
        acts = [cache.actions(i) for i in range(cache.num_episodes)]
        lines.append(f"action dim {cache.action_dim}, ranges:")
        lines += _range_lines("action", np.min([a.min(0) for a in acts], 0), np.max([a.max(0) for a in acts], 0))
        sizes = np.concatenate([cache.num_points(i) for i in range(cache.num_episodes)])
        lines.append(
            f"cloud sizes: min {sizes.min()}, median {int(np.median(sizes))}, mean {sizes.mean():.0f}, max {sizes.max()}"
        )
        box = cache.extent()
        if box is not None:
            lines.append("point extents (m, world frame):")
            lines += [f"  {n}: {a:+.4f} .. {b:+.4f}" for n, a, b in zip("xyz", box[0], box[1], strict=True)]
        lines.append(f"proprio dim: {cache.proprio_dim}, target dim: {cache.target_dim}")
        if cache.rgb_shape:
            lines.append(f"rgb (V, H, W, 3): {cache.rgb_shape}")
        if cache.point_maps_shape:
            lines.append(f"point maps (V, H, W, 3): {cache.point_maps_shape}")
        lines.append(f"params: {cache.params}")
        return "\n".join(lines)
    from fourierpc.integrations.real import open_recording

    episodes = open_recording(root)
    from fourierpc.integrations.real import RecordingError

    lengths, tasks, goals, lo, hi = [], Counter(), Counter(), None, None
    mismatched: list[str] = []
    cams: dict[str, tuple[int, ...]] = {}
    for ep in episodes:
        with ep:
            meta = ep.meta()
            tasks[meta.get("task", "")] += 1
            goals[meta.get("goal", "")] += 1
            acts = np.asarray(ep.array("actions"), dtype=np.float64)
            lengths.append(len(acts))
            for key in ("timestamps", "states"):
                try:
                    n = ep.shape(key)[0]
                except (RecordingError, IndexError):
                    continue
                if n != len(acts):
                    mismatched.append(f"  {ep.name}: {n} {key} for {len(acts)} actions")
            lo = acts.min(0) if lo is None else np.minimum(lo, acts.min(0))
            hi = acts.max(0) if hi is None else np.maximum(hi, acts.max(0))
            for cam in ep.cameras():
                cams.setdefault(cam, tuple(ep.depth(cam, 0).shape))
    lines = [f"real-robot recording {root}", f"episodes: {len(episodes)}", f"frames: {sum(lengths)}"]
    lines.append("cameras: " + ", ".join(f"{c} (depth {h}x{w})" for c, (h, w) in cams.items()))
    lines.append(f"tasks ({len(tasks)}):")
    lines += [f"  {t or '(none)'}: {n} episodes" for t, n in sorted(tasks.items())]
    lines.append(f"goal texts ({len(goals)}):")
    lines += [f"  {g!r}: {n} episodes" for g, n in sorted(goals.items())]
    if lo is not None:
        lines.append(f"action dim {len(lo)}, ranges:")
        lines += _range_lines("action", lo, hi)
    lines.append("cloud sizes: not preprocessed yet (build a cache, or `fourierpc data show` a frame)")
    if mismatched:
        lines.append(f"inconsistent frame counts in {len(mismatched)} place(s) (run `fourierpc data check`):")
        lines += mismatched
    return "\n".join(lines)


def show_html(
    path: str | os.PathLike[str],
    episode: int,
    frame: int,
    out: str | os.PathLike[str],
    crop_min: list[float] | None = None,
    crop_max: list[float] | None = None,
    max_depth: float | None = 2.0,
    voxel_size: float | None = 0.01,
    num_random: int | None = 32768,
) -> dict[str, Any]:
    """Write an interactive plotly 3D view of a preprocessed cloud with its crop box (self-contained HTML).

    Args:
        path: Cache folder (its stored cloud and the crop of its stamp) or recording (the frame is
            preprocessed with the arguments below).
        episode: Episode index.
        frame: Frame index.
        out: HTML file to write (atomically).
        crop_min: Crop box lower corner (recordings; overrides a cache's stamp).
        crop_max: Crop box upper corner.
        max_depth: Max depth for recordings.
        voxel_size: Voxel size for recordings.
        num_random: Random downsampling size for recordings.

    Returns:
        ``{"points": N, "crop_min": ..., "crop_max": ..., "out": path}``.
    """
    import plotly.graph_objects as go

    root = Path(path)
    if _is_cache(root):
        cache = EpisodeCache(root)
        points = cache.frame(episode, frame)["points"]
        info = cache.episode(episode)
        crop_min = crop_min if crop_min is not None else _find(cache.params, "crop_min")
        crop_max = crop_max if crop_max is not None else _find(cache.params, "crop_max")
        title = f"{root.name} episode {episode} frame {frame}: {info['goal']!r} ({len(points)} points)"
    else:
        from fourierpc.geometry import PointCloudPreprocessor
        from fourierpc.integrations.real import open_recording, preprocess_frame

        episodes = open_recording(root)
        if not 0 <= episode < len(episodes):
            raise IndexError(f"episode {episode} out of range: {root} holds {len(episodes)} episodes")
        pre = PointCloudPreprocessor(
            max_depth=max_depth, crop_min=crop_min, crop_max=crop_max, num_random=num_random, voxel_size=voxel_size
        )
        with episodes[episode] as ep:
            if not 0 <= frame < ep.num_frames:
                raise IndexError(f"frame {frame} out of range: {ep.name} has {ep.num_frames} frames")
            points, _ = preprocess_frame(ep, frame, pre)
            title = f"{ep.name} frame {frame}: {ep.meta().get('goal', '')!r} ({len(points)} points)"
    z = points[:, 2]
    traces = [
        go.Scatter3d(
            x=points[:, 0],
            y=points[:, 1],
            z=z,
            mode="markers",
            name="cloud",
            marker=dict(size=1.5, color=z, colorscale="Viridis", colorbar=dict(title="z (m)")),
        )
    ]
    if crop_min is not None and crop_max is not None:
        (x0, y0, z0), (x1, y1, z1) = crop_min, crop_max
        corners = np.array([[x, y, zz] for zz in (z0, z1) for y in (y0, y1) for x in (x0, x1)])
        edges = [(0, 1), (2, 3), (0, 2), (1, 3), (4, 5), (6, 7), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
        xs, ys, zs = [], [], []
        for a, b in edges:
            for k in (a, b):
                xs.append(corners[k, 0])
                ys.append(corners[k, 1])
                zs.append(corners[k, 2])
            xs.append(None)
            ys.append(None)
            zs.append(None)
        traces.append(go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name="crop box", line=dict(color="red", width=3)))
    fig = go.Figure(traces)
    fig.update_layout(
        title=title, scene=dict(aspectmode="data", xaxis_title="x (m)", yaxis_title="y (m)", zaxis_title="z (m)")
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.write_html(tmp, include_plotlyjs=True, full_html=True)
    return {"points": int(len(points)), "crop_min": crop_min, "crop_max": crop_max, "out": str(out)}


def _config_preprocessor(config: str) -> Any:
    """The ``PointCloudPreprocessor`` a (shipped or own) config's real-robot datamodule would build."""
    import yaml

    from fourierpc.cli.main import config_chain
    from fourierpc.integrations.real import default_preprocessor

    args: dict[str, Any] = {}
    for path in config_chain(config):
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
        args.update(((doc.get("data") or {}).get("init_args")) or {})
    spec = args.get("preprocessor")
    if isinstance(spec, dict):  # a class_path block, as the other sources take it
        from fourierpc.geometry import PointCloudPreprocessor

        return PointCloudPreprocessor(**(spec.get("init_args") or {}))
    return default_preprocessor(**args)


def _check(path: Path, preprocessor: Any = None, mapping: str | None = None, source_format: str | None = None) -> int:
    if _is_cache(path):
        try:
            cache = EpisodeCache(path)
            for i in range(cache.num_episodes):
                cache.actions(i)
                for t in range(cache.episode_lengths[i]):
                    cache.frame(i, t)
        except (CorruptCacheError, OSError, KeyError) as err:
            print(f"error: {err}")
            return 1
        print(f"ok: {path}: episode cache with {cache.num_episodes} episodes, {cache.num_frames} frames")
        return 0
    from fourierpc.integrations.real import check_recording

    problems = check_recording(path, preprocessor if preprocessor is not None else True, mapping, source_format)
    for p in problems:
        print(p)
    errors = sum(p.severity == "error" for p in problems)
    warnings_ = len(problems) - errors
    print(f"{path}: {errors} errors, {warnings_} warnings" if problems else f"ok: {path}: no problems found")
    return 1 if errors else 0


def _parser() -> argparse.ArgumentParser:
    from fourierpc.integrations.real.imports import FORMATS

    parser = argparse.ArgumentParser(prog="fourierpc data", description="Inspect, view, validate and convert data.")
    sub = parser.add_subparsers(dest="action", required=True)
    p = sub.add_parser("info", help="Summary: episodes, frames, tasks, goal texts, action ranges, cloud sizes.")
    p.add_argument("path")
    p = sub.add_parser("show", help="Write an interactive 3D view (HTML) of a preprocessed cloud and its crop box.")
    p.add_argument("path")
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--frame", type=int, default=0)
    p.add_argument("--out", default=None, help="HTML file (default: cloud_e<episode>_f<frame>.html)")
    p.add_argument("--crop-min", type=float, nargs=3, default=None)
    p.add_argument("--crop-max", type=float, nargs=3, default=None)
    p.add_argument("--max-depth", type=float, default=2.0)
    p.add_argument("--voxel-size", type=float, default=0.01)
    p.add_argument("--num-random", type=int, default=32768)
    p = sub.add_parser(
        "check", help="Validate a recording, imported source or cache; report every problem with file and frame."
    )
    p.add_argument("path")
    p.add_argument(
        "--from", dest="source_format", choices=FORMATS, default=None, help="source format (default: detected)"
    )
    p.add_argument("--mapping", default=None, help="mapping YAML of a ROS bag / DP3 / LeRobot source")
    p.add_argument(
        "--config",
        default=None,
        help="check every frame with the preprocessing of this config's datamodule (default: real-robot defaults)",
    )
    p = sub.add_parser(
        "convert",
        help="Convert a plain frame folder, ROS bag(s), DP3 zarr store or LeRobot v3 folder to the HDF5 recording format.",
    )
    p.add_argument("src")
    p.add_argument("dst", nargs="?", default=None, help="output folder (or --out)")
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument(
        "--from",
        dest="source_format",
        choices=("folder", *FORMATS),
        default=None,
        help="source format (default: detected)",
    )
    p.add_argument("--mapping", default=None, help="mapping YAML: which topic/key is which camera, state, action")
    p.add_argument(
        "--config",
        default=None,
        help="every frame must keep points under this config's preprocessing (default: real-robot defaults, as "
        "`data check`)",
    )
    p.add_argument("--overwrite", action="store_true")
    return parser


def _print_problems(problems: list[Any], limit: int = 50) -> None:
    for problem in problems[:limit]:
        print(problem)
    if len(problems) > limit:
        print(f"... and {len(problems) - limit} more")


def data_main(argv: list[str]) -> int:
    """Run ``fourierpc data ...``.

    Args:
        argv: Arguments after ``data``.

    Returns:
        Exit code: 0 on success, 1 when the data is unusable (``check`` finds errors, ``convert`` refuses a
        source with ``check``'s errors, a damaged cache or recording), 2 on bad arguments.
    """
    args = _parser().parse_args(argv)
    from fourierpc.geometry import EmptyCloudError
    from fourierpc.integrations.real import RecordingError

    try:
        if args.action == "info":
            print(info_text(args.path))
            return 0
        if args.action == "show":
            out = args.out or f"cloud_e{args.episode}_f{args.frame}.html"
            res = show_html(
                args.path,
                args.episode,
                args.frame,
                out,
                crop_min=args.crop_min,
                crop_max=args.crop_max,
                max_depth=args.max_depth,
                voxel_size=args.voxel_size,
                num_random=args.num_random,
            )
            print(f"wrote {res['out']} ({res['points']} points)")
            return 0
        if args.action == "check":
            pre = _config_preprocessor(args.config) if args.config else None
            return _check(Path(args.path), pre, args.mapping, args.source_format)
        out = args.out or args.dst
        if out is None:
            print("fourierpc data convert: error: give the output folder (DST or --out)", file=sys.stderr)
            return 2
        from fourierpc.integrations.real.imports import convert, detect_format

        pre = _config_preprocessor(args.config) if args.config else True
        fmt = args.source_format or detect_format(args.src) or "folder"
        if fmt == "folder":
            from fourierpc.integrations.real import convert_folder

            found: list[Any] = []
            files = convert_folder(args.src, out, overwrite=args.overwrite, preprocessor=pre, warnings=found)
            _print_problems(found)
            print(f"wrote {len(files)} episodes to {out}")
            return 0
        files, report = convert(args.src, out, fmt, args.mapping, overwrite=args.overwrite, preprocessor=pre)
        _print_problems(report.problems)
        print(report.summary())
        print(f"wrote {len(files)} episodes to {out}")
        return 0
    except (IndexError, FileExistsError) as err:  # an --episode / --frame outside the data, an existing output
        print(f"fourierpc data {args.action}: error: {err}", file=sys.stderr)
        return 2
    except (RecordingError, CorruptCacheError, EmptyCloudError, ImportError) as err:  # unusable data or no reader
        print(f"fourierpc data {args.action}: error: {err}", file=sys.stderr)
        return 1
