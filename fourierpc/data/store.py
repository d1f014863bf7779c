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
import shutil
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

__all__ = [
    "CACHE_FORMAT",
    "POINT_SCALE",
    "CorruptCacheError",
    "Episode",
    "EpisodeCache",
    "EpisodeWriter",
    "normalize_params",
]

CACHE_FORMAT = "fourierpc-cache-v2"
"""Format tag stored in every manifest; a cache with another tag is rebuilt."""

POINT_SCALE = 1e-4
"""Quantisation step of stored coordinates in metres (0.1 mm)."""

_QMAX = 2**31 - 1
_MANIFEST = "manifest.json"
_DATA = "episodes.h5"
_POINT_CHUNK_ROWS = 16384


class CorruptCacheError(RuntimeError):
    """An episode cache is torn, incomplete or not a cache at all."""


def normalize_params(params: dict[str, Any]) -> dict[str, Any]:
    """Return ``params`` as it reads back from JSON (tuples become lists, numpy scalars become numbers).

    Args:
        params: A JSON-able stamp.

    Returns:
        The normalised copy, suitable for equality comparison with a stored stamp.

    Raises:
        TypeError: If ``params`` holds something JSON cannot represent.
    """
    try:
        return json.loads(json.dumps(params, sort_keys=True, default=_json_default))
    except TypeError as err:
        raise TypeError(f"cache params must be JSON-able: {err}") from err


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"object of type {type(value).__name__} is not JSON serializable")


@dataclass
class Episode:
    """One demonstration, already preprocessed.

    Attributes:
        points: Per-frame world-frame clouds, each ``(N_t, 3)`` float32 (sizes may differ between frames).
        actions: ``(T, A)`` float32 actions in raw units.
        proprio: Optional ``(T, P)`` proprioception.
        rgb: Optional ``(T, V, H, W, 3)`` uint8 camera images.
        point_maps: Optional ``(T, V, H, W, 3)`` world-frame point maps in metres (0 where no depth).
        target: Optional ``(T, G)`` goal vector.
        goal: Goal text of the episode.
        task: Task name of the episode.
        meta: JSON-able metadata (source file, seed, success, ...).
    """

    points: list[np.ndarray]
    actions: np.ndarray
    proprio: np.ndarray | None = None
    rgb: np.ndarray | None = None
    point_maps: np.ndarray | None = None
    target: np.ndarray | None = None
    goal: str = ""
    task: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        """Number of frames ``T``."""
        return int(np.asarray(self.actions).shape[0])

    def validate(self, where: str = "episode") -> None:
        """Check shapes and dtypes, raising a ``ValueError`` that names ``where`` and the key.

        Args:
            where: Description used in error messages (e.g. ``"episode 3 of /data/x"``).

        Raises:
            ValueError: On any inconsistent shape or non-finite value.
        """
        actions = np.asarray(self.actions)
        if actions.ndim != 2:
            raise ValueError(f"{where}: key 'actions' must have shape (T, A), got {actions.shape}")
        t = actions.shape[0]
        if t == 0:
            raise ValueError(f"{where}: key 'actions' is empty (an episode needs at least one frame)")
        if not np.all(np.isfinite(actions)):
            raise ValueError(f"{where}: key 'actions' holds NaN or inf")
        if len(self.points) != t:
            raise ValueError(f"{where}: key 'points' has {len(self.points)} frames but 'actions' has {t}")
        for i, p in enumerate(self.points):
            p = np.asarray(p)
            if p.ndim != 2 or p.shape[1] != 3:
                raise ValueError(f"{where}, frame {i}: key 'points' must have shape (N, 3), got {p.shape}")
            if p.shape[0] == 0:
                raise ValueError(f"{where}, frame {i}: key 'points' is an empty cloud")
        for name, ndim in (("proprio", 2), ("target", 2), ("rgb", 5), ("point_maps", 5)):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.ndim != ndim or value.shape[0] != t:
                raise ValueError(f"{where}: key {name!r} must have {ndim} dims with T={t} first, got {value.shape}")
            if name in ("rgb", "point_maps") and value.shape[-1] != 3:
                raise ValueError(f"{where}: key {name!r} must end in 3 channels (T, V, H, W, 3), got {value.shape}")
            if name == "rgb" and value.dtype != np.uint8:
                raise ValueError(f"{where}: key 'rgb' must be uint8, got {value.dtype}")
            if name != "rgb" and not np.all(np.isfinite(value)):
                raise ValueError(f"{where}: key {name!r} holds NaN or inf")


