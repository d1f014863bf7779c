"""Real-robot recordings: the on-disk format, a converter, a validator and the datamodule.

[`RealRobotDataModule`][fourierpc.data.real.RealRobotDataModule] trains from either layout below.

**Recording format** (``fourierpc-real-v1``): a folder of HDF5 files, one per episode
(``episode_000000.h5``, ...; any ``*.h5`` name works, sorted by name):

| key | shape / type | meaning |
|---|---|---|
| attr ``format`` | ``"fourierpc-real-v1"`` | format tag |
| attr ``goal`` | str | goal text (e.g. ``"put the red cube in the top drawer"``) |
| attr ``task`` | str | task name (e.g. ``"drawer"``) |
| attr ``cameras`` | JSON list of str | camera names, in the order images are stacked |
| attr ``meta`` | JSON object | free metadata (operator, robot, date, success, ...) |
| ``timestamps`` | ``(T,)`` float64 | seconds, strictly increasing |
| ``actions`` | ``(T, A)`` float32 | commanded actions |
| ``states`` | ``(T, P)`` float32 | robot state (proprioception) |
| ``cameras/<cam>/depth`` | ``(T, H, W)`` uint16 or float32 | z-depth in **millimetres**; 0, NaN or inf = no depth |
| ``cameras/<cam>/rgb`` | ``(T, H', W', 3)`` uint8 | optional colour images (own resolution allowed) |
| ``cameras/<cam>/intrinsics`` | ``(3, 3)`` | pinhole ``K`` of the depth image |
| ``cameras/<cam>/extrinsics`` | ``(4, 4)`` or ``(T, 4, 4)`` | camera-to-world, OpenCV axes (x right, y down, z forward); per frame for a moving (in-hand) camera |
| attr ``cameras/<cam>.pixel_center`` | float, default 0.0 | where ``K`` puts a pixel's centre: 0.0 for OpenCV/ROS/RealSense/ZED calibrations (pixel ``(u, v)`` centred at ``(u, v)``), 0.5 when centred at ``(u+0.5, v+0.5)`` |
| ``clouds/points``, ``clouds/offsets`` | ``(sum N_t, 3)`` float32, ``(T + 1,)`` int64 | optional world-frame clouds already made (e.g. converted from a DP3 zarr): frame ``t`` owns rows ``offsets[t]:offsets[t+1]``; an episode with clouds may have no cameras |

**Plain frame folder** (what a robot logger writes; ``fourierpc data convert`` turns it into the recording
format, or `RealRobotDataModule` reads it directly): a root folder with one subfolder per episode, each with

* ``meta.json``: ``{"goal": str, "task": str, ...more metadata}``
* ``cameras.json``: ``{"<cam>": {"intrinsics": 3x3, "extrinsics": 4x4, "pixel_center": 0.0}, ...}``
  (the file's key order is the camera order); ``extrinsics/<cam>.npy`` ``(T, 4, 4)`` overrides the
  static extrinsics of a moving camera
* ``depth/<cam>/<t:06d>.png`` 16-bit PNG in millimetres (or ``.npy``, millimetres, any numeric dtype)
* ``rgb/<cam>/<t:06d>.png`` 8-bit RGB PNG (or ``.npy`` ``(H, W, 3)`` uint8), optional
* ``states.npy`` ``(T, P)``, ``actions.npy`` ``(T, A)``, ``timestamps.npy`` ``(T,)``

Nothing in a source folder is ever modified: the converter and the datamodule only read it.

**Other sources** (ROS bags, DP3 zarr replay buffers, LeRobot datasets) are read through
[`fourierpc.data.imports`][fourierpc.data.imports] with a small mapping YAML; ``open_recording`` and
``RealRobotDataModule`` accept them directly (``mapping=``).
"""

from __future__ import annotations

import inspect
import json
import os
import warnings
import zlib
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fourierpc._io import atomic_folder, atomic_path
from fourierpc.data.base import BaseDataModule
from fourierpc.data.store import Episode, EpisodeWriter
from fourierpc.geometry import EmptyCloudError, PointCloudPreprocessor, depth_to_points

__all__ = [
    "REAL_FORMAT",
    "EpisodeSource",
    "FolderEpisode",
    "H5Episode",
    "Problem",
    "RealRobotDataModule",
    "RecordingError",
    "check_clouds",
    "check_recording",
    "convert_folder",
    "default_preprocessor",
    "open_recording",
    "output_outside",
    "preprocess_frame",
    "write_h5_episode",
]

REAL_FORMAT = "fourierpc-real-v1"
"""Format tag of a real-robot HDF5 episode."""

_IMAGE_SUFFIXES = (".png", ".npy")


class RecordingError(ValueError):
    """A real-robot recording is malformed; the message names the file, episode, frame and key."""


@dataclass(frozen=True)
class Problem:
    """One problem found by [`check_recording`][fourierpc.data.real.check_recording].

    Attributes:
        file: The file (or folder) concerned.
        key: The key or field concerned.
        message: What is wrong.
        frame: The frame index, when the problem is about one frame.
        severity: ``"error"`` (the episode cannot be used) or ``"warning"`` (it can, with losses).
    """

    file: str
    key: str
    message: str
    frame: int | None = None
    severity: str = "error"

    def __str__(self) -> str:
        where = self.file + (f" frame {self.frame}" if self.frame is not None else "")
        return f"{self.severity}: {where}: {self.key}: {self.message}"


