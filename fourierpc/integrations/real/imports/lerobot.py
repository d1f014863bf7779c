"""LeRobot datasets (v3 layout) into episodes, read with ``pyarrow`` and ``av`` (no ``lerobot`` install).

The layout read (what lerobot's ``LeRobotDataset`` writes, 0.4.x)::

    meta/info.json                       codebase_version "v3.x", fps, features (dtype, shape), data_path, video_path
    meta/tasks.parquet                   task text -> task_index
    meta/episodes/chunk-*/file-*.parquet per episode: length, video file and from_timestamp per video key
    data/chunk-*/file-*.parquet          one row per frame: episode_index, frame_index, timestamp,
                                         task_index, observation.state, action, numeric and image columns
    videos/<key>/chunk-*/file-*.mp4      several episodes back to back (AV1 by default, or H.264 / HEVC)

Depth is read from any of three kinds of feature:

* a numeric feature of shape ``[H, W]`` (or ``[H, W, 1]``) in the data parquet, ``uint16`` millimetres or
  ``float32`` metres: what lerobot itself can record (its image and video features take 3 channels only);
  it is stored as nested lists (``datasets``' ``Array2D``), read here without ``datasets``;
* an ``image`` feature (a 16-bit PNG in the parquet);
* a ``video`` feature (gray or gray16 frames; lossy).

``depth_unit`` (metres per stored unit) defaults to the dtype's convention, as for ROS bags: integers are
millimetres (0.001), floating point values metres (1.0); give it to override.

LeRobot stores no camera calibration, so the mapping YAML gives it::

    cameras:
      front:
        depth: observation.depth.front          # a numeric [H, W] feature, an image (PNG) or a video feature
        depth_unit: null                        # metres per stored unit (default: 0.001 for integers, 1.0 for floats)
        rgb: observation.images.front           # optional, image or video feature
        intrinsics: [[615, 0, 320], [0, 615, 240], [0, 0, 1]]
        extrinsics: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]   # or a feature of 16 numbers per frame
        pixel_center: 0.0
    states: observation.state       # null: no proprioception
    actions: action
    goal: null                      # default: the episode's task text
    task: null                      # default: the dataset folder's name
    episodes: null                  # a list of episode indices to keep (default: all)
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc.integrations.real.format import RecordingError
from fourierpc.integrations.real.imports._common import (
    REQUIRED,
    ArrayEpisode,
    CameraStream,
    ImportReport,
    MappingError,
    load_mapping,
    matrix,
    tree_signature,
)

__all__ = ["LEROBOT_MAPPING", "NUMERIC_DTYPES", "is_lerobot", "read_lerobot"]

NUMERIC_DTYPES = frozenset(
    {"uint8", "uint16", "uint32", "int8", "int16", "int32", "int64", "float16", "float32", "float64"}
)
"""Feature dtypes read as numbers from the data parquet (depth ``[H, W]``, colour ``[H, W, 3]``)."""

LEROBOT_MAPPING: dict[str, Any] = {
    "cameras": {
        "depth": REQUIRED,
        "depth_unit": None,
        "rgb": None,
        "intrinsics": REQUIRED,
        "extrinsics": REQUIRED,
        "pixel_center": 0.0,
    },
    "states": "observation.state",
    "actions": "action",
    "goal": None,
    "task": None,
    "episodes": None,
}
"""Keys of a LeRobot mapping and their defaults (``REQUIRED`` where there is none)."""


def is_lerobot(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder with ``meta/info.json``."""
    return (Path(path) / "meta" / "info.json").is_file()


def _table(files: list[Path], what: str) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not files:
        raise RecordingError(f"{what}: no parquet file found")
    tables = []
    for f in files:
        try:
            tables.append(pq.read_table(f))
        except (OSError, pa.ArrowException) as err:
            raise RecordingError(f"{f}: not a readable parquet file ({err})") from err
    return pa.concat_tables(tables, promote_options="default") if len(tables) > 1 else tables[0]


def _decode_png(value: Any, root: Path, where: str) -> np.ndarray:
    from PIL import Image

    data = value.get("bytes") if isinstance(value, dict) else value
    if data is None and isinstance(value, dict) and value.get("path"):
        data = (root / value["path"]).read_bytes()
    if data is None:
        raise RecordingError(f"{where}: image cell holds neither bytes nor a path")
    with Image.open(io.BytesIO(data)) as img:
        return np.array(img)


