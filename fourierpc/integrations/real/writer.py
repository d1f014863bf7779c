"""[`write_h5_episode`][fourierpc.integrations.real.write_h5_episode]: one episode, from any [`EpisodeSource`][fourierpc.integrations.real.EpisodeSource], as a ``fourierpc-real-v1`` HDF5 file."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from fourierpc._io import atomic_path
from fourierpc.integrations.real.check import check_episode
from fourierpc.integrations.real.format import REAL_FORMAT, EpisodeSource, RecordingError

__all__ = ["write_h5_episode"]


# --------------------------------------------------------------------------------------------------------
# Writing the recording format; converting a frame folder
# --------------------------------------------------------------------------------------------------------
def write_h5_episode(path: str | os.PathLike[str], source: EpisodeSource) -> None:
    """Write one episode in the recording format (atomically: a temporary file, then ``os.replace``).

    Args:
        path: The ``.h5`` file to write.
        source: The episode to copy (e.g. a [`FolderEpisode`][fourierpc.integrations.real.format.FolderEpisode]).

    Raises:
        RecordingError: If the source is malformed.
    """
    path = Path(path)
    problems = [p for p in check_episode(source) if p.severity == "error"]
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