def _quantize(values: np.ndarray, where: str) -> np.ndarray:
    """Metres to int32 steps of ``POINT_SCALE``; out-of-range or non-finite values raise."""
    values = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{where}: coordinates hold NaN or inf")
    q = np.rint(values / POINT_SCALE)
    if q.size and np.abs(q).max() > _QMAX:
        limit = _QMAX * POINT_SCALE
        raise ValueError(
            f"{where}: coordinate {np.abs(values).max():.4f} m is outside the cache range +-{limit:.0f} m "
            "(crop the cloud or shift the world frame)"
        )
    return q.astype(np.int32)


def _dequantize(values: np.ndarray) -> np.ndarray:
    return (values.astype(np.float32) * np.float32(POINT_SCALE)).astype(np.float32)


class EpisodeWriter:
    """Write an episode cache atomically.

    Use as a context manager; episodes are appended to disk one by one (bounded memory). On a clean exit
    the manifest is written and the temporary folder is renamed onto ``path`` (replacing an older cache);
    on an exception the temporary folder is removed and any cache already at ``path`` is left untouched.

    Args:
        path: Target folder of the cache.
        params: The stamp (preprocessing parameters and source id), JSON-able.
        compression: HDF5 filter for the arrays (``"lzf"``: fast; ``"gzip"``: smaller).

    Example:
        >>> import numpy as np, tempfile, os
        >>> root = tempfile.mkdtemp()
        >>> ep = Episode(points=[np.zeros((4, 3), np.float32)], actions=np.zeros((1, 2), np.float32))
        >>> with EpisodeWriter(os.path.join(root, "cache"), {"source": "doc"}) as w:
        ...     w.add(ep)
        >>> EpisodeCache(os.path.join(root, "cache")).num_frames
        1
    """

    def __init__(self, path: str | os.PathLike[str], params: dict[str, Any], compression: str = "lzf") -> None:
        if compression not in ("lzf", "gzip"):
            raise ValueError(f"EpisodeWriter: compression must be 'lzf' or 'gzip', got {compression!r}")
        self.path = Path(path)
        self.params = normalize_params(params)
        self.compression = compression
        self._tmp: Path | None = None
        self._h5: h5py.File | None = None
        self._records: list[dict[str, Any]] = []

    def __enter__(self) -> EpisodeWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.tmp-", dir=self.path.parent))
        self._h5 = h5py.File(self._tmp / _DATA, "w")
        self._records = []
        return self

    @property
    def num_episodes(self) -> int:
        """Episodes written so far."""
        return len(self._records)

    def _dataset(self, group: h5py.Group, name: str, data: np.ndarray, chunks: tuple[int, ...] | bool) -> None:
        group.create_dataset(name, data=data, chunks=chunks, compression=self.compression, shuffle=True)

    def add(self, episode: Episode) -> None:
        """Append one episode.

        Args:
            episode: The episode (validated; points and point maps must lie within +-3.2767 m).

        Raises:
            RuntimeError: If called outside the ``with`` block.
            ValueError: On a malformed episode (the message names the episode index and key).
        """
        if self._h5 is None:
            raise RuntimeError("EpisodeWriter.add called outside its `with` block")
        index = len(self._records)
        where = f"episode {index} ({self.path})"
        episode.validate(where)
        t = episode.length
        group = self._h5.create_group(f"ep_{index:06d}")
        sizes = np.array([np.asarray(p).shape[0] for p in episode.points], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        quant = np.concatenate(
            [_quantize(p, f"{where}, frame {i}, key 'points'") for i, p in enumerate(episode.points)]
        )
        self._dataset(group, "points", quant, (min(_POINT_CHUNK_ROWS, len(quant)), 3))
        group.create_dataset("offsets", data=offsets)
        actions = np.asarray(episode.actions, dtype=np.float32)
        group.create_dataset("actions", data=actions)
        record: dict[str, Any] = {
            "length": t,
            "goal": str(episode.goal),
            "task": str(episode.task),
            "meta": normalize_params(dict(episode.meta)),
            "num_points": sizes.tolist(),
            "action_dim": int(actions.shape[1]),
        }
        if len(quant):
            record["extent"] = [
                (quant.min(0).astype(np.float64) * POINT_SCALE).round(4).tolist(),
                (quant.max(0).astype(np.float64) * POINT_SCALE).round(4).tolist(),
            ]
        for name in ("proprio", "target"):
            value = getattr(episode, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float32)
                group.create_dataset(name, data=value)
                record[f"{name}_dim"] = int(value.shape[1])
        if episode.rgb is not None:
            rgb = np.asarray(episode.rgb)
            self._dataset(group, "rgb", rgb, (1, 1, *rgb.shape[2:]))
            record["rgb_shape"] = list(rgb.shape[1:])
        if episode.point_maps is not None:
            pm = np.asarray(episode.point_maps)
            self._dataset(group, "point_maps", _quantize(pm, f"{where}, key 'point_maps'"), (1, 1, *pm.shape[2:]))
            record["point_maps_shape"] = list(pm.shape[1:])
        self._records.append(record)

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        assert self._tmp is not None and self._h5 is not None
        try:
            self._h5.close()
        finally:
            self._h5 = None
        if exc_type is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
            return
        try:
            self._finish()
        except BaseException:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise
        finally:
            self._tmp = None

    def _finish(self) -> None:
        assert self._tmp is not None
        if not self._records:
            raise ValueError(f"EpisodeWriter: no episodes were added to {self.path}")
        _check_consistent(self._records, str(self.path))
        manifest = {
            "format": CACHE_FORMAT,
            "params": self.params,
            "data_bytes": os.path.getsize(self._tmp / _DATA),
            "num_frames": int(sum(r["length"] for r in self._records)),
            "episodes": self._records,
        }
        tmp_manifest = self._tmp / (_MANIFEST + ".part")
        tmp_manifest.write_text(json.dumps(manifest))
        os.replace(tmp_manifest, self._tmp / _MANIFEST)
        old: Path | None = None
        if self.path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.old-", dir=self.path.parent))
            os.rmdir(old)
            os.replace(self.path, old)
        try:
            os.replace(self._tmp, self.path)
        except BaseException:
            if old is not None:
                os.replace(old, self.path)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _check_consistent(records: list[dict[str, Any]], where: str) -> None:
    """All episodes of one cache share action/proprio/target sizes and image shapes."""
    first = records[0]
    for key in ("action_dim", "proprio_dim", "target_dim", "rgb_shape", "point_maps_shape"):
        for i, r in enumerate(records):
            if r.get(key) != first.get(key):
                raise ValueError(
                    f"{where}: episode {i} has {key}={r.get(key)} but episode 0 has {first.get(key)} "
                    "(every episode of a cache must agree)"
                )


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
            ``{"points": (N, 3) float32, "proprio": (P,) | None, "target": (G,) | None,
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
            for name in ("proprio", "target"):
                out[name] = held[name][t] if name in held else None
            with self._lock, self._reading(i, t):
                out["rgb"] = g["rgb"][t] if g is not None and "rgb" in g else None
                out["point_maps"] = _dequantize(g["point_maps"][t]) if g is not None and "point_maps" in g else None
            return out
        g = self._group(i)
        with self._lock, self._reading(i, t):
            offsets = g["offsets"][t : t + 2]
            out: dict[str, np.ndarray | None] = {"points": _dequantize(g["points"][offsets[0] : offsets[1]])}
            for name in ("proprio", "target"):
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
            for name in ("proprio", "target"):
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
        g = self._group(i)
        with self._lock, self._reading(i):
            return g["proprio"][()].astype(np.float32) if "proprio" in g else None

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
