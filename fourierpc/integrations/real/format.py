"""The real-robot recording format ``fourierpc-real-v1`` and its two readers (HDF5 episodes, frame folders).

[`RealRobotDataModule`][fourierpc.integrations.real.RealRobotDataModule] trains from either layout below;
[`open_recording`][fourierpc.integrations.real.open_recording] opens either as a list of [`EpisodeSource`][fourierpc.integrations.real.EpisodeSource].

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
[`fourierpc.integrations.real.imports`][fourierpc.integrations.real.imports] with a small mapping YAML; ``open_recording`` and
``RealRobotDataModule`` accept them directly (``mapping=``).
"""

from __future__ import annotations

import json
import os
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import h5py
import numpy as np

__all__ = ["EpisodeSource", "FolderEpisode", "H5Episode", "REAL_FORMAT", "RecordingError", "output_outside"]


REAL_FORMAT = "fourierpc-real-v1"


"""Format tag of a real-robot HDF5 episode."""


_IMAGE_SUFFIXES = (".png", ".npy")


class RecordingError(ValueError):
    """A real-robot recording is malformed; the message names the file, episode, frame and key."""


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
