"""The episode cache: preprocessed demonstrations on disk, written atomically and read lazily.

A cache is a folder holding two files:

* ``manifest.json``: format version, the ``params`` stamp (preprocessing parameters and source id), the
  byte size of the data file, and one record per episode (length, goal text, task, metadata, number of
  points per frame, which optional fields are present and their shapes).
* ``episodes.h5``: one HDF5 group per episode (``ep_000000``, ...) with compressed, chunked datasets:

  | dataset | shape | dtype | meaning |
  |---|---|---|---|
  | ``points`` | ``[sum N_t, 3]`` | ``int32`` | world-frame points quantised to 0.1 mm (range +-214 km) |
  | ``offsets`` | ``[T + 1]`` | ``int64`` | frame ``t`` owns rows ``offsets[t]:offsets[t+1]`` of ``points`` |
  | ``actions`` | ``[T, A]`` | ``float32`` | raw actions |
  | ``proprio`` | ``[T, P]`` | ``float32`` | optional proprioception |
  | ``target`` | ``[T, G]`` | ``float32`` | optional goal vector |
  | ``ee_pose``, ``base_pose`` | ``[T, 7]`` | ``float32`` | optional poses (position, quaternion ``w, x, y, z``) |
  | ``rgb`` | ``[T, V, H, W, 3]`` | ``uint8`` | optional camera images, one chunk per frame and camera |
  | ``point_maps`` | ``[T, V, H, W, 3]`` | ``int32`` | optional point maps, 0.1 mm like ``points`` |

Coordinates are stored as ``int32`` steps of 0.1 mm, so nothing a depth camera sees is cropped or coarsened
by the format (format ``v1`` used ``int16``, which cut everything outside +-3.2767 m away; a ``v1`` cache is
rebuilt, never misread). Compression with byte shuffling keeps the extra high bytes nearly free.
The manifest also records each episode's coordinate extents (``fourierpc data info`` prints them).

The writer builds everything in a temporary sibling folder and renames it onto the target only when the
``with`` block ends without an exception, so a crash never leaves a half-written cache under the target
name. The manifest is written last; a missing manifest or a data file whose size differs from the one
recorded marks a torn cache ([`CorruptCacheError`][fourierpc.data.store.CorruptCacheError]).

The reader opens the HDF5 file lazily and once per process, so it can be handed to ``DataLoader``
worker processes (forked or spawned) safely; only the frames asked for are read. No pickle is used
anywhere: metadata is JSON, arrays are HDF5.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fourierpc.data.episode import _DATA, _MANIFEST, CACHE_FORMAT, _dequantize, normalize_params
from fourierpc.types import VECTOR_FIELDS

__all__ = ["CorruptCacheError", "EpisodeCache"]


class CorruptCacheError(RuntimeError):
    """An episode cache is torn, incomplete or not a cache at all."""


class EpisodeCache:
    """Lazy reader of an episode cache.

    Only the manifest is read on construction; the HDF5 file is opened on first frame access, once per
    process (a ``DataLoader`` worker opens its own handle).

    With ``memory_mb > 0`` each process keeps the decoded points (and proprioception, targets) of every
    episode it has read, up to that many megabytes, so later epochs read memory instead of decompressing
    HDF5 chunks (images and point maps are always read from disk). Episodes past the budget are read from
    disk every time.

    Args:
        path: The cache folder.
        memory_mb: Per-process budget of held episodes in MB (0: read every frame from disk).

    Raises:
        CorruptCacheError: If the folder is not a complete cache (no manifest, unreadable manifest, wrong
            format tag, or a data file whose size differs from the manifest).
    """

    def __init__(self, path: str | os.PathLike[str], memory_mb: float = 0.0) -> None:
        self.path = Path(path)
        self._manifest = _read_manifest(self.path)
        self._episodes: list[dict[str, Any]] = self._manifest["episodes"]
        self._handle: h5py.File | None = None
        self._pid: int | None = None
        self._lock = threading.Lock()
        self.memory_mb = float(memory_mb)
        self._held: dict[int, dict[str, np.ndarray]] = {}
        self._held_bytes = 0

    # -- state for pickling into DataLoader workers (the handle never travels) --
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_handle"] = None
        state["_pid"] = None
        state["_lock"] = None
        state["_held"], state["_held_bytes"] = {}, 0  # each process holds what it reads itself
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @staticmethod
    def is_valid(path: str | os.PathLike[str], params: dict[str, Any] | None = None) -> bool:
        """Whether ``path`` holds a complete cache (stamped with ``params`` when given).

        Args:
            path: The cache folder.
            params: Expected stamp; ``None`` skips the stamp check.

        Returns:
            ``False`` for a missing, torn or stale cache.
        """
        try:
            manifest = _read_manifest(Path(path))
        except CorruptCacheError:
            return False
        return params is None or manifest["params"] == normalize_params(params)

    @staticmethod
    def invalid_reason(path: str | os.PathLike[str], params: dict[str, Any] | None = None) -> str | None:
        """Why ``path`` is not a usable cache (stamped with ``params`` when given), or ``None`` when it is.

        Args:
            path: The cache folder.
            params: Expected stamp; ``None`` skips the stamp check.

        Returns:
            ``None`` for a valid cache, else one line naming the problem (missing, torn, an older format,
            or built with other parameters: the keys that differ).
        """
        try:
            manifest = _read_manifest(Path(path))
        except CorruptCacheError as err:
            return str(err)
        if params is None:
            return None
        want = normalize_params(params)
        have = manifest["params"]
        if have == want:
            return None
        keys = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
        return f"{path}: built with other parameters (differing keys: {', '.join(keys)})"

    def extent(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Coordinate extents over every stored point, ``(min xyz, max xyz)`` in metres (``None``: no points)."""
        boxes = [e["extent"] for e in self._episodes if "extent" in e]
        if not boxes:
            return None
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        return lo, hi

    @property
    def params(self) -> dict[str, Any]:
        """The stamp the cache was written with."""
        return self._manifest["params"]

    @property
    def num_episodes(self) -> int:
        """Number of episodes."""
        return len(self._episodes)

    @property
    def episode_lengths(self) -> list[int]:
        """Frames per episode."""
        return [int(e["length"]) for e in self._episodes]

    @property
    def num_frames(self) -> int:
        """Frames over all episodes."""
        return int(self._manifest["num_frames"])

    @property
    def goals(self) -> list[str]:
        """Goal text of each episode."""
        return [e["goal"] for e in self._episodes]

    @property
    def tasks(self) -> list[str]:
        """Task name of each episode."""
        return [e["task"] for e in self._episodes]

    @property
    def action_dim(self) -> int:
        """Action size ``A``."""
        return int(self._episodes[0]["action_dim"])

    @property
    def proprio_dim(self) -> int:
        """Proprioception size ``P`` (0 when absent)."""
        return int(self._episodes[0].get("proprio_dim", 0))

    @property
    def target_dim(self) -> int:
        """Goal-vector size ``G`` (0 when absent)."""
        return int(self._episodes[0].get("target_dim", 0))

    @property
    def rgb_shape(self) -> tuple[int, ...] | None:
        """``(V, H, W, 3)`` of the stored images, or ``None``."""
        shape = self._episodes[0].get("rgb_shape")
        return tuple(shape) if shape is not None else None

    @property
    def point_maps_shape(self) -> tuple[int, ...] | None:
        """``(V, H, W, 3)`` of the stored point maps, or ``None``."""
        shape = self._episodes[0].get("point_maps_shape")
        return tuple(shape) if shape is not None else None

    def num_points(self, i: int) -> list[int]:
        """Cloud size of every frame of episode ``i``."""
        return list(self._record(i)["num_points"])

    def episode(self, i: int) -> dict[str, Any]:
        """Information about episode ``i``.

        Args:
            i: Episode index.

        Returns:
            ``{"goal", "task", "meta", "length"}``.
        """
        r = self._record(i)
        return {"goal": r["goal"], "task": r["task"], "meta": r["meta"], "length": int(r["length"])}

    def _record(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self._episodes):
            raise IndexError(f"episode {i} out of range: {self.path} holds {len(self._episodes)} episodes")
        return self._episodes[i]

    def _file(self) -> h5py.File:
        pid = os.getpid()
        if self._handle is None or self._pid != pid:
            with self._lock:
                if self._handle is None or self._pid != pid:
                    path = self.path / _DATA
                    try:
                        self._handle = h5py.File(path, "r")
                    except OSError as err:
                        raise CorruptCacheError(f"cannot open cache data file {path}: {err}{_REBUILD_HINT}") from err
                    self._pid = pid
        return self._handle

    def _group(self, i: int) -> h5py.Group:
        self._record(i)
        try:
            return self._file()[f"ep_{i:06d}"]
        except (KeyError, OSError, RuntimeError, ValueError) as err:
            raise CorruptCacheError(
                f"{self.path / _DATA}: episode {i} (group ep_{i:06d}) is missing or unreadable "
                f"({type(err).__name__}: {err}){_REBUILD_HINT}"
            ) from err

    def frame(self, i: int, t: int) -> dict[str, np.ndarray | None]:
        """Read frame ``t`` of episode ``i``.

        Args:
            i: Episode index.
            t: Frame index within the episode.

        Returns:
            ``{"points": (N, 3) float32, "proprio": (P,) | None, "target": (G,) | None, "ee_pose": (7,) | None,
            "base_pose": (7,) | None,
            "rgb": (V, H, W, 3) uint8 | None, "point_maps": (V, H, W, 3) float32 | None}``.
        """
        length = int(self._record(i)["length"])
        if not 0 <= t < length:
            raise IndexError(f"frame {t} out of range: episode {i} of {self.path} has {length} frames")
        held = self._hold(i) if self.memory_mb > 0 else None
        if held is not None:
            g = self._group(i) if ("rgb" in held or "point_maps" in held) else None
            off = held["offsets"]
            out = {"points": _dequantize(held["points"][off[t] : off[t + 1]])}
            for name in VECTOR_FIELDS:
                out[name] = held[name][t] if name in held else None
            with self._lock, self._reading(i, t):
                out["rgb"] = g["rgb"][t] if g is not None and "rgb" in g else None
                out["point_maps"] = _dequantize(g["point_maps"][t]) if g is not None and "point_maps" in g else None
            return out
        g = self._group(i)
        with self._lock, self._reading(i, t):
            offsets = g["offsets"][t : t + 2]
            out: dict[str, np.ndarray | None] = {"points": _dequantize(g["points"][offsets[0] : offsets[1]])}
            for name in VECTOR_FIELDS:
                out[name] = g[name][t].astype(np.float32) if name in g else None
            out["rgb"] = g["rgb"][t] if "rgb" in g else None
            out["point_maps"] = _dequantize(g["point_maps"][t]) if "point_maps" in g else None
        return out

    def _hold(self, i: int) -> dict[str, np.ndarray] | None:
        """Episode ``i``'s decoded points, offsets, proprio and target, read once (``None`` past the budget)."""
        if i in self._held:
            return self._held[i]
        g = self._group(i)
        with self._lock, self._reading(i):
            size = int(g["points"].shape[0]) * 12 + int(g["offsets"].shape[0]) * 8
            if self._held_bytes + size > self.memory_mb * 1e6:
                return None
            held = {"points": g["points"][()], "offsets": g["offsets"][()].astype(np.int64)}
            for name in VECTOR_FIELDS:
                if name in g:
                    held[name] = g[name][()].astype(np.float32)
            for name in ("rgb", "point_maps"):
                if name in g:
                    held[name] = np.empty(0)  # a marker: read these per frame from disk
        self._held[i] = held
        self._held_bytes += sum(v.nbytes for v in held.values())
        return held

    def actions(self, i: int) -> np.ndarray:
        """All actions ``(T, A)`` float32 of episode ``i``."""
        g = self._group(i)
        with self._lock, self._reading(i):
            acts = g["actions"][()].astype(np.float32)
        if len(acts) != int(self._record(i)["length"]):
            raise CorruptCacheError(
                f"{self.path}: episode {i} has {len(acts)} actions but the manifest says length "
                f"{self._record(i)['length']}{_REBUILD_HINT}"
            )
        return acts

    def proprio(self, i: int) -> np.ndarray | None:
        """All proprioception ``(T, P)`` float32 of episode ``i``, or ``None``."""
        return self.vector(i, "proprio")

    def vector(self, i: int, name: str) -> np.ndarray | None:
        """All frames of one vector field of episode ``i``, ``(T, D)`` float32, or ``None`` when absent.

        Args:
            i: Episode index.
            name: One of ``fourierpc.types.VECTOR_FIELDS`` (``"proprio"``, ``"target"``, ``"ee_pose"``,
                ``"base_pose"``).

        Returns:
            The array, or ``None``.
        """
        if name not in VECTOR_FIELDS:
            raise KeyError(f"EpisodeCache.vector: unknown field {name!r} (known: {VECTOR_FIELDS})")
        g = self._group(i)
        with self._lock, self._reading(i):
            return g[name][()].astype(np.float32) if name in g else None

    @contextlib.contextmanager
    def _reading(self, i: int, t: int | None = None) -> Iterator[None]:
        """Turn an h5py read failure into a ``CorruptCacheError`` naming the file, episode and frame."""
        try:
            yield
        except (OSError, KeyError, RuntimeError, ValueError, IndexError) as err:
            where = f"episode {i}" + ("" if t is None else f", frame {t}")
            raise CorruptCacheError(
                f"{self.path / _DATA}: {where} is unreadable ({type(err).__name__}: {err}){_REBUILD_HINT}"
            ) from err

    def close(self) -> None:
        """Close this process's file handle (reopened on the next access)."""
        if self._handle is not None and self._pid == os.getpid():
            self._handle.close()
        self._handle = None
        self._pid = None

    def __repr__(self) -> str:
        return f"EpisodeCache({str(self.path)!r}, episodes={self.num_episodes}, frames={self.num_frames})"