class _Videos:
    """Decodes each video file once (lazily) and hands out the frame nearest a time."""

    def __init__(self) -> None:
        self._files: dict[tuple[Path, bool], tuple[np.ndarray, list[np.ndarray]]] = {}

    def frame(self, path: Path, t: float, depth: bool, fps: float) -> np.ndarray:
        key = (path, depth)
        if key not in self._files:
            self._files[key] = self._decode(path, depth)
        times, frames = self._files[key]
        i = int(np.argmin(np.abs(times - t)))
        if abs(times[i] - t) > 0.5 / fps + 1e-6:
            raise RecordingError(f"{path}: no video frame near t={t:.3f} s (nearest {times[i]:.3f} s)")
        return frames[i]

    @staticmethod
    def _decode(path: Path, depth: bool) -> tuple[np.ndarray, list[np.ndarray]]:
        import av

        if not path.is_file():
            raise RecordingError(f"{path}: video file missing")
        times, frames = [], []
        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                for fr in container.decode(stream):
                    times.append(float(fr.pts * stream.time_base) if fr.pts is not None else float(fr.time))
                    if depth:
                        fmt = "gray16le" if "16" in str(fr.format.name) else "gray"
                        frames.append(fr.to_ndarray(format=fmt))
                    else:
                        frames.append(fr.to_ndarray(format="rgb24"))
        except av.FFmpegError as err:
            raise RecordingError(f"{path}: video cannot be decoded ({err})") from err
        return np.asarray(times), frames