# --------------------------------------------------------------------------------------------------------
# Reading one episode, from either layout
# --------------------------------------------------------------------------------------------------------
class EpisodeSource(ABC):
    """Read access to one recorded episode (either layout); every error names the file and key."""

    path: Path

    @property
    def name(self) -> str:
        """Display name of the episode (its file or folder)."""
        return str(self.path)

    @abstractmethod
    def meta(self) -> dict[str, Any]:
        """``{"goal", "task", ...}`` metadata."""

    @abstractmethod
    def cameras(self) -> list[str]:
        """Camera names in stacking order."""

    @abstractmethod
    def array(self, key: str) -> np.ndarray:
        """``"actions"``, ``"states"`` or ``"timestamps"``."""

    @abstractmethod
    def shape(self, key: str) -> tuple[int, ...]:
        """Shape of ``"actions"``, ``"states"`` or ``"timestamps"`` without reading the data."""

    @abstractmethod
    def intrinsics(self, cam: str) -> np.ndarray:
        """``(3, 3)`` pinhole matrix of camera ``cam``'s depth image."""

    @abstractmethod
    def extrinsics(self, cam: str) -> np.ndarray:
        """Camera-to-world ``(4, 4)`` or ``(T, 4, 4)``."""

    @abstractmethod
    def pixel_center(self, cam: str) -> float:
        """Pixel-centre convention of ``cam``'s intrinsics (0.0 OpenCV, 0.5 half-pixel)."""

    @abstractmethod
    def depth(self, cam: str, t: int) -> np.ndarray:
        """Depth image ``(H, W)`` in millimetres (raw dtype) of frame ``t``."""

    @abstractmethod
    def has_rgb(self, cam: str) -> bool:
        """Whether camera ``cam`` recorded colour images."""

    @abstractmethod
    def rgb(self, cam: str, t: int) -> np.ndarray:
        """Colour image ``(H, W, 3)`` uint8 of frame ``t``."""

    @abstractmethod
    def where(self, key: str, cam: str | None = None, t: int | None = None) -> str:
        """The file holding ``key`` (for messages)."""

    @property
    def num_frames(self) -> int:
        """Frames ``T`` (the length of ``actions``)."""
        return int(self.shape("actions")[0])

    def cam2world(self, cam: str, t: int) -> np.ndarray:
        """Camera-to-world ``(4, 4)`` of camera ``cam`` at frame ``t``."""
        e = np.asarray(self.extrinsics(cam), dtype=np.float64)
        return e if e.ndim == 2 else e[t]

    def has_points(self) -> bool:
        """Whether the episode holds world-frame clouds already made (fused with any depth cameras)."""
        return False

    def points(self, t: int) -> np.ndarray:
        """World-frame cloud ``(N, 3)`` float32 of frame ``t`` (only where ``has_points()``)."""
        raise RecordingError(f"{self.name}: holds no point clouds")

    def signature(self) -> list[Any]:
        """Cheap fingerprint of the episode's files (name, sizes, modification times) for the cache stamp."""
        return _source_signature(self)

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release open files."""

    def __enter__(self) -> EpisodeSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_json(path: Path, what: str) -> Any:
    if not path.is_file():
        raise RecordingError(f"{path}: missing file ({what})")
    try:
        return json.loads(path.read_text())
    except ValueError as err:
        raise RecordingError(f"{path}: not valid JSON ({err})") from err


def _read_image(path: Path, key: str) -> np.ndarray:
    if path.suffix == ".npy":
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise RecordingError(f"{path}: {key}: unreadable .npy ({err})") from err
    from PIL import Image

    try:
        with Image.open(path) as img:
            if key == "rgb" and img.mode != "RGB":
                img = img.convert("RGB")
            return np.array(img)
    except OSError as err:
        raise RecordingError(f"{path}: {key}: unreadable image ({err})") from err


class FolderEpisode(EpisodeSource):
    """An episode in the plain frame-folder layout.

    Args:
        path: The episode folder (holding ``meta.json``).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._meta: dict[str, Any] | None = None
        self._cams: dict[str, Any] | None = None
        self._arrays: dict[str, np.ndarray] = {}
        self._ext: dict[str, np.ndarray] = {}

    def meta(self) -> dict[str, Any]:
        """``meta.json``."""
        if self._meta is None:
            meta = _read_json(self.path / "meta.json", "episode metadata")
            if not isinstance(meta, dict):
                raise RecordingError(f"{self.path / 'meta.json'}: must hold a JSON object")
            self._meta = meta
        return self._meta

    def _cameras_json(self) -> dict[str, Any]:
        if self._cams is None:
            cams = _read_json(self.path / "cameras.json", "camera intrinsics/extrinsics")
            if not isinstance(cams, dict) or not cams:
                raise RecordingError(f"{self.path / 'cameras.json'}: must map camera names to calibrations")
            self._cams = cams
        return self._cams

    def cameras(self) -> list[str]:
        """Keys of ``cameras.json`` in file order."""
        return list(self._cameras_json())

    def _camera(self, cam: str) -> dict[str, Any]:
        entry = self._cameras_json().get(cam)
        if not isinstance(entry, dict):
            raise RecordingError(f"{self.path / 'cameras.json'}: camera {cam!r} must map to an object")
        return entry

    def _matrix(self, cam: str, key: str, size: int) -> np.ndarray:
        entry = self._camera(cam)
        if key not in entry:
            raise RecordingError(f"{self.path / 'cameras.json'}: camera {cam!r}: missing key {key!r}")
        try:
            m = np.asarray(entry[key], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise RecordingError(f"{self.path / 'cameras.json'}: camera {cam!r}: key {key!r} is not numeric") from err
        if m.shape != (size, size):
            raise RecordingError(
                f"{self.path / 'cameras.json'}: camera {cam!r}: key {key!r} must be {size}x{size}, got {m.shape}"
            )
        return m

    def _npy(self, key: str) -> np.ndarray:
        if key not in self._arrays:
            path = self.path / f"{key}.npy"
            if not path.is_file():
                raise RecordingError(f"{path}: missing file (key {key!r})")
            try:
                self._arrays[key] = np.load(path, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as err:
                raise RecordingError(f"{path}: unreadable .npy for key {key!r} ({err})") from err
        return self._arrays[key]

    def array(self, key: str) -> np.ndarray:
        """``<key>.npy`` read fully."""
        return np.array(self._npy(key))

    def shape(self, key: str) -> tuple[int, ...]:
        """Shape of ``<key>.npy`` (memory-mapped, not read)."""
        return tuple(self._npy(key).shape)

    def intrinsics(self, cam: str) -> np.ndarray:
        """``cameras.json[cam]["intrinsics"]``."""
        return self._matrix(cam, "intrinsics", 3)

    def extrinsics(self, cam: str) -> np.ndarray:
        """``extrinsics/<cam>.npy`` when present, else ``cameras.json[cam]["extrinsics"]``."""
        if cam not in self._ext:
            path = self.path / "extrinsics" / f"{cam}.npy"
            if path.is_file():
                e = np.load(path, allow_pickle=False).astype(np.float64)
                if e.ndim != 3 or e.shape[1:] != (4, 4):
                    raise RecordingError(f"{path}: extrinsics of camera {cam!r} must be (T, 4, 4), got {e.shape}")
                self._ext[cam] = e
            else:
                self._ext[cam] = self._matrix(cam, "extrinsics", 4)
        return self._ext[cam]

    def pixel_center(self, cam: str) -> float:
        """``cameras.json[cam]["pixel_center"]`` (default 0.0)."""
        return float(self._camera(cam).get("pixel_center", 0.0))

    def _frame_file(self, kind: str, cam: str, t: int) -> Path | None:
        for suffix in _IMAGE_SUFFIXES:
            path = self.path / kind / cam / f"{t:06d}{suffix}"
            if path.is_file():
                return path
        return None

    def depth(self, cam: str, t: int) -> np.ndarray:
        """``depth/<cam>/<t>.png`` (or ``.npy``)."""
        path = self._frame_file("depth", cam, t)
        if path is None:
            raise RecordingError(f"{self.where('depth', cam, t)}: missing depth image of camera {cam!r}, frame {t}")
        return _read_image(path, "depth")

    def has_rgb(self, cam: str) -> bool:
        """Whether ``rgb/<cam>/`` exists."""
        return (self.path / "rgb" / cam).is_dir()

    def rgb(self, cam: str, t: int) -> np.ndarray:
        """``rgb/<cam>/<t>.png`` (or ``.npy``)."""
        path = self._frame_file("rgb", cam, t)
        if path is None:
            raise RecordingError(f"{self.where('rgb', cam, t)}: missing RGB image of camera {cam!r}, frame {t}")
        return _read_image(path, "rgb")

    def where(self, key: str, cam: str | None = None, t: int | None = None) -> str:
        """The file holding ``key``."""
        if key in ("depth", "rgb") and cam is not None and t is not None:
            found = self._frame_file(key, cam, t)
            return str(found or self.path / key / cam / f"{t:06d}.png")
        if key in ("intrinsics", "extrinsics", "pixel_center", "cameras"):
            return str(self.path / "cameras.json")
        if key in ("goal", "task", "meta"):
            return str(self.path / "meta.json")
        return str(self.path / f"{key}.npy")


class H5Episode(EpisodeSource):
    """An episode in the recording format (one HDF5 file).

    Args:
        path: The ``.h5`` file.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as err:
            raise RecordingError(f"{self.path}: not a readable HDF5 file ({err})") from err
        fmt = self._f.attrs.get("format")
        if fmt != REAL_FORMAT:
            self._f.close()
            raise RecordingError(f"{self.path}: attribute 'format' is {fmt!r}, expected {REAL_FORMAT!r}")

    def close(self) -> None:
        """Close the file."""
        self._f.close()

    def _attr(self, key: str) -> Any:
        if key not in self._f.attrs:
            raise RecordingError(f"{self.path}: missing attribute {key!r}")
        value = self._f.attrs[key]
        return value.decode() if isinstance(value, bytes) else value

    def meta(self) -> dict[str, Any]:
        """``goal``, ``task`` and the ``meta`` JSON attribute merged."""
        meta = json.loads(self._attr("meta")) if "meta" in self._f.attrs else {}
        if not isinstance(meta, dict):
            raise RecordingError(f"{self.path}: attribute 'meta' must hold a JSON object")
        for key in ("goal", "task"):
            if key in self._f.attrs:
                meta[key] = str(self._attr(key))
        return meta

    def cameras(self) -> list[str]:
        """The ``cameras`` attribute."""
        cams = json.loads(self._attr("cameras"))
        if not isinstance(cams, list) or not all(isinstance(c, str) for c in cams) or not (cams or self.has_points()):
            raise RecordingError(f"{self.path}: attribute 'cameras' must be a non-empty JSON list of names")
        return cams

    def has_points(self) -> bool:
        """Whether ``clouds/points`` exists."""
        return "clouds/points" in self._f

    def points(self, t: int) -> np.ndarray:
        """Rows ``offsets[t]:offsets[t+1]`` of ``clouds/points``."""
        offsets = self._ds("clouds/offsets")
        if t + 1 >= offsets.shape[0]:
            raise RecordingError(
                f"{self.path}: key 'clouds/offsets' has {offsets.shape[0] - 1} frames, frame {t} missing"
            )
        a, b = (int(x) for x in offsets[t : t + 2])
        return np.asarray(self._ds("clouds/points")[a:b], dtype=np.float32)

    def _ds(self, key: str) -> h5py.Dataset:
        if key not in self._f:
            raise RecordingError(f"{self.path}: missing key {key!r}")
        return self._f[key]

    def array(self, key: str) -> np.ndarray:
        """Dataset ``key`` read fully."""
        return self._ds(key)[()]

    def shape(self, key: str) -> tuple[int, ...]:
        """Shape of dataset ``key``."""
        return tuple(self._ds(key).shape)

    def intrinsics(self, cam: str) -> np.ndarray:
        """``cameras/<cam>/intrinsics``."""
        k = np.asarray(self._ds(f"cameras/{cam}/intrinsics")[()], dtype=np.float64)
        if k.shape != (3, 3):
            raise RecordingError(f"{self.path}: key 'cameras/{cam}/intrinsics' must be (3, 3), got {k.shape}")
        return k

    def extrinsics(self, cam: str) -> np.ndarray:
        """``cameras/<cam>/extrinsics``."""
        e = np.asarray(self._ds(f"cameras/{cam}/extrinsics")[()], dtype=np.float64)
        if e.shape[-2:] != (4, 4) or e.ndim not in (2, 3):
            raise RecordingError(
                f"{self.path}: key 'cameras/{cam}/extrinsics' must be (4, 4) or (T, 4, 4), got {e.shape}"
            )
        return e

    def pixel_center(self, cam: str) -> float:
        """Attribute ``pixel_center`` of group ``cameras/<cam>`` (default 0.0)."""
        return float(self._ds(f"cameras/{cam}").attrs.get("pixel_center", 0.0))

    def depth(self, cam: str, t: int) -> np.ndarray:
        """``cameras/<cam>/depth[t]``."""
        ds = self._ds(f"cameras/{cam}/depth")
        if ds.ndim != 3:
            raise RecordingError(f"{self.path}: key 'cameras/{cam}/depth' must be (T, H, W), got {ds.shape}")
        if t >= ds.shape[0]:
            raise RecordingError(f"{self.path}: key 'cameras/{cam}/depth' has {ds.shape[0]} frames, frame {t} missing")
        return ds[t]

    def has_rgb(self, cam: str) -> bool:
        """Whether ``cameras/<cam>/rgb`` exists."""
        return f"cameras/{cam}/rgb" in self._f

    def rgb(self, cam: str, t: int) -> np.ndarray:
        """``cameras/<cam>/rgb[t]``."""
        ds = self._ds(f"cameras/{cam}/rgb")
        if t >= ds.shape[0]:
            raise RecordingError(f"{self.path}: key 'cameras/{cam}/rgb' has {ds.shape[0]} frames, frame {t} missing")
        return ds[t]

    def where(self, key: str, cam: str | None = None, t: int | None = None) -> str:
        """The ``.h5`` file and its key."""
        inner = f"cameras/{cam}/{key}" if cam is not None else key
        return f"{self.path}:{inner}"


def open_recording(
    path: str | os.PathLike[str], mapping: Any = None, source_format: str | None = None
) -> list[EpisodeSource]:
    """Open every episode under ``path`` (lazily: files are read on access).

    Args:
        path: A recording folder (``*.h5``), one ``.h5`` file, a frame-folder root (subfolders with
            ``meta.json``), one episode folder, or a source of
            [`fourierpc.data.imports`][fourierpc.data.imports] (a ROS bag or folder of bags, a DP3 zarr
            store, a LeRobot v3 folder).
        mapping: The mapping YAML (or dict) of an imported source.
        source_format: ``"rosbag"``, ``"dp3"`` or ``"lerobot"`` (default: detected from ``path``).

    Returns:
        The episodes, sorted by name.

    Raises:
        RecordingError: If ``path`` holds no episodes.
    """
    from fourierpc.data.imports import detect_format, read_source

    root = Path(path)
    fmt = source_format or detect_format(root)
    if fmt is not None:
        return read_source(root, fmt, mapping)[0]
    if root.is_file() and root.suffix == ".h5":
        return [H5Episode(root)]
    if not root.is_dir():
        raise RecordingError(f"{root}: no such recording (expected a folder or an .h5 file)")
    if (root / "meta.json").is_file():
        return [FolderEpisode(root)]
    h5s = sorted(root.glob("*.h5"))
    if h5s:
        return [H5Episode(p) for p in h5s]
    folders = sorted(p for p in root.iterdir() if p.is_dir() and (p / "meta.json").is_file())
    if folders:
        return [FolderEpisode(p) for p in folders]
    raise RecordingError(f"{root}: holds no episodes (no *.h5 files and no subfolders with meta.json)")


# --------------------------------------------------------------------------------------------------------
# Preprocessing one frame
# --------------------------------------------------------------------------------------------------------
def _depth_metres(depth_mm: np.ndarray) -> np.ndarray:
    d = np.asarray(depth_mm).astype(np.float32) / np.float32(1000.0)
    return d


def preprocess_frame(
    source: EpisodeSource,
    t: int,
    preprocessor: PointCloudPreprocessor,
    cameras: Sequence[str] | None = None,
    generator: torch.Generator | None = None,
) -> tuple[np.ndarray, dict[str, int]]:
    """Unproject and fuse the depth images of frame ``t`` and preprocess the cloud.

    Cameras may have different resolutions. The intrinsics' pixel-centre convention is honoured.

    Args:
        source: The episode.
        t: Frame index.
        preprocessor: The paper's preprocessing (max depth, crop, table removal, random + voxel downsampling).
        cameras: Cameras to fuse (default: all).
        generator: Generator of the random-downsampling stage.

    Returns:
        ``(points (N, 3) float32, stats)`` with ``stats["nonfinite_depth"]`` the NaN/inf depth pixels dropped.

    Raises:
        RecordingError: On a malformed depth image or calibration.
        EmptyCloudError: If a preprocessing stage leaves no points (the message names file and frame).
    """
    pts, depths = [], []
    if source.has_points():
        given = torch.from_numpy(np.ascontiguousarray(source.points(t)[:, :3], dtype=np.float32))
        pts.append(given)
        depths.append(torch.full((given.shape[0],), 1e-6))  # already-made clouds: never cut by max_depth
    for cam in cameras if cameras is not None else source.cameras():
        d = source.depth(cam, t)
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
            raise RecordingError(
                f"{source.where('depth', cam, t)}: depth of camera {cam!r}, frame {t} must be a 2-D numeric image, "
                f"got shape {d.shape} dtype {d.dtype}"
            )
        k = source.intrinsics(cam).copy()
        k[0, 2] += 0.5 - source.pixel_center(cam)  # depth_to_points puts pixel centres at u + 0.5
        k[1, 2] += 0.5 - source.pixel_center(cam)
        dm = torch.from_numpy(_depth_metres(d))
        p, _ = depth_to_points(dm, torch.from_numpy(k), torch.from_numpy(source.cam2world(cam, t)))
        pts.append(p.reshape(-1, 3))
        depths.append(dm.reshape(-1))
    try:
        cloud = preprocessor.from_points(torch.cat(pts), depth=torch.cat(depths), generator=generator)
    except EmptyCloudError as err:
        raise EmptyCloudError(f"{source.name}, frame {t}: {err}") from err
    stats = dict(preprocessor.last_stats)
    return cloud.cpu().numpy().astype(np.float32), stats


def _resize(images: np.ndarray, size: int | None, mode: str) -> np.ndarray:
    """``(H, W, C)`` to ``(size, size, C)`` (area for colour, nearest for point maps)."""
    if size is None or images.shape[:2] == (size, size):
        return images
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(2, 0, 1)[None].float()
    if mode == "area":
        y = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
        return y[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()
    y = F.interpolate(x, size=(size, size), mode="nearest")
    return y[0].permute(1, 2, 0).numpy()


# --------------------------------------------------------------------------------------------------------
# Writing the recording format; converting a frame folder
# --------------------------------------------------------------------------------------------------------
def write_h5_episode(path: str | os.PathLike[str], source: EpisodeSource) -> None:
    """Write one episode in the recording format (atomically: a temporary file, then ``os.replace``).

    Args:
        path: The ``.h5`` file to write.
        source: The episode to copy (e.g. a [`FolderEpisode`][fourierpc.data.real.FolderEpisode]).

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


def output_outside(src: str | os.PathLike[str], dst: str | os.PathLike[str], overwrite: bool) -> tuple[Path, Path]:
    """Check a conversion's output folder: outside the source, and new unless ``overwrite``.

    Args:
        src: The source.
        dst: The output folder.
        overwrite: Whether an existing ``dst`` may be replaced.

    Returns:
        ``(src, dst)`` resolved.

    Raises:
        RecordingError: If ``dst`` is the source or inside it.
        FileExistsError: If ``dst`` exists and ``overwrite`` is false.
    """
    src_path, dst_path = Path(src).resolve(), Path(dst).resolve()
    if dst_path == src_path or src_path in dst_path.parents:
        raise RecordingError(f"{dst_path}: output must lie outside the source {src_path} (sources are never modified)")
    if dst_path.exists() and not overwrite:
        raise FileExistsError(f"{dst_path}: already exists (pass overwrite=True / --overwrite to replace it)")
    return src_path, dst_path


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


# --------------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------------
def _is_rigid(m: np.ndarray) -> bool:
    r = m[..., :3, :3]
    eye = np.eye(3)
    ortho = np.abs(r @ np.swapaxes(r, -1, -2) - eye).max() < 1e-3
    bottom = np.abs(m[..., 3, :] - np.array([0, 0, 0, 1.0])).max() < 1e-6
    return bool(ortho and bottom and np.all(np.isfinite(m)))


def check_episode(source: EpisodeSource) -> list[Problem]:
    """Every problem of one episode (missing files or keys, shapes, dtypes, non-finite values, frames).

    Args:
        source: The episode.

    Returns:
        The problems (empty when the episode is clean). NaN/inf depth pixels are counted as warnings.
    """
    problems: list[Problem] = []

    def add(key: str, message: str, file: str | None = None, frame: int | None = None, severity: str = "error"):
        problems.append(Problem(file or source.where(key), key, message, frame, severity))

    try:
        meta = source.meta()
        if not isinstance(meta.get("goal"), str) or not meta.get("goal"):
            add("goal", "missing or empty goal text")
        if "task" in meta and not isinstance(meta["task"], str):
            add("task", f"must be a string, got {type(meta['task']).__name__}")
    except RecordingError as err:
        add("meta", str(err))
    lengths: dict[str, int] = {}
    for key, ndim in (("actions", 2), ("states", 2), ("timestamps", 1)):
        try:
            arr = source.array(key)
        except RecordingError as err:
            add(key, str(err))
            continue
        if arr.ndim != ndim or not np.issubdtype(arr.dtype, np.number):
            add(key, f"must be a numeric array with {ndim} dims, got shape {arr.shape} dtype {arr.dtype}")
            continue
        lengths[key] = arr.shape[0]
        bad = np.nonzero(~np.isfinite(arr.reshape(arr.shape[0], -1)).all(1))[0]
        for t in bad[:20]:
            add(key, "holds NaN or inf", frame=int(t))
        if key == "timestamps" and arr.shape[0] > 1:
            for t in np.nonzero(np.diff(arr) <= 0)[0][:20]:
                add(key, f"not strictly increasing ({arr[t]} then {arr[t + 1]})", frame=int(t + 1))
    if lengths and len(set(lengths.values())) > 1:
        add("actions", f"frame counts differ: {lengths}")
    t_len = lengths.get("actions", max(lengths.values(), default=0))
    if t_len == 0 and "actions" in lengths:
        add("actions", "episode has no frames")
    try:
        cams = source.cameras()
    except RecordingError as err:
        add("cameras", str(err))
        return problems
    if source.has_points():
        for t in range(t_len):
            try:
                pts = source.points(t)
            except RecordingError as err:
                add("points", str(err), frame=t)
                break
            if pts.ndim != 2 or pts.shape[1] < 3 or not np.issubdtype(pts.dtype, np.number):
                add("points", f"must be (N, 3) numbers, got shape {pts.shape} dtype {pts.dtype}", frame=t)
            elif not np.isfinite(pts[:, :3]).all():
                add("points", f"{int((~np.isfinite(pts[:, :3])).any(1).sum())} points hold NaN or inf", frame=t)
            elif pts.shape[0] == 0:
                add("points", "empty cloud", frame=t, severity="warning")
            if len(problems) > 200:
                break
    elif not cams:
        add("cameras", "no cameras and no point clouds: nothing to make a cloud from")
    for cam in cams:
        try:
            k = source.intrinsics(cam)
            if not (np.all(np.isfinite(k)) and k[0, 0] > 0 and k[1, 1] > 0 and abs(k[2, 2] - 1) < 1e-9):
                add("intrinsics", f"camera {cam!r}: not a pinhole matrix (fx, fy > 0, K[2,2] = 1): {k.tolist()}")
        except RecordingError as err:
            add("intrinsics", str(err))
        try:
            e = source.extrinsics(cam)
            if e.ndim == 3 and e.shape[0] != t_len:
                add("extrinsics", f"camera {cam!r}: {e.shape[0]} per-frame extrinsics for {t_len} frames")
            mats = e[None] if e.ndim == 2 else e
            for t, m in enumerate(mats):
                if not _is_rigid(m):
                    add(
                        "extrinsics",
                        f"camera {cam!r}: not a rigid camera-to-world transform",
                        frame=t if e.ndim == 3 else None,
                    )
                    if len(problems) > 200:
                        break
        except RecordingError as err:
            add("extrinsics", str(err))
        depth_shape = None
        for t in range(t_len):
            try:
                d = source.depth(cam, t)
            except RecordingError as err:
                add("depth", str(err), file=source.where("depth", cam, t), frame=t)
                continue
            file = source.where("depth", cam, t)
            if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
                add("depth", f"camera {cam!r}: must be a 2-D numeric image in mm, got {d.shape} {d.dtype}", file, t)
                continue
            if np.issubdtype(d.dtype, np.integer) and d.dtype != np.uint16:
                add("depth", f"camera {cam!r}: integer depth must be uint16 millimetres, got {d.dtype}", file, t)
            if depth_shape is None:
                depth_shape = d.shape
            elif d.shape != depth_shape:
                add("depth", f"camera {cam!r}: shape {d.shape} differs from frame 0's {depth_shape}", file, t)
            nonfinite = int((~np.isfinite(d)).sum()) if np.issubdtype(d.dtype, np.floating) else 0
            if nonfinite:
                add("depth", f"camera {cam!r}: {nonfinite} NaN/inf pixels (dropped)", file, t, "warning")
            finite = d[np.isfinite(d)] if nonfinite else d
            if not np.any(finite > 0):
                add("depth", f"camera {cam!r}: no valid depth pixel", file, t, "warning")
        if source.has_rgb(cam):
            rgb_shape = None
            for t in range(t_len):
                try:
                    img = source.rgb(cam, t)
                except RecordingError as err:
                    add("rgb", str(err), file=source.where("rgb", cam, t), frame=t)
                    continue
                file = source.where("rgb", cam, t)
                if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
                    add("rgb", f"camera {cam!r}: must be (H, W, 3) uint8, got {img.shape} {img.dtype}", file, t)
                    continue
                if rgb_shape is None:
                    rgb_shape = img.shape
                elif img.shape != rgb_shape:
                    add("rgb", f"camera {cam!r}: shape {img.shape} differs from frame 0's {rgb_shape}", file, t)
    return problems


def check_clouds(
    source: EpisodeSource, preprocessor: PointCloudPreprocessor, cameras: Sequence[str] | None = None
) -> list[Problem]:
    """Run the preprocessing a datamodule would run on every frame; a frame left without points is an error.

    Args:
        source: The episode.
        preprocessor: The preprocessing of the config that will train on the recording.
        cameras: Cameras to fuse (default: all).

    Returns:
        One error per frame whose cloud is empty after a stage (naming the stage), e.g. a frame whose depth
        images are all zero or NaN, or whose points all lie outside the crop box.
    """
    problems = []
    try:
        t_len = source.shape("actions")[0]
    except (RecordingError, IndexError):
        return problems
    gen = torch.Generator().manual_seed(0)
    for t in range(t_len):
        try:
            preprocess_frame(source, t, preprocessor, cameras, gen)
        except EmptyCloudError as err:
            problems.append(Problem(source.where("depth"), "depth", f"no point left after preprocessing: {err}", t))
        except RecordingError:
            continue  # reported by check_episode
        if len(problems) > 200:
            break
    return problems


_PREPROCESS_ARGS = ("max_depth", "crop_min", "crop_max", "table_height", "num_random", "voxel_size")


def default_preprocessor(**overrides: Any) -> PointCloudPreprocessor:
    """The preprocessing a ``RealRobotDataModule`` builds, from its default arguments (what ``data check`` uses).

    Args:
        **overrides: Any of ``max_depth``, ``crop_min``, ``crop_max``, ``table_height``, ``num_random``,
            ``voxel_size`` (e.g. a config's ``data.init_args``); other keys are ignored.

    Returns:
        The preprocessor.
    """
    params = inspect.signature(RealRobotDataModule.__init__).parameters
    args = {k: overrides.get(k, params[k].default) for k in _PREPROCESS_ARGS}
    return PointCloudPreprocessor(**args)


def check_recording(
    path: str | os.PathLike[str],
    preprocessor: PointCloudPreprocessor | None | bool = True,
    mapping: Any = None,
    source_format: str | None = None,
) -> list[Problem]:
    """Validate a recording (either layout) and report every problem with file and frame.

    Also checks that all episodes agree on cameras and action/state sizes, and (unless ``preprocessor`` is
    ``False``) that every frame keeps points after the preprocessing (see
    [`check_clouds`][fourierpc.data.real.check_clouds]).

    Args:
        path: Anything [`open_recording`][fourierpc.data.real.open_recording] accepts.
        preprocessor: The preprocessing to check the frames with; ``True``: ``default_preprocessor()``;
            ``False`` / ``None``: skip that check.
        mapping: The mapping YAML of an imported source (ROS bag, DP3 zarr, LeRobot).
        source_format: Its format (default: detected).

    Returns:
        All problems found (empty for a clean recording); for an imported source also a warning per frame
        or item the import drops (naming the file, topic/key and time).
    """
    from fourierpc.data.imports import LazyEpisode, detect_format, read_source

    report = None
    try:
        fmt = source_format or detect_format(path)
        if fmt is not None:
            episodes, report = read_source(path, fmt, mapping)
        else:
            episodes = open_recording(path)
    except RecordingError as err:
        return [Problem(str(path), "recording", str(err))]
    if preprocessor is True:
        preprocessor = default_preprocessor()
    problems: list[Problem] = []
    ref: dict[str, Any] | None = None
    for ep in episodes:
        if isinstance(ep, LazyEpisode):
            try:
                ep.loaded  # noqa: B018 - read the bag once; a source error is one problem, not one per key
            except RecordingError as err:
                problems.append(Problem(ep.name, "source", str(err)))
                continue
        with ep:
            found = check_episode(ep)
            problems += found
            if isinstance(preprocessor, PointCloudPreprocessor) and not any(p.severity == "error" for p in found):
                problems += check_clouds(ep, preprocessor)
            try:
                sig = {
                    "cameras": ep.cameras(),
                    "action_dim": ep.shape("actions")[1:],
                    "state_dim": ep.shape("states")[1:],
                }
            except (RecordingError, IndexError):
                continue
            if ref is None:
                ref = sig
            else:
                for key, value in sig.items():
                    if value != ref[key]:
                        problems.append(Problem(ep.name, key, f"{value} differs from the first episode's {ref[key]}"))
    if report is not None:
        problems += report.problems
    return problems


# --------------------------------------------------------------------------------------------------------
# The datamodule
# --------------------------------------------------------------------------------------------------------
def _source_signature(ep: EpisodeSource) -> list[Any]:
    """Cheap fingerprint of an episode's files (name, size, modification time) for the cache stamp."""
    files = [ep.path] if ep.path.is_file() else [ep.path / n for n in ("meta.json", "cameras.json", "actions.npy")]
    sig: list[Any] = [ep.path.name]
    for f in files:
        if f.exists():
            st = f.stat()
            sig += [st.st_size, st.st_mtime_ns]
    return sig


class RealRobotDataModule(BaseDataModule):
    """Train on real-robot recordings (either layout), preprocessed with the paper's settings.

    Args:
        recording_dir: The recording (folder of ``.h5`` episodes or a frame-folder root), or an imported
            source: a ROS bag or folder of bags, a DP3 zarr store, a LeRobot v3 folder (with ``mapping``).
        paths: Several recordings or sources, trained on together (instead of ``recording_dir``).
        mapping: The mapping YAML of imported sources (see [`fourierpc.data.imports`][fourierpc.data.imports]).
        source_format: ``"rosbag"``, ``"dp3"`` or ``"lerobot"`` (default: detected per path).
        cache_dir: Episode cache folder (default: ``<recording_dir>.cache`` beside the (first) recording; the
            recording itself is never written to).
        cameras: Cameras to use (default: all, in the recording's order).
        max_depth: Drop points farther than this camera depth (m).
        crop_min: Workspace box lower corner (m, world frame), or ``None``.
        crop_max: Workspace box upper corner (m, world frame), or ``None``.
        table_height: Remove the table plane at this world z (m), or ``None``.
        num_random: Random downsampling size before voxelisation.
        voxel_size: Voxel edge (m).
        skip_empty: Skip (with a warning) frames whose cloud is empty after cropping instead of failing.
        use_rgb: Store camera images for RGB encoders.
        use_point_maps: Store per-camera world-frame point maps for point-map encoders.
        use_states: Give the recorded ``states`` to the policy as proprioception (``False``: none, as the
            paper's policies; ``real.yaml`` sets that).
        image_size: Resize images and point maps to ``image_size x image_size`` (``None`` keeps them).
        preprocess_seed: Seed of the random downsampling (per episode and frame).
        horizon: See [`BaseDataModule`][fourierpc.data.base.BaseDataModule].
        history: See `BaseDataModule`.
        batch_size: See `BaseDataModule`.
        num_workers: See `BaseDataModule`.
        val_fraction: See `BaseDataModule`.
        split_seed: See `BaseDataModule`.
        train_transform: See `BaseDataModule`.
        max_points: See `BaseDataModule`.
        pin_memory: See `BaseDataModule`.
        persistent_workers: See `BaseDataModule`.
    """

    def __init__(
        self,
        recording_dir: str | None = None,
        paths: list[str] | None = None,
        mapping: str | None = None,
        source_format: str | None = None,
        cache_dir: str | None = None,
        cameras: list[str] | None = None,
        max_depth: float | None = 2.0,
        crop_min: list[float] | None = None,
        crop_max: list[float] | None = None,
        table_height: float | None = None,
        num_random: int | None = 32768,
        voxel_size: float | None = 0.01,
        skip_empty: bool = False,
        use_rgb: bool = True,
        use_point_maps: bool = False,
        use_states: bool = True,
        image_size: int | None = 224,
        preprocess_seed: int = 0,
        horizon: int = 20,
        history: int = 1,
        batch_size: int = 64,
        num_workers: int = 2,
        val_fraction: float = 0.1,
        split_seed: int = 0,
        train_transform: nn.Module | None = None,
        max_points: int | None = None,
        pin_memory: bool = False,
        persistent_workers: bool = True,
    ) -> None:
        if (recording_dir is None) == (not paths):
            raise ValueError(
                "RealRobotDataModule: give exactly one of recording_dir (one recording) and paths (a list), "
                f"got recording_dir={recording_dir!r}, paths={paths!r}"
            )
        self.paths = [str(recording_dir)] if recording_dir is not None else [str(x) for x in paths or []]
        self.mapping = mapping
        self.source_format = source_format
        recording = Path(self.paths[0])
        super().__init__(
            cache_dir or str(recording.parent / (recording.name + ".cache")),
            horizon=horizon,
            history=history,
            batch_size=batch_size,
            num_workers=num_workers,
            val_fraction=val_fraction,
            split_seed=split_seed,
            train_transform=train_transform,
            max_points=max_points,
            pin_memory=pin_memory,
            persistent_workers=persistent_workers,
        )
        self.recording_dir = str(recording)  # the first source (cache location, messages)
        self.preprocessor = PointCloudPreprocessor(
            max_depth=max_depth,
            crop_min=crop_min,
            crop_max=crop_max,
            table_height=table_height,
            num_random=num_random,
            voxel_size=voxel_size,
        )
        self.camera_names = list(cameras) if cameras else None
        self.skip_empty = skip_empty
        self.use_rgb = use_rgb
        self.use_point_maps = use_point_maps
        self.use_states = bool(use_states)
        self.image_size = image_size
        self.preprocess_seed = preprocess_seed
        self.depth_stats: dict[str, int] = {}
        with self._open()[0] as first:
            self.action_dim = first.shape("actions")[1] if len(first.shape("actions")) == 2 else 0
            states = first.shape("states")
            self.proprio_dim = states[1] if len(states) == 2 and self.use_states else 0
            self.target_dim = 0
            if self.camera_names is not None:
                missing = sorted(set(self.camera_names) - set(first.cameras()))
                if missing:
                    raise RecordingError(f"{first.name}: cameras {missing} not in the recording {first.cameras()}")

    def cache_params(self) -> dict[str, Any]:
        """Stamp: source fingerprint, preprocessing parameters and image options."""
        eps = self._open()
        sigs = [e.signature() for e in eps]
        for e in eps:
            e.close()
        params: dict[str, Any] = {
            "source": "real",
            "format": REAL_FORMAT,
            "recording": [str(Path(p).resolve()) for p in self.paths]
            if len(self.paths) > 1
            else str(Path(self.recording_dir).resolve()),
            "files": sigs,
            "preprocess": self.preprocessor.params(),
            "cameras": self.camera_names,
            "skip_empty": self.skip_empty,
            "use_rgb": self.use_rgb,
            "use_point_maps": self.use_point_maps,
            "use_states": self.use_states,
            "image_size": self.image_size,
            "preprocess_seed": self.preprocess_seed,
        }
        if self.mapping is not None or self.source_format is not None:  # imported sources only: old stamps hold
            mapping = self.mapping
            if mapping is not None and Path(mapping).is_file():
                mapping = Path(mapping).read_text()
            params.update(mapping=mapping, source_format=self.source_format)
        return params

    def _open(self) -> list[EpisodeSource]:
        """Every episode of every source (lazily opened)."""
        return [ep for p in self.paths for ep in open_recording(p, self.mapping, self.source_format)]

    def _episodes(self) -> Iterator[tuple[int, EpisodeSource]]:
        for i, ep in enumerate(self._open()):
            with ep:
                yield i, ep

    def build_cache(self, writer: EpisodeWriter) -> None:
        """Preprocess every frame of every episode into ``writer`` (progress bar over frames).

        Raises:
            RecordingError: On a malformed episode (file, frame and key named).
            EmptyCloudError: If a frame's cloud is empty after cropping (unless ``skip_empty``).
        """
        from tqdm.auto import tqdm

        totals = {"nonfinite_depth": 0, "nonpositive_depth": 0, "skipped_frames": 0}
        from fourierpc.data.imports import LazyEpisode

        episodes = self._open()
        # a bag is only read to be converted: counting its frames first would read every bag twice
        num = None if any(isinstance(e, LazyEpisode) for e in episodes) else sum(e.num_frames for e in episodes)
        for e in episodes:
            e.close()
        with tqdm(total=num, desc="real-robot cache", unit="frame") as bar:
            for i, ep in self._episodes():
                episode, counts = self._convert(i, ep, bar)
                for k in totals:
                    totals[k] += counts[k]
                if episode is not None:
                    writer.add(episode)
        self.depth_stats = totals
        if totals["nonfinite_depth"] or totals["skipped_frames"]:
            warnings.warn(
                f"{self.recording_dir}: dropped {totals['nonfinite_depth']} NaN/inf depth pixels and skipped "
                f"{totals['skipped_frames']} empty frames",
                stacklevel=2,
            )

    def _convert(self, i: int, ep: EpisodeSource, bar: Any) -> tuple[Episode | None, dict[str, int]]:
        problems = [p for p in check_episode(ep) if p.severity == "error"]
        if problems:
            raise RecordingError(f"episode {i} ({ep.name}): " + "; ".join(str(p) for p in problems[:10]))
        cams = self.camera_names or ep.cameras()
        actions = np.asarray(ep.array("actions"), dtype=np.float32)
        states = np.asarray(ep.array("states"), dtype=np.float32)
        counts = {"nonfinite_depth": 0, "nonpositive_depth": 0, "skipped_frames": 0}
        keep, clouds, rgbs, maps, skipped = [], [], [], [], []
        for t in range(ep.num_frames):
            bar.update(1)
            gen = torch.Generator().manual_seed(zlib.crc32(f"{self.preprocess_seed}:{i}:{t}".encode()))
            try:
                cloud, stats = preprocess_frame(ep, t, self.preprocessor, cams, gen)
            except EmptyCloudError as err:
                if not self.skip_empty:
                    raise EmptyCloudError(f"episode {i}: {err}") from err
                warnings.warn(f"episode {i}: skipping empty frame: {err}", stacklevel=3)
                counts["skipped_frames"] += 1
                skipped.append(t)
                continue
            counts["nonfinite_depth"] += stats.get("nonfinite_depth", 0)
            counts["nonpositive_depth"] += stats.get("nonpositive_depth", 0)
            keep.append(t)
            clouds.append(cloud)
            if self.use_rgb:
                rgbs.append(self._stack_images(ep, cams, t, "rgb"))
            if self.use_point_maps:
                maps.append(self._stack_images(ep, cams, t, "point_maps"))
        if not keep:
            warnings.warn(f"episode {i} ({ep.name}): every frame was empty; episode skipped", stacklevel=3)
            return None, counts
        meta = dict(ep.meta())
        goal, task = str(meta.pop("goal", "")), str(meta.pop("task", ""))
        meta.update(source=ep.name, skipped_frames=skipped, nonfinite_depth=counts["nonfinite_depth"])
        return (
            Episode(
                points=clouds,
                actions=actions[keep],
                proprio=states[keep] if states.shape[1] and self.use_states else None,
                rgb=np.stack(rgbs) if rgbs else None,
                point_maps=np.stack(maps) if maps else None,
                goal=goal,
                task=task,
                meta=meta,
            ),
            counts,
        )

    def _stack_images(self, ep: EpisodeSource, cams: Sequence[str], t: int, kind: str) -> np.ndarray:
        out = []
        for cam in cams:
            if kind == "rgb":
                if not ep.has_rgb(cam):
                    raise RecordingError(f"{ep.name}: camera {cam!r} has no rgb images (set use_rgb=False)")
                out.append(_resize(ep.rgb(cam, t), self.image_size, "area"))
            else:
                k = ep.intrinsics(cam).copy()
                k[:2, 2] += 0.5 - ep.pixel_center(cam)
                d = ep.depth(cam, t)
                pts, valid = depth_to_points(
                    torch.from_numpy(_depth_metres(d)), torch.from_numpy(k), torch.from_numpy(ep.cam2world(cam, t))
                )
                pm = pts[0].reshape(*d.shape, 3).numpy()
                if self.preprocessor.max_depth is not None:
                    pm = np.where((_depth_metres(d) <= self.preprocessor.max_depth)[..., None], pm, 0.0)
                out.append(_resize(pm.astype(np.float32), self.image_size, "nearest"))
        shapes = {o.shape for o in out}
        if len(shapes) > 1:
            raise RecordingError(
                f"{ep.name}, frame {t}: {kind} of cameras {list(cams)} differ in size {sorted(shapes)}; set image_size"
            )
        return np.stack(out)
