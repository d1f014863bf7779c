"""[`write_h5_episode`][fourierpc.integrations.real.write_h5_episode]: one episode, from any [`EpisodeSource`][fourierpc.integrations.real.EpisodeSource], as a ``fourierpc-real-v1`` HDF5 file."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from fourierpc._io import atomic_folder, atomic_path
from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.real.check import CheckRefused, Problem, RecordingCheck, check_episode
from fourierpc.integrations.real.format import REAL_FORMAT, EpisodeSource, RecordingError

__all__ = ["write_checked", "write_h5_episode"]


# --------------------------------------------------------------------------------------------------------
# Writing the recording format; converting a frame folder
# --------------------------------------------------------------------------------------------------------
def write_h5_episode(path: str | os.PathLike[str], source: EpisodeSource, check: bool = True) -> None:
    """Write one episode in the recording format (atomically: a temporary file, then ``os.replace``).

    Args:
        path: The ``.h5`` file to write.
        source: The episode to copy (e.g. a [`FolderEpisode`][fourierpc.integrations.real.format.FolderEpisode]).
        check: Run [`check_episode`][fourierpc.integrations.real.check_episode] first (``False`` when the
            caller has just checked it).

    Raises:
        RecordingError: If the source is malformed.
    """
    path = Path(path)
    problems = [p for p in check_episode(source) if p.severity == "error"] if check else []
    if problems:
        raise RecordingError(f"{source.name}: cannot convert: " + "; ".join(str(p) for p in problems))
    meta = dict(source.meta())
    goal, task = str(meta.pop("goal", "")), str(meta.pop("task", ""))
    t_len = source.num_frames
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = REAL_FORMAT
            f.attrs["goal"] = goal
            f.attrs["task"] = task
            f.attrs["cameras"] = json.dumps(source.cameras())
            f.attrs["meta"] = json.dumps(meta)
            f.create_dataset("timestamps", data=np.asarray(source.array("timestamps"), dtype=np.float64))
            f.create_dataset("actions", data=np.asarray(source.array("actions"), dtype=np.float32))
            f.create_dataset("states", data=np.asarray(source.array("states"), dtype=np.float32))
            if source.has_points():
                clouds = [np.asarray(source.points(t)[:, :3], dtype=np.float32) for t in range(t_len)]
                offsets = np.concatenate([[0], np.cumsum([len(c) for c in clouds])]).astype(np.int64)
                f.create_dataset("clouds/offsets", data=offsets)
                f.create_dataset(
                    "clouds/points",
                    data=np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32),
                    chunks=True,
                    compression="gzip",
                    compression_opts=4,
                    shuffle=True,
                )
            for cam in source.cameras():
                g = f.create_group(f"cameras/{cam}")
                g.attrs["pixel_center"] = source.pixel_center(cam)
                g.create_dataset("intrinsics", data=source.intrinsics(cam))
                g.create_dataset("extrinsics", data=source.extrinsics(cam))
                first = source.depth(cam, 0)
                dtype = np.uint16 if first.dtype == np.uint16 else np.float32
                ds = g.create_dataset(
                    "depth",
                    shape=(t_len, *first.shape),
                    dtype=dtype,
                    chunks=(1, *first.shape),
                    compression="gzip",
                    compression_opts=4,
                    shuffle=True,
                )
                for t in range(t_len):
                    ds[t] = source.depth(cam, t).astype(dtype)
                if source.has_rgb(cam):
                    first = source.rgb(cam, 0)
                    ds = g.create_dataset(
                        "rgb",
                        shape=(t_len, *first.shape),
                        dtype=np.uint8,
                        chunks=(1, *first.shape),
                        compression="gzip",
                        compression_opts=4,
                    )
                    for t in range(t_len):
                        ds[t] = source.rgb(cam, t)


def write_checked(
    source: str | os.PathLike[str],
    episodes: Sequence[EpisodeSource],
    dst: str | os.PathLike[str],
    preprocessor: PointCloudPreprocessor | None,
    overwrite: bool = False,
    desc: str = "convert",
) -> tuple[list[Path], list[Problem]]:
    """Write episodes as ``episode_000000.h5``, ... under ``dst``, refusing them all if ``data check`` finds an error.

    Every episode is checked as ``fourierpc data check`` checks it (see
    [`RecordingCheck`][fourierpc.integrations.real.check.RecordingCheck]) and written only while no error
    has been found; after the first error the remaining episodes are still checked, so that the refusal
    lists every error. The output is built in a temporary sibling folder, renamed onto ``dst`` only when
    every episode is clean, and removed otherwise: a refused conversion leaves nothing behind.

    Args:
        source: The source (for messages).
        episodes: Its episodes, in output order.
        dst: The output folder.
        preprocessor: The preprocessing every frame must keep points under, or ``None`` to skip that check.
        overwrite: Replace an existing ``dst`` (only once the new one is complete).
        desc: Label of the progress bar.

    Returns:
        The files written and the warnings found (warnings do not stop the conversion).

    Raises:
        CheckRefused: If any episode has an error (each named with its file, episode, frame and key).
        FileExistsError: If ``dst`` exists and ``overwrite`` is false.
    """
    from tqdm.auto import tqdm

    dst_path = Path(dst)
    check = RecordingCheck(preprocessor)
    with atomic_folder(dst_path, overwrite=overwrite) as tmp:
        for i, ep in enumerate(tqdm(episodes, desc=desc, unit="episode")):
            try:
                with ep:
                    check.episode(ep)
                    if not check.errors:
                        write_h5_episode(tmp / f"episode_{i:06d}.h5", ep, check=False)
            except RecordingError as err:  # a source that cannot be read at all (e.g. a damaged bag)
                check.add(Problem(ep.name, "source", str(err)))
        if check.errors:
            raise CheckRefused(str(source), check.problems)
    return sorted(dst_path.glob("*.h5")), [p for p in check.problems if p.severity != "error"]