def read_lerobot(
    path: str | os.PathLike[str], mapping: str | os.PathLike[str] | Mapping[str, Any]
) -> tuple[list[ArrayEpisode], ImportReport]:
    """Read a LeRobot v3 dataset folder into episodes (images and videos decoded on access).

    Args:
        path: The dataset folder (holding ``meta/info.json``).
        mapping: The mapping YAML (or dict), see the module docstring.

    Returns:
        The episodes and the report (episodes without actions are skipped and reported).

    Raises:
        MappingError: On a malformed mapping or a feature it names that the dataset lacks.
        RecordingError: On another layout version or unreadable files (file and key named).
    """
    root = Path(path)
    m = load_mapping(mapping, LEROBOT_MAPPING, "lerobot")
    where_map = m["_file"]
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as err:
        raise RecordingError(f"{info_path}: not readable JSON ({err})") from err
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise RecordingError(
            f"{info_path}: codebase_version {version!r}: only the v3 layout is read (convert older datasets with "
            "lerobot's own v2-to-v3 converter first)"
        )
    fps = float(info.get("fps", 0) or 0)
    if fps <= 0:
        raise RecordingError(f"{info_path}: fps must be positive, got {info.get('fps')!r}")
    features: dict[str, Any] = info.get("features", {})
    if not m["cameras"]:
        raise MappingError(f"{where_map}: cameras: at least one camera with a depth feature is required")
    used = [m["actions"]] + ([m["states"]] if m["states"] else [])
    for cam, spec in m["cameras"].items():
        unit = spec["depth_unit"]
        if unit is not None and (isinstance(unit, bool) or not isinstance(unit, int | float) or not unit > 0):
            raise MappingError(
                f"{where_map}: cameras.{cam}.depth_unit: metres per stored unit, must be > 0, got {unit!r}"
            )
        used += [spec["depth"]] + ([spec["rgb"]] if spec["rgb"] else [])
        if isinstance(spec["extrinsics"], str):
            used.append(spec["extrinsics"])
    for key in used:
        if key not in features:
            raise MappingError(f"{where_map}: feature {key!r} is not in {info_path} (features: {sorted(features)})")
    data = _table(sorted((root / "data").rglob("*.parquet")), str(root / "data"))
    columns = set(data.column_names)
    for key in ["episode_index", "timestamp", *[k for k in used if features[k]["dtype"] != "video"]]:
        if key not in columns:
            raise RecordingError(f"{root / 'data'}: column {key!r} missing (columns: {sorted(columns)})")
    tasks: dict[int, str] = {}
    tasks_file = root / "meta" / "tasks.parquet"
    if tasks_file.is_file():
        t = _table([tasks_file], str(tasks_file)).to_pylist()
        for row in t:
            text = row.get("task", row.get("__index_level_0__"))
            if text is not None and "task_index" in row:
                tasks[int(row["task_index"])] = str(text)
    ep_meta: dict[int, dict[str, Any]] = {}
    ep_files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    if ep_files:
        for row in _table(ep_files, str(root / "meta" / "episodes")).to_pylist():
            ep_meta[int(row["episode_index"])] = row
    ep_col = np.asarray(data.column("episode_index").to_numpy(), dtype=np.int64)
    order_col = (
        np.asarray(data.column("frame_index").to_numpy(), dtype=np.int64)
        if "frame_index" in columns
        else np.arange(len(ep_col))
    )
    report = ImportReport(str(root))
    videos = _Videos()
    wanted = set(int(e) for e in m["episodes"]) if m["episodes"] is not None else None
    episodes: list[ArrayEpisode] = []
    sig = tree_signature(root)
    for e in sorted(set(ep_col.tolist())):
        if wanted is not None and e not in wanted:
            continue
        rows = np.nonzero(ep_col == e)[0]
        rows = rows[np.argsort(order_col[rows], kind="stable")]
        sub = data.take(rows)
        acts = np.asarray(sub.column(m["actions"]).to_pylist(), dtype=np.float32)
        if len(acts) == 0 or acts.ndim != 2:
            report.drop("episodes without actions", str(root / "data"), m["actions"], f"episode {e} has no actions")
            continue
        n = len(acts)
        states = (
            np.asarray(sub.column(m["states"]).to_pylist(), dtype=np.float32).reshape(n, -1)
            if m["states"]
            else np.zeros((n, 0), np.float32)
        )
        stamps = np.asarray(sub.column("timestamp").to_pylist(), dtype=np.float64)
        cams = {}
        for cam, spec in m["cameras"].items():
            k = matrix(spec["intrinsics"], (3, 3), where_map, f"cameras.{cam}.intrinsics")
            if isinstance(spec["extrinsics"], str):
                ext = np.asarray(sub.column(spec["extrinsics"]).to_pylist(), dtype=np.float64).reshape(n, 4, 4)
            else:
                ext = matrix(spec["extrinsics"], (4, 4), where_map, f"cameras.{cam}.extrinsics")
            cams[cam] = CameraStream(
                intrinsics=k,
                extrinsics=ext,
                depth=_frames(root, info, features, spec["depth"], sub, e, ep_meta, stamps, videos, fps, spec),
                rgb=_frames(root, info, features, spec["rgb"], sub, e, ep_meta, stamps, videos, fps, None)
                if spec["rgb"]
                else None,
                pixel_center=float(spec["pixel_center"]),
                where=spec["depth"],
            )
        task_idx = int(sub.column("task_index")[0].as_py()) if "task_index" in columns else None
        text = tasks.get(task_idx, "") if task_idx is not None else ""
        goal = str(m["goal"] if m["goal"] is not None else text)
        meta = {
            "goal": goal,
            "task": str(m["task"] if m["task"] is not None else root.name),
            "source_format": "lerobot",
            "dataset": str(root),
            "episode": int(e),
        }
        episodes.append(ArrayEpisode(root, f"{root}#episode{e}", meta, acts, states, stamps, cams, signature=sig))
        report.episodes += 1
        report.frames += n
    if not episodes:
        raise RecordingError(f"{root}: holds no episode with actions")
    return episodes, report


