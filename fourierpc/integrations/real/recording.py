"""A recording, whatever its format: [`open_recording`][fourierpc.integrations.real.open_recording] and [`check_recording`][fourierpc.integrations.real.check_recording].

A recording is a folder of ``fourierpc-real-v1`` HDF5 episodes, a frame-folder root, or a source of
[`fourierpc.integrations.real.imports`][fourierpc.integrations.real.imports] (ROS bags, DP3 zarr, LeRobot) read with a mapping YAML.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.real.check import Problem, RecordingCheck
from fourierpc.integrations.real.format import EpisodeSource, FolderEpisode, H5Episode, RecordingError
from fourierpc.integrations.real.preprocess import default_preprocessor

__all__ = ["check_recording", "open_recording"]


def open_recording(
    path: str | os.PathLike[str], mapping: Any = None, source_format: str | None = None
) -> list[EpisodeSource]:
    """Open every episode under ``path`` (lazily: files are read on access).

    Args:
        path: A recording folder (``*.h5``), one ``.h5`` file, a frame-folder root (subfolders with
            ``meta.json``), one episode folder, or a source of
            [`fourierpc.integrations.real.imports`][fourierpc.integrations.real.imports] (a ROS bag or folder of bags, a DP3 zarr
            store, a LeRobot v3 folder).
        mapping: The mapping YAML (or dict) of an imported source.
        source_format: ``"rosbag"``, ``"dp3"`` or ``"lerobot"`` (default: detected from ``path``).

    Returns:
        The episodes, sorted by name.

    Raises:
        RecordingError: If ``path`` holds no episodes.
    """
    from fourierpc.integrations.real.imports import detect_format, read_source

    root = Path(path)
    fmt = source_format or detect_format(root)
    if fmt is not None:
        return read_source(root, fmt, mapping)[0]
    if root.is_file() and root.suffix == ".h5":
        return [H5Episode(root)]
    if not root.is_dir():
        raise RecordingError(f"{root}: no such recording (expected a folder or an .h5 file)")
    if (root / "meta.json").is_file():
        return [FolderEpisode(root)]
    h5s = sorted(root.glob("*.h5"))
    if h5s:
        return [H5Episode(p) for p in h5s]
    folders = sorted(p for p in root.iterdir() if p.is_dir() and (p / "meta.json").is_file())
    if folders:
        return [FolderEpisode(p) for p in folders]
    raise RecordingError(f"{root}: holds no episodes (no *.h5 files and no subfolders with meta.json)")


def check_recording(
    path: str | os.PathLike[str],
    preprocessor: PointCloudPreprocessor | None | bool = True,
    mapping: Any = None,
    source_format: str | None = None,
) -> list[Problem]:
    """Validate a recording (either layout) and report every problem with file and frame.

    Also checks that all episodes agree on cameras and action/state sizes, and (unless ``preprocessor`` is
    ``False``) that every frame keeps points after the preprocessing (see
    [`check_clouds`][fourierpc.integrations.real.check.check_clouds]).

    Args:
        path: Anything [`open_recording`][fourierpc.integrations.real.open_recording] accepts.
        preprocessor: The preprocessing to check the frames with; ``True``: ``default_preprocessor()``;
            ``False`` / ``None``: skip that check.
        mapping: The mapping YAML of an imported source (ROS bag, DP3 zarr, LeRobot).
        source_format: Its format (default: detected).

    Returns:
        All problems found (empty for a clean recording); for an imported source also a warning per frame
        or item the import drops (naming the file, topic/key and time).
    """
    from fourierpc.integrations.real.imports import LazyEpisode, detect_format, read_source

    report = None
    try:
        fmt = source_format or detect_format(path)
        if fmt is not None:
            episodes, report = read_source(path, fmt, mapping)
        else:
            episodes = open_recording(path)
    except RecordingError as err:
        return [Problem(str(path), "recording", str(err))]
    if preprocessor is True:
        preprocessor = default_preprocessor()
    check = RecordingCheck(preprocessor if isinstance(preprocessor, PointCloudPreprocessor) else None)
    for ep in episodes:
        if isinstance(ep, LazyEpisode):
            try:
                ep.loaded  # noqa: B018 - read the bag once; a source error is one problem, not one per key
            except RecordingError as err:
                check.add(Problem(ep.name, "source", str(err)))
                continue
        with ep:
            check.episode(ep)
    problems = check.problems
    if report is not None:
        problems += report.problems
    return problems