_REBUILD_HINT = (
    "; the cache is damaged: delete its folder (or pass --force to `fourierpc demos`) and it is rebuilt from "
    "the source data"
)


def _read_manifest(path: Path) -> dict[str, Any]:
    manifest_path = path / _MANIFEST
    data_path = path / _DATA
    if not path.is_dir():
        raise CorruptCacheError(f"{path} is not an episode cache (no such folder)")
    if not manifest_path.is_file():
        raise CorruptCacheError(f"{path} is not a complete episode cache: {_MANIFEST} is missing (torn write?)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as err:
        raise CorruptCacheError(f"{manifest_path}: unreadable manifest ({err})") from err
    if not isinstance(manifest, dict) or manifest.get("format") != CACHE_FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise CorruptCacheError(f"{manifest_path}: format {found!r} is not {CACHE_FORMAT!r}")
    for key in ("params", "data_bytes", "num_frames", "episodes"):
        if key not in manifest:
            raise CorruptCacheError(f"{manifest_path}: key {key!r} is missing")
    if not data_path.is_file():
        raise CorruptCacheError(f"{path}: data file {_DATA} is missing")
    size = os.path.getsize(data_path)
    if size != manifest["data_bytes"]:
        raise CorruptCacheError(
            f"{data_path}: size {size} bytes differs from the {manifest['data_bytes']} bytes in the manifest (torn?)"
        )
    if not manifest["episodes"] or not math.isfinite(float(manifest["num_frames"])):
        raise CorruptCacheError(f"{manifest_path}: holds no episodes")
    return manifest
