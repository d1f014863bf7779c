"""Bring your own recordings: ROS bags, DP3 zarr replay buffers and LeRobot datasets.

Each source becomes a list of [`EpisodeSource`][fourierpc.integrations.real.format.EpisodeSource] episodes, so everything
that reads the recording format reads them too: [`convert`][fourierpc.integrations.real.imports.convert] writes them as
``fourierpc-real-v1`` HDF5 episodes, [`RealRobotDataModule`][fourierpc.integrations.real.datamodule.RealRobotDataModule]
trains on them directly (``mapping=``), and ``fourierpc data check`` reports their problems. A small
mapping YAML says which topic or key is what; the sources themselves are only read.

| format | what | read with | mapping |
|---|---|---|---|
| ``rosbag`` | ROS 1 ``.bag``, ROS 2 ``.db3`` / ``.mcap`` bags (one bag = one episode) | ``rosbags`` | required |
| ``dp3`` | DP3-style zarr stores (``data/point_cloud``, ``meta/episode_ends``) | ``zarr`` | optional |
| ``lerobot`` | LeRobot v3 folders (``meta/info.json``, parquet, mp4) | ``pyarrow``, ``av`` | required (calibration) |

Install the readers with ``pip install fourierpc[import]``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.real.check import CheckRefused
from fourierpc.integrations.real.format import EpisodeSource, RecordingError, output_outside
from fourierpc.integrations.real.imports._common import (
    ArrayEpisode,
    CameraStream,
    ImportReport,
    LazyEpisode,
    MappingError,
    load_mapping,
)
from fourierpc.integrations.real.writer import write_checked

__all__ = [
    "FORMATS",
    "ArrayEpisode",
    "CameraStream",
    "ImportReport",
    "LazyEpisode",
    "MappingError",
    "convert",
    "detect_format",
    "load_mapping",
    "read_source",
    "scan",
]

FORMATS = ("rosbag", "dp3", "lerobot")
"""The source formats read here."""

_READERS = {"rosbag": ("rosbags",), "dp3": ("zarr",), "lerobot": ("pyarrow", "av")}

MappingLike = str | os.PathLike[str] | Mapping[str, Any] | None


def detect_format(path: str | os.PathLike[str]) -> str | None:
    """The format of ``path``: ``"rosbag"``, ``"dp3"``, ``"lerobot"``, or ``None`` (the recording format or unknown).

    Args:
        path: A source file or folder.

    Returns:
        The format name or ``None``.
    """
    from fourierpc.integrations.real.imports.dp3 import is_dp3
    from fourierpc.integrations.real.imports.lerobot import is_lerobot

    p = Path(path)
    if p.suffix in (".bag", ".db3", ".mcap") or (p.is_dir() and (p / "metadata.yaml").is_file()):
        return "rosbag"
    if is_dp3(p):
        return "dp3"
    if is_lerobot(p):
        return "lerobot"
    if p.is_dir() and not any(p.glob("*.h5")) and not (p / "meta.json").is_file():
        if any(p.glob("*.bag")) or any((q / "metadata.yaml").is_file() for q in p.iterdir() if q.is_dir()):
            return "rosbag"
    return None


def read_source(
    path: str | os.PathLike[str], fmt: str | None = None, mapping: MappingLike = None
) -> tuple[list[EpisodeSource], ImportReport]:
    """Open a ROS bag (or folder of bags), DP3 zarr store or LeRobot folder as episodes.

    Bags are read when an episode is first used (one bag at a time); zarr arrays and LeRobot images and
    videos are read per frame on access.

    Args:
        path: The source.
        fmt: One of [`FORMATS`][fourierpc.integrations.real.imports.FORMATS] (default: detected from ``path``).
        mapping: The mapping YAML (or dict); required for ``rosbag`` and ``lerobot``.

    Returns:
        The episodes and the report of what was read and dropped (for bags it fills in as each bag is
        read; [`scan`][fourierpc.integrations.real.imports.scan] reads them all now).

    Raises:
        RecordingError: If ``path`` is not a source of the format, or the source is malformed.
        MappingError: If the mapping is missing or malformed.
        ImportError: If the format's reader is not installed (the message names the extra).
    """
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise RecordingError(f"{path}: not a ROS bag, DP3 zarr store or LeRobot v3 folder (pass the format)")
    import importlib.util

    missing = [m for m in _READERS[fmt] if importlib.util.find_spec(m) is None]
    if missing:
        raise ImportError(f"{path}: reading a {fmt} source needs {', '.join(missing)}: pip install 'fourierpc[import]'")
    if fmt in ("rosbag", "lerobot") and mapping is None:
        raise MappingError(f"{path}: a {fmt} source needs a mapping YAML (which topics/keys are what; see the docs)")
    if fmt == "dp3":
        from fourierpc.integrations.real.imports.dp3 import read_dp3

        episodes, report = read_dp3(path, mapping)
        return list(episodes), report
    if fmt == "lerobot":
        from fourierpc.integrations.real.imports.lerobot import read_lerobot

        episodes, report = read_lerobot(path, mapping)
        return list(episodes), report
    from fourierpc.integrations.real.imports.rosbag import ROSBAG_MAPPING, find_bags, read_rosbag

    load_mapping(mapping, ROSBAG_MAPPING, "rosbag")  # a malformed mapping fails before any bag is read
    report = ImportReport(str(path))
    merged: set[Path] = set()

    def loader(bag: Path) -> Callable[[], EpisodeSource]:
        def load() -> EpisodeSource:
            episode, rep = read_rosbag(bag, mapping)
            if bag not in merged:
                merged.add(bag)
                report.merge(rep)
            return episode

        return load

    return [LazyEpisode(bag, str(bag), loader(bag)) for bag in find_bags(path)], report


def scan(episodes: list[EpisodeSource]) -> None:
    """Read every episode once (and let it go), so that a lazily filled report is complete.

    Args:
        episodes: From [`read_source`][fourierpc.integrations.real.imports.read_source].
    """
    for ep in episodes:
        with ep:
            ep.num_frames  # noqa: B018 - reading the episode fills the report


def convert(
    src: str | os.PathLike[str],
    out: str | os.PathLike[str],
    fmt: str | None = None,
    mapping: MappingLike = None,
    overwrite: bool = False,
    preprocessor: PointCloudPreprocessor | None | bool = True,
) -> tuple[list[Path], ImportReport]:
    """Convert a source to the recording format (``episode_000000.h5``, ``episode_000001.h5``, ...), with a progress bar.

    The source is only read. Every episode gets ``fourierpc data check``'s checks first and the conversion
    is refused (listing every error) if one has an error, e.g. a frame whose depth is all zero or all NaN.
    The output is built in a temporary sibling folder and renamed when every episode converted, so a
    refusal or failure leaves no partial output.

    Args:
        src: The source (see [`read_source`][fourierpc.integrations.real.imports.read_source]).
        out: The output folder (must not exist unless ``overwrite``).
        fmt: The source format (default: detected).
        mapping: The mapping YAML (or dict).
        overwrite: Replace an existing ``out``.
        preprocessor: The preprocessing every frame must keep points under; ``True``: ``default_preprocessor()``
            (what ``data check`` uses); ``False`` / ``None``: skip that check.

    Returns:
        The files written and the report of what was dropped and why (``data check``'s warnings added).

    Raises:
        CheckRefused: If the episodes have errors (a ``RecordingError`` naming file, episode, frame and key).
        RecordingError: On a malformed source (file, topic/key and time named) or an output inside it.
        FileExistsError: If ``out`` exists and ``overwrite`` is false.
    """
    from fourierpc.integrations.real.preprocess import default_preprocessor

    src_path, dst = output_outside(src, out, overwrite)
    episodes, report = read_source(src_path, fmt, mapping)
    pre = default_preprocessor() if preprocessor is True else (preprocessor or None)
    desc = f"convert {fmt or detect_format(src_path)}"
    try:
        files, warnings = write_checked(src_path, episodes, dst, pre, overwrite=overwrite, desc=desc)
    except CheckRefused as err:
        err.problems += report.problems
        raise
    report.problems += warnings
    return files, report
