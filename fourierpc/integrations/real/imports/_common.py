"""What the three importers share: an in-memory episode, a lazily loaded one, the mapping file and the report."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fourierpc.integrations.real.check import Problem
from fourierpc.integrations.real.format import EpisodeSource, RecordingError

__all__ = [
    "REQUIRED",
    "ArrayEpisode",
    "CameraStream",
    "ImportReport",
    "LazyEpisode",
    "MappingError",
    "load_mapping",
    "tree_signature",
]


REQUIRED: Any = object()
"""Marks a mapping key that has no default."""


class MappingError(RecordingError):
    """The mapping YAML is malformed; the message names the file and the key."""


@dataclass
class CameraStream:
    """One depth camera of an imported episode.

    Attributes:
        intrinsics: ``(3, 3)`` pinhole matrix of the depth image.
        extrinsics: Camera-to-world ``(4, 4)`` or ``(T, 4, 4)``, OpenCV axes (x right, y down, z forward).
        depth: ``T`` depth images ``(H, W)`` in millimetres (uint16, or float32 with NaN for no depth),
            or a function of the frame index returning one.
        rgb: ``T`` colour images ``(H, W, 3)`` uint8 (or a function of the frame index), or ``None``.
        pixel_center: Pixel-centre convention of ``intrinsics`` (0.0 for ROS and OpenCV calibrations).
        where: Where the depth came from (topic or key), for messages.
    """

    intrinsics: np.ndarray
    extrinsics: np.ndarray
    depth: list[np.ndarray] | Callable[[int], np.ndarray]
    rgb: list[np.ndarray] | Callable[[int], np.ndarray] | None = None
    pixel_center: float = 0.0
    where: str = ""


class ArrayEpisode(EpisodeSource):
    """An episode held in memory (what the importers produce).

    Args:
        path: The source file or folder (for the cache fingerprint).
        name: Display name (e.g. ``"demo.bag"`` or ``"dataset.zarr#3"``).
        meta: ``{"goal", "task", ...}``.
        actions: ``(T, A)``.
        states: ``(T, P)`` (``P`` may be 0).
        timestamps: ``(T,)`` seconds.
        cameras: Depth cameras by name (stacking order = insertion order).
        points: ``T`` world-frame clouds ``(N_t, 3)`` already made (or a function of the frame index).
        signature: The source's fingerprint, when already computed (episodes of one store share it).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        name: str,
        meta: dict[str, Any],
        actions: np.ndarray,
        states: np.ndarray,
        timestamps: np.ndarray,
        cameras: dict[str, CameraStream] | None = None,
        points: list[np.ndarray] | Callable[[int], np.ndarray] | None = None,
        signature: list[Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self._sig = signature
        self._name = name
        self._meta = dict(meta)
        self._arrays = {
            "actions": np.asarray(actions, dtype=np.float32),
            "states": np.asarray(states, dtype=np.float32),
            "timestamps": np.asarray(timestamps, dtype=np.float64),
        }
        self._cams = dict(cameras or {})
        self._points = points

    @property
    def name(self) -> str:
        """The display name given."""
        return self._name

    def meta(self) -> dict[str, Any]:
        """The metadata given."""
        return dict(self._meta)

    def cameras(self) -> list[str]:
        """Camera names in insertion order."""
        return list(self._cams)

    def _cam(self, cam: str) -> CameraStream:
        if cam not in self._cams:
            raise RecordingError(f"{self.name}: no camera {cam!r} (cameras: {list(self._cams)})")
        return self._cams[cam]

    def array(self, key: str) -> np.ndarray:
        """``"actions"``, ``"states"`` or ``"timestamps"``."""
        if key not in self._arrays:
            raise RecordingError(f"{self.name}: missing key {key!r}")
        return self._arrays[key]

    def shape(self, key: str) -> tuple[int, ...]:
        """Shape of an array."""
        return tuple(self.array(key).shape)

    def intrinsics(self, cam: str) -> np.ndarray:
        """The camera's ``K``."""
        return np.asarray(self._cam(cam).intrinsics, dtype=np.float64)

    def extrinsics(self, cam: str) -> np.ndarray:
        """The camera's camera-to-world transform(s)."""
        return np.asarray(self._cam(cam).extrinsics, dtype=np.float64)

    def pixel_center(self, cam: str) -> float:
        """The camera's pixel-centre convention."""
        return float(self._cam(cam).pixel_center)

    @staticmethod
    def _frame(frames: list[np.ndarray] | Callable[[int], np.ndarray], t: int, what: str) -> np.ndarray:
        if callable(frames):
            return frames(t)
        if not 0 <= t < len(frames):
            raise RecordingError(f"{what}: {len(frames)} frames, frame {t} missing")
        return frames[t]

    def depth(self, cam: str, t: int) -> np.ndarray:
        """Depth image of frame ``t`` in millimetres."""
        return self._frame(self._cam(cam).depth, t, self.where("depth", cam))

    def has_rgb(self, cam: str) -> bool:
        """Whether the camera has colour images."""
        return self._cam(cam).rgb is not None

    def rgb(self, cam: str, t: int) -> np.ndarray:
        """Colour image of frame ``t``."""
        frames = self._cam(cam).rgb
        if frames is None:
            raise RecordingError(f"{self.name}: camera {cam!r} has no colour images")
        return self._frame(frames, t, self.where("rgb", cam))

    def has_points(self) -> bool:
        """Whether clouds were given."""
        return self._points is not None

    def points(self, t: int) -> np.ndarray:
        """The given cloud of frame ``t``."""
        if self._points is None:
            raise RecordingError(f"{self.name}: holds no point clouds")
        return np.asarray(self._frame(self._points, t, self.where("points")))

    def where(self, key: str, cam: str | None = None, t: int | None = None) -> str:
        """The source and the topic or key."""
        if cam is not None and cam in self._cams and self._cams[cam].where and key == "depth":
            return f"{self.name}:{self._cams[cam].where}"
        return f"{self.name}:{key}" if cam is None else f"{self.name}:{cam}/{key}"

    def signature(self) -> list[Any]:
        """Fingerprint of the source files."""
        return [self.name, *(self._sig if self._sig is not None else tree_signature(self.path))]


class LazyEpisode(EpisodeSource):
    """An episode read from its source only when first used (so opening a folder of bags is cheap).

    Args:
        path: The source file or folder.
        name: Display name.
        load: Reads the source and returns the episode.
    """

    def __init__(self, path: str | os.PathLike[str], name: str, load: Callable[[], EpisodeSource]) -> None:
        self.path = Path(path)
        self._name = name
        self._load = load
        self._ep: EpisodeSource | None = None

    @property
    def name(self) -> str:
        """The display name given."""
        return self._name

    @property
    def loaded(self) -> EpisodeSource:
        """The episode, read on first access."""
        if self._ep is None:
            self._ep = self._load()
        return self._ep

    def close(self) -> None:
        """Drop what was read (it is read again on the next access)."""
        if self._ep is not None:
            self._ep.close()
        self._ep = None

    def meta(self) -> dict[str, Any]:  # noqa: D102 - delegated
        return self.loaded.meta()

    def cameras(self) -> list[str]:  # noqa: D102
        return self.loaded.cameras()

    def array(self, key: str) -> np.ndarray:  # noqa: D102
        return self.loaded.array(key)

    def shape(self, key: str) -> tuple[int, ...]:  # noqa: D102
        return self.loaded.shape(key)

    def intrinsics(self, cam: str) -> np.ndarray:  # noqa: D102
        return self.loaded.intrinsics(cam)

    def extrinsics(self, cam: str) -> np.ndarray:  # noqa: D102
        return self.loaded.extrinsics(cam)

    def pixel_center(self, cam: str) -> float:  # noqa: D102
        return self.loaded.pixel_center(cam)

    def depth(self, cam: str, t: int) -> np.ndarray:  # noqa: D102
        return self.loaded.depth(cam, t)

    def has_rgb(self, cam: str) -> bool:  # noqa: D102
        return self.loaded.has_rgb(cam)

    def rgb(self, cam: str, t: int) -> np.ndarray:  # noqa: D102
        return self.loaded.rgb(cam, t)

    def has_points(self) -> bool:  # noqa: D102
        return self.loaded.has_points()

    def points(self, t: int) -> np.ndarray:  # noqa: D102
        return self.loaded.points(t)

    def where(self, key: str, cam: str | None = None, t: int | None = None) -> str:  # noqa: D102
        return self.loaded.where(key, cam, t)

    def signature(self) -> list[Any]:
        """Fingerprint of the source files (without reading them)."""
        return [self.name, *tree_signature(self.path)]


def tree_signature(path: Path) -> list[Any]:
    """Sizes and modification times of a file or of every file under a folder (sorted by path).

    Args:
        path: A file or folder.

    Returns:
        ``[relative name, size, mtime_ns, ...]``.
    """
    if path.is_file():
        st = path.stat()
        return [path.name, st.st_size, st.st_mtime_ns]
    sig: list[Any] = []
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        st = f.stat()
        sig += [str(f.relative_to(path)), st.st_size, st.st_mtime_ns]
    return sig


@dataclass
class ImportReport:
    """What an importer read, and what it dropped and why.

    Attributes:
        source: The source path.
        episodes: Episodes read.
        frames: Frames kept.
        dropped: Frames (or items) dropped, by reason.
        problems: Each drop or loss as a warning naming the file, topic/key and time.
    """

    source: str
    episodes: int = 0
    frames: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    problems: list[Problem] = field(default_factory=list)

    def drop(self, reason: str, file: str, key: str, message: str, frame: int | None = None) -> None:
        """Count one drop under ``reason`` and keep its warning (the first 200 per reason)."""
        self.dropped[reason] += 1
        if self.dropped[reason] <= 200:
            self.problems.append(Problem(file, key, message, frame, "warning"))

    def merge(self, other: ImportReport) -> None:
        """Add another report's counts and warnings to this one."""
        self.episodes += other.episodes
        self.frames += other.frames
        self.dropped.update(other.dropped)
        self.problems += other.problems

    def summary(self) -> str:
        """One paragraph: episodes and frames kept, drops by reason."""
        lines = [f"{self.source}: {self.episodes} episode(s), {self.frames} frame(s) kept"]
        if self.dropped:
            lines.append("dropped: " + ", ".join(f"{n} {reason}" for reason, n in sorted(self.dropped.items())))
        else:
            lines.append("nothing dropped")
        return "\n".join(lines)


def load_mapping(
    mapping: str | os.PathLike[str] | Mapping[str, Any] | None,
    schema: Mapping[str, Any],
    what: str,
) -> dict[str, Any]:
    """Read a mapping YAML (or dict) and check it against ``schema``; fill the defaults.

    ``schema`` maps each allowed key to its default; ``REQUIRED`` marks a required key; a nested dict
    schema under ``"cameras"`` is applied to every camera entry.

    Args:
        mapping: A YAML file, a dict, or ``None`` (all defaults).
        schema: Allowed keys and defaults.
        what: The importer's name (for messages).

    Returns:
        The mapping with every default filled in, plus ``"_file"`` (where it came from).

    Raises:
        MappingError: On an unreadable file, an unknown key or a missing required key (file and key named).
    """
    if mapping is None:
        data: dict[str, Any] = {}
        where = f"<{what} defaults>"
    elif isinstance(mapping, Mapping):
        data, where = dict(mapping), f"<{what} mapping>"
    else:
        where = str(mapping)
        path = Path(mapping)
        if not path.is_file():
            raise MappingError(f"{where}: mapping file not found")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise MappingError(f"{where}: not valid YAML ({err})") from err
        if not isinstance(data, dict):
            raise MappingError(f"{where}: must hold a YAML mapping of keys, got {type(data).__name__}")
    return {**_check(data, schema, where, ""), "_file": where}


def _check(data: Mapping[str, Any], schema: Mapping[str, Any], where: str, prefix: str) -> dict[str, Any]:
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise MappingError(f"{where}: {prefix}{unknown[0]}: unknown key (allowed: {sorted(schema)})")
    out: dict[str, Any] = {}
    for key, default in schema.items():
        if key == "cameras" and isinstance(default, dict):
            cams = data.get("cameras") or {}
            if not isinstance(cams, Mapping):
                raise MappingError(f"{where}: {prefix}cameras: must map camera names to their keys")
            out["cameras"] = {}
            for name, entry in cams.items():
                if not isinstance(entry, Mapping):
                    raise MappingError(f"{where}: {prefix}cameras.{name}: must be a mapping of keys")
                out["cameras"][str(name)] = _check(entry, default, where, f"{prefix}cameras.{name}.")
            continue
        if key not in data or data[key] is None:
            if default is REQUIRED:
                raise MappingError(f"{where}: {prefix}{key}: required key missing")
            out[key] = default
        else:
            out[key] = data[key]
    return out


def stream_spec(value: Any, where: str, key: str, default_field: str | None) -> tuple[str, str | None]:
    """A state or action stream given as ``"topic"`` or ``{"topic": ..., "field": ...}``.

    Args:
        value: The mapping's value.
        where: The mapping file (for messages).
        key: ``"states"`` or ``"actions"``.
        default_field: Field used when none is given.

    Returns:
        ``(topic, field)``.

    Raises:
        MappingError: If the value has another form.
    """
    if isinstance(value, str):
        return value, default_field
    if isinstance(value, Mapping) and isinstance(value.get("topic"), str):
        extra = sorted(set(value) - {"topic", "field"})
        if extra:
            raise MappingError(f"{where}: {key}.{extra[0]}: unknown key (allowed: ['field', 'topic'])")
        return value["topic"], value.get("field", default_field)
    raise MappingError(f"{where}: {key}: must be a topic name or {{topic: ..., field: ...}}, got {value!r}")


def matrix(value: Any, shape: tuple[int, int], where: str, key: str) -> np.ndarray:
    """A matrix from the mapping, checked for shape and finiteness.

    Args:
        value: Nested lists.
        shape: Expected shape.
        where: The mapping file.
        key: Dotted key (for messages).

    Returns:
        The matrix as float64.

    Raises:
        MappingError: On a wrong shape or non-finite entries.
    """
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise MappingError(f"{where}: {key}: not a numeric matrix ({err})") from err
    if m.shape != shape or not np.isfinite(m).all():
        raise MappingError(f"{where}: {key}: must be a finite {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
    return m
