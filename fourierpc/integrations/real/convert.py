"""Frame folders to ``fourierpc-real-v1`` HDF5 episodes, validated first and written atomically; sources are only read."""

from __future__ import annotations

import os
from pathlib import Path

from fourierpc._io import atomic_folder
from fourierpc.integrations.real.format import FolderEpisode, RecordingError, output_outside
from fourierpc.integrations.real.recording import open_recording
from fourierpc.integrations.real.writer import write_h5_episode

__all__ = ["convert_folder"]


def convert_folder(src: str | os.PathLike[str], dst: str | os.PathLike[str], overwrite: bool = False) -> list[Path]:
    """Convert a plain frame folder into the recording format.

    The source is only read. The output folder is built in a temporary sibling and renamed when every
    episode converted, so a failure leaves no partial output.

    Args:
        src: Frame-folder root (one subfolder per episode) or one episode folder.
        dst: Output folder for ``episode_000000.h5``, ``episode_000001.h5``, ... (must not exist unless ``overwrite``).
        overwrite: Replace an existing ``dst``.

    Returns:
        The written files (under ``dst``).

    Raises:
        RecordingError: If the source is malformed (naming file, frame and key) or ``dst`` is unusable.
        FileExistsError: If ``dst`` exists and ``overwrite`` is false.
    """
    src_path, dst_path = output_outside(src, dst, overwrite)
    episodes = open_recording(src_path)
    if not all(isinstance(e, FolderEpisode) for e in episodes):
        raise RecordingError(f"{src_path}: is already in the recording format (HDF5); nothing to convert")
    from tqdm.auto import tqdm

    with atomic_folder(dst_path, overwrite=overwrite) as tmp:
        for i, ep in enumerate(tqdm(episodes, desc="convert", unit="episode")):
            write_h5_episode(tmp / f"episode_{i:06d}.h5", ep)
    return sorted(dst_path.glob("*.h5"))
