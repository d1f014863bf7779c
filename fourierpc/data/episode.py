"""One demonstration ([`Episode`][fourierpc.data.episode.Episode]) and the cache writer ([`EpisodeWriter`][fourierpc.data.episode.EpisodeWriter]).

The on-disk layout they write is described in [`fourierpc.data.store`][fourierpc.data.store]; the writer builds
a cache in a temporary sibling folder and renames it onto the target only when its ``with`` block ends
without an exception.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fourierpc.types import POSE_FIELDS, VECTOR_FIELDS

__all__ = ["CACHE_FORMAT", "Episode", "EpisodeWriter", "POINT_SCALE", "normalize_params"]


CACHE_FORMAT = "fourierpc-cache-v2"


"""Format tag stored in every manifest; a cache with another tag is rebuilt."""


POINT_SCALE = 1e-4


"""Quantisation step of stored coordinates in metres (0.1 mm)."""


_QMAX = 2**31 - 1


_MANIFEST = "manifest.json"


_DATA = "episodes.h5"


_POINT_CHUNK_ROWS = 16384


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
        ee_pose: Optional ``(T, 7)`` end-effector pose (position, quaternion ``w, x, y, z``; see
            [`fourierpc.frames`][fourierpc.frames]).
        base_pose: Optional ``(T, 7)`` robot-base pose.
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
    ee_pose: np.ndarray | None = None
    base_pose: np.ndarray | None = None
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
        for name, ndim in (*((f, 2) for f in VECTOR_FIELDS), ("rgb", 5), ("point_maps", 5)):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.ndim != ndim or value.shape[0] != t:
                raise ValueError(f"{where}: key {name!r} must have {ndim} dims with T={t} first, got {value.shape}")
            if name in POSE_FIELDS and value.shape[1] != 7:
                raise ValueError(
                    f"{where}: key {name!r} must have shape (T, 7) (x, y, z, qw, qx, qy, qz), got {value.shape}"
                )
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
        for name in VECTOR_FIELDS:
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
    for key in ("action_dim", *(f"{f}_dim" for f in VECTOR_FIELDS), "rgb_shape", "point_maps_shape"):
        for i, r in enumerate(records):
            if r.get(key) != first.get(key):
                raise ValueError(
                    f"{where}: episode {i} has {key}={r.get(key)} but episode 0 has {first.get(key)} "
                    "(every episode of a cache must agree)"
                )
