"""DP3-style zarr replay buffers (the 3D Diffusion Policy line) into episodes, clouds kept as they are.

A DP3 store holds every episode back to back::

    data/point_cloud   (N, P, 3) or (N, P, 6)   xyz (+ rgb) in the robot's frame, already cropped and sampled
    data/state         (N, S)
    data/action        (N, A)
    meta/episode_ends  (E,)   exclusive end index of each episode

Zarr format 2 (what DP3 writes) and 3 are both read. The mapping YAML is optional::

    points: data/point_cloud
    states: data/state          # null: no proprioception
    actions: data/action
    episode_ends: meta/episode_ends
    fps: 10.0                   # timestamps = frame / fps
    goal: null                  # default: the store's name (e.g. "metaworld_assembly")
    task: null                  # default: the same

The clouds go through the datamodule's preprocessing like any other (crop, voxel, random downsampling);
per-point colours (channels 3-5) are not kept (the episode cache stores xyz), which the report says.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc.integrations.real.format import RecordingError
from fourierpc.integrations.real.imports._common import (
    ArrayEpisode,
    ImportReport,
    MappingError,
    load_mapping,
    tree_signature,
)

__all__ = ["DP3_MAPPING", "is_dp3", "read_dp3"]

DP3_MAPPING: dict[str, Any] = {
    "points": "data/point_cloud",
    "states": "data/state",
    "actions": "data/action",
    "episode_ends": "meta/episode_ends",
    "fps": 10.0,
    "goal": None,
    "task": None,
}
"""Keys of a DP3 mapping and their defaults."""


def is_dp3(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a zarr group (format 2 or 3) with ``meta/episode_ends``."""
    p = Path(path)
    top = (p / ".zgroup").is_file() or (p / "zarr.json").is_file()
    ends = (p / "meta" / "episode_ends" / ".zarray").is_file() or (p / "meta" / "episode_ends" / "zarr.json").is_file()
    return p.is_dir() and top and ends


def _array(group: Any, key: str, src: Path, where_map: str) -> Any:
    try:
        arr = group[key]
    except KeyError:
        raise RecordingError(
            f"{src}: key {key!r} not in the zarr store (mapping {where_map}); arrays there: {_listing(group)}"
        ) from None
    if not hasattr(arr, "shape"):
        raise RecordingError(f"{src}: key {key!r} is a group, not an array")
    return arr


def _listing(group: Any) -> list[str]:
    out = []
    for name, item in group.members(max_depth=None):
        if hasattr(item, "shape"):
            out.append(name)
    return sorted(out)


def read_dp3(
    path: str | os.PathLike[str], mapping: str | os.PathLike[str] | Mapping[str, Any] | None = None
) -> tuple[list[ArrayEpisode], ImportReport]:
    """Read a DP3 zarr store into episodes (arrays are read per episode, on access).

    Args:
        path: The ``.zarr`` folder.
        mapping: Optional mapping YAML (or dict), see the module docstring.

    Returns:
        The episodes and the report (colour channels dropped, episodes without actions skipped).

    Raises:
        MappingError: On a malformed mapping.
        RecordingError: On a missing key, inconsistent lengths or malformed ``episode_ends``.
    """
    import zarr

    src = Path(path)
    m = load_mapping(mapping, DP3_MAPPING, "dp3")
    where_map = m["_file"]
    if not float(m["fps"]) > 0:
        raise MappingError(f"{where_map}: fps: must be positive, got {m['fps']!r}")
    try:
        group = zarr.open_group(str(src), mode="r")
    except Exception as err:  # zarr raises several types for a folder that is not a store
        raise RecordingError(f"{src}: not a readable zarr store ({type(err).__name__}: {err})") from err
    pts = _array(group, m["points"], src, where_map)
    acts = _array(group, m["actions"], src, where_map)
    sts = _array(group, m["states"], src, where_map) if m["states"] else None
    ends = np.asarray(_array(group, m["episode_ends"], src, where_map)[:], dtype=np.int64).ravel()
    n = pts.shape[0]
    if len(pts.shape) != 3 or pts.shape[2] < 3:
        raise RecordingError(f"{src}: key {m['points']!r} must be (N, P, 3 or 6), got {tuple(pts.shape)}")
    for key, arr in (("actions", acts), ("states", sts)):
        if arr is not None and (len(arr.shape) != 2 or arr.shape[0] != n):
            raise RecordingError(
                f"{src}: key {m[key]!r} must be ({n}, D) like {m['points']!r}'s {n} frames, got {tuple(arr.shape)}"
            )
    if len(ends) == 0 or np.any(np.diff(ends) < 0) or ends[0] < 0 or ends[-1] != n:
        raise RecordingError(
            f"{src}: key {m['episode_ends']!r} must rise from 0 to the {n} frames, got {ends[:5].tolist()}... "
            f"ending at {int(ends[-1]) if len(ends) else None}"
        )
    report = ImportReport(str(src))
    if pts.shape[2] > 3:
        report.drop(
            "colour channels not kept",
            str(src),
            m["points"],
            f"per-point channels 3-{pts.shape[2] - 1} dropped (the episode cache stores xyz)",
        )
    stem = src.name.removesuffix(".zarr")
    goal = str(m["goal"] if m["goal"] is not None else stem)
    task = str(m["task"] if m["task"] is not None else stem)
    episodes = []
    sig = tree_signature(src)
    starts = np.concatenate([[0], ends[:-1]])
    for e, (a, b) in enumerate(zip(starts.tolist(), ends.tolist())):
        if b <= a:
            report.drop("episodes without actions", str(src), m["episode_ends"], f"episode {e} has no frames")
            continue
        a_np = np.asarray(acts[a:b], dtype=np.float32)
        s_np = np.asarray(sts[a:b], dtype=np.float32) if sts is not None else np.zeros((b - a, 0), np.float32)

        def cloud(t: int, a: int = a, b: int = b, e: int = e) -> np.ndarray:
            if not 0 <= t < b - a:
                raise RecordingError(f"{src}#{e}: {b - a} frames, frame {t} missing")
            return np.asarray(pts[a + t, :, :3], dtype=np.float32)

        meta = {"goal": goal, "task": task, "source_format": "dp3", "store": str(src), "episode": e}
        episodes.append(
            ArrayEpisode(
                src,
                f"{src}#{e}",
                meta,
                a_np,
                s_np,
                np.arange(b - a, dtype=np.float64) / float(m["fps"]),
                None,
                cloud,
                sig,
            )
        )
        report.episodes += 1
        report.frames += b - a
    if not episodes:
        raise RecordingError(f"{src}: holds no episode with frames")
    return episodes, report