def _frames(
    root: Path,
    info: dict[str, Any],
    features: dict[str, Any],
    key: str,
    sub: Any,
    episode: int,
    ep_meta: dict[int, dict[str, Any]],
    stamps: np.ndarray,
    videos: _Videos,
    fps: float,
    depth_spec: Mapping[str, Any] | None,
) -> Callable[[int], np.ndarray]:
    """A frame reader for one numeric, image or video feature of one episode (depth converted to millimetres)."""
    dtype = features[key]["dtype"]
    unit = None if depth_spec is None else depth_spec["depth_unit"]

    def to_output(img: np.ndarray) -> np.ndarray:
        if depth_spec is None:
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=2)
            return np.ascontiguousarray(img[..., :3]).astype(np.uint8)
        if img.ndim == 3:
            img = img[..., 0]
        metres = float(unit) if unit is not None else (1.0 if np.issubdtype(img.dtype, np.floating) else 0.001)
        scale = metres * 1000.0  # stored unit -> mm
        if img.dtype == np.uint16 and abs(scale - 1.0) < 1e-12:
            return img
        return img.astype(np.float32) * np.float32(scale)

    if dtype in NUMERIC_DTYPES:
        return _numeric(root, features, key, sub, episode, to_output, depth_spec is not None)
    if dtype == "image":
        cells = sub.column(key).to_pylist()

        def image(t: int) -> np.ndarray:
            if not 0 <= t < len(cells):
                raise RecordingError(f"{root}#episode{episode}: {key}: {len(cells)} frames, frame {t} missing")
            return to_output(_decode_png(cells[t], root, f"{root / 'data'}: {key}, episode {episode}, frame {t}"))

        return image
    if dtype != "video":
        raise MappingError(
            f"{root}: feature {key!r} has dtype {dtype!r}; a numeric ({', '.join(sorted(NUMERIC_DTYPES))}), "
            "image or video feature is needed"
        )
    row = ep_meta.get(episode)
    if row is None:
        raise RecordingError(f"{root / 'meta' / 'episodes'}: no entry for episode {episode} (needed for {key!r})")
    template = info.get("video_path")
    if not template:
        raise RecordingError(f"{root / 'meta' / 'info.json'}: no video_path template (needed for {key!r})")
    try:
        rel = template.format(
            video_key=key,
            chunk_index=int(row[f"videos/{key}/chunk_index"]),
            file_index=int(row[f"videos/{key}/file_index"]),
        )
        start = float(row[f"videos/{key}/from_timestamp"])
    except KeyError as err:
        raise RecordingError(f"{root / 'meta' / 'episodes'}: episode {episode}: column {err} missing") from err
    file = root / rel
    is_depth = depth_spec is not None

    def video(t: int) -> np.ndarray:
        if not 0 <= t < len(stamps):
            raise RecordingError(f"{file}: episode {episode}: {len(stamps)} frames, frame {t} missing")
        return to_output(videos.frame(file, start + float(stamps[t]), is_depth, fps))

    return video


def _numeric(
    root: Path,
    features: dict[str, Any],
    key: str,
    sub: Any,
    episode: int,
    to_output: Callable[[np.ndarray], np.ndarray],
    depth: bool,
) -> Callable[[int], np.ndarray]:
    """A frame reader for a numeric image feature: one nested-list cell (``datasets``' ``Array2D``/``3D``) per row."""
    import pyarrow as pa

    shape = tuple(int(n) for n in features[key].get("shape") or ())
    ok = (len(shape) == 2 or (len(shape) == 3 and shape[-1] == 1)) if depth else (len(shape) == 3 and shape[-1] == 3)
    if not ok:
        want = "[H, W] (or [H, W, 1])" if depth else "[H, W, 3]"
        raise MappingError(
            f"{root}: feature {key!r} has shape {list(shape)}; a numeric {'depth' if depth else 'colour'} feature must be {want}"
        )
    column = sub.column(key).combine_chunks()
    if isinstance(column.type, pa.ExtensionType):  # datasets' ArrayXD type, when datasets is imported
        column = column.storage
    size = int(np.prod(shape))

    def frame(t: int) -> np.ndarray:
        where = f"{root / 'data'}: {key}, episode {episode}, frame {t}"
        if not 0 <= t < len(column):
            raise RecordingError(f"{root}#episode{episode}: {key}: {len(column)} frames, frame {t} missing")
        cell = column.slice(t, 1)
        if cell.null_count:
            raise RecordingError(f"{where}: cell is null")
        values = cell
        try:
            while (
                pa.types.is_list(values.type)
                or pa.types.is_fixed_size_list(values.type)
                or pa.types.is_large_list(values.type)
            ):
                values = values.flatten()
            arr = values.to_numpy(zero_copy_only=False)
        except (pa.ArrowException, ValueError) as err:
            raise RecordingError(f"{where}: not a nested list of numbers ({err})") from err
        if arr.size != size:
            raise RecordingError(f"{where}: {arr.size} values for the shape {list(shape)} in meta/info.json")
        return to_output(arr.reshape(shape))

    return frame
