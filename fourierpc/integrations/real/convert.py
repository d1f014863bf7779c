"""Frame folders to ``fourierpc-real-v1`` HDF5 episodes, validated first and written atomically; sources are only read."""

from __future__ import annotations

import os
from pathlib import Path

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.real.check import Problem
from fourierpc.integrations.real.format import FolderEpisode, RecordingError, output_outside
from fourierpc.integrations.real.preprocess import default_preprocessor
from fourierpc.integrations.real.recording import open_recording
from fourierpc.integrations.real.writer import write_checked

__all__ = ["convert_folder"]


def convert_folder(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    overwrite: bool = False,
    preprocessor: PointCloudPreprocessor | None | bool = True,
    warnings: list[Problem] | None = None,
) -> list[Path]:
    """Convert a plain frame folder into the recording format, refusing it if ``fourierpc data check`` finds errors.

    The source is only read. Every episode gets ``data check``'s checks (with ``preprocessor``: a frame
    left without points, e.g. depth all zero or all NaN, is an error); the output folder is built in a
    temporary sibling and renamed when every episode is clean, so a failure leaves no partial output.

    Args:
        src: Frame-folder root (one subfolder per episode) or one episode folder.
        dst: Output folder for ``episode_000000.h5``, ``episode_000001.h5``, ... (must not exist unless ``overwrite``).
        overwrite: Replace an existing ``dst``.
        preprocessor: The preprocessing every frame must keep points under; ``True``: ``default_preprocessor()``
            (what ``data check`` uses); ``False`` / ``None``: skip that check.
        warnings: If given, the warnings found (e.g. NaN depth pixels that will be dropped) are appended to it.

    Returns:
        The written files (under ``dst``).

    Raises:
        CheckRefused: If the episodes have errors (a ``RecordingError`` naming file, episode, frame and key).
        RecordingError: If the source is malformed or ``dst`` is unusable.
        FileExistsError: If ``dst`` exists and ``overwrite`` is false.
    """
    src_path, dst_path = output_outside(src, dst, overwrite)
    episodes = open_recording(src_path)
    if not all(isinstance(e, FolderEpisode) for e in episodes):
        raise RecordingError(f"{src_path}: is already in the recording format (HDF5); nothing to convert")
    pre = default_preprocessor() if preprocessor is True else (preprocessor or None)
    files, found = write_checked(src_path, episodes, dst_path, pre, overwrite=overwrite, desc="convert")
    if warnings is not None:
        warnings += found
    return files
