"""ROS 1 and ROS 2 bags (``.bag``, ``.db3``, ``.mcap``) into episodes, read with ``rosbags`` (no ROS install).

One bag is one episode. The mapping YAML names the topics (see the "Bring your own data" page)::

    world_frame: world                  # the frame clouds are expressed in
    cameras:
      front:
        depth: /camera/depth/image_rect_raw      # sensor_msgs/Image, 16UC1 / mono16 (mm) or 32FC1 (m),
                                                 # or CompressedImage (.../compressedDepth)
        info: /camera/depth/camera_info          # sensor_msgs/CameraInfo (K)
        rgb: /camera/color/image_raw             # optional: rgb8 / bgr8 / rgba8 / bgra8 / mono8
        frame: camera_depth_optical_frame        # optional: default the depth header's frame_id
    states: {topic: /joint_states, field: position}
    actions: {topic: /commanded_action, field: data}
    rate: 10.0            # control rate (Hz); default: the first camera's depth stamps
    align: nearest        # nearest | interpolate (states and actions; images are always nearest)
    tolerance: 0.05       # s: a stream with no message this close to a control time drops the frame
    goal: "put the peg in the hole"
    task: peg

Camera-to-world transforms come from ``/tf`` and ``/tf_static`` at each depth image's stamp (in-hand
cameras move with the chain); ROS optical frames already have the OpenCV axes the recording format uses.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc.geometry import quat_to_matrix
from fourierpc.integrations.real.format import RecordingError
from fourierpc.integrations.real.imports._common import (
    REQUIRED,
    ArrayEpisode,
    CameraStream,
    ImportReport,
    MappingError,
    load_mapping,
    stream_spec,
)

__all__ = ["ROSBAG_MAPPING", "TfBuffer", "find_bags", "read_rosbag"]

ROSBAG_MAPPING: dict[str, Any] = {
    "world_frame": "world",
    "cameras": {"depth": REQUIRED, "info": REQUIRED, "rgb": None, "frame": None},
    "states": None,
    "actions": REQUIRED,
    "rate": None,
    "align": "nearest",
    "tolerance": 0.05,
    "goal": REQUIRED,
    "task": "",
}
"""Keys of a rosbag mapping and their defaults (``REQUIRED`` where there is none)."""

_DEFAULT_FIELDS = {"sensor_msgs/msg/JointState": "position"}
_DEFAULT_FIELDS.update(
    {f"std_msgs/msg/{kind}MultiArray": "data" for kind in ("Float32", "Float64", "Int8", "Int16", "Int32", "Int64")}
)


def find_bags(path: str | os.PathLike[str]) -> list[Path]:
    """The bags under ``path``: a ``.bag`` file, a ROS 2 bag folder (or a file in one), or a folder of them.

    Args:
        path: A bag, or a folder holding bags.

    Returns:
        Bag paths (ROS 1 files, ROS 2 folders), sorted by name.

    Raises:
        RecordingError: If ``path`` holds no bag.
    """
    p = Path(path)
    if p.is_file() and p.suffix == ".bag":
        return [p]
    if p.is_file() and p.suffix in (".db3", ".mcap"):
        if not (p.parent / "metadata.yaml").is_file():
            raise RecordingError(f"{p}: a ROS 2 bag file needs the metadata.yaml of its bag folder beside it")
        return [p.parent]
    if p.is_dir() and (p / "metadata.yaml").is_file():
        return [p]
    if p.is_dir():
        bags = sorted(
            [q for q in p.glob("*.bag") if q.is_file()] + [q for q in p.iterdir() if (q / "metadata.yaml").is_file()]
        )
        if bags:
            return bags
    raise RecordingError(f"{p}: holds no ROS bag (no .bag file, no folder with metadata.yaml)")


# --------------------------------------------------------------------------------------------------------
# Messages to arrays
# --------------------------------------------------------------------------------------------------------
def _stamp(msg: Any, bag_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is not None:
        s = header.stamp
        if s.sec or s.nanosec:
            return s.sec + s.nanosec * 1e-9
    return bag_ns * 1e-9


def _compressed(msg: Any, kind: str, where: str, stamp: float) -> np.ndarray:
    """``sensor_msgs/CompressedImage``: ``compressedDepth`` PNG depth, or a PNG/JPEG colour image."""
    from PIL import Image

    fmt = str(msg.format)
    data = bytes(np.asarray(msg.data, dtype=np.uint8))
    if kind == "depth":
        if "compresseddepth" not in fmt.lower():
            raise RecordingError(
                f"{where} at t={stamp:.3f} s: compressed depth format {fmt!r} cannot be read "
                "(expected image_transport's '16UC1; compressedDepth png' or '32FC1; compressedDepth png')"
            )
        # compressed_depth_image_transport: a 12-byte header (int32 format, float32 depthQuantA, depthQuantB)
        quant = np.frombuffer(data[4:12], dtype="<f4")
        try:
            with Image.open(io.BytesIO(data[12:])) as img:
                raw = np.array(img)
        except OSError as err:
            raise RecordingError(f"{where} at t={stamp:.3f} s: compressedDepth PNG unreadable ({err})") from err
        if fmt.split(";")[0].strip().upper() == "32FC1":  # quantised inverse depth
            inv = raw.astype(np.float32)
            metres = np.where(inv > 0, quant[0] / np.maximum(inv - quant[1], 1e-12), 0.0)
            return (metres * 1000.0).astype(np.float32)
        return raw.astype(np.uint16)
    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.array(img.convert("RGB"))
    except OSError as err:
        raise RecordingError(f"{where} at t={stamp:.3f} s: compressed image ({fmt!r}) unreadable ({err})") from err


def _image(msg: Any, kind: str, where: str, stamp: float) -> np.ndarray:
    """An image message to ``(H, W)`` depth in mm (uint16 or float32) or ``(H, W, 3)`` uint8 RGB."""
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        return _compressed(msg, kind, where, stamp)
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.asarray(msg.data, dtype=np.uint8)
    if buf.size < h * step:
        raise RecordingError(f"{where} at t={stamp:.3f} s: image data holds {buf.size} bytes, {h} x {step} expected")
    rows = buf[: h * step].reshape(h, step)
    order = ">" if msg.is_bigendian else "<"
    if kind == "depth":
        if enc in ("16uc1", "mono16"):
            return rows[:, : w * 2].copy().view(f"{order}u2").reshape(h, w).astype(np.uint16)
        if enc == "32fc1":
            metres = rows[:, : w * 4].copy().view(f"{order}f4").reshape(h, w).astype(np.float32)
            return metres * np.float32(1000.0)
        raise RecordingError(
            f"{where} at t={stamp:.3f} s: depth encoding {msg.encoding!r} cannot be read "
            "(expected 16UC1 or mono16 in millimetres, or 32FC1 in metres)"
        )
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
    if enc not in channels:
        raise RecordingError(
            f"{where} at t={stamp:.3f} s: colour encoding {msg.encoding!r} cannot be read "
            f"(expected one of {sorted(channels)})"
        )
    c = channels[enc]
    img = rows[:, : w * c].reshape(h, w, c)
    if enc.startswith("bgr"):
        img = img[..., [2, 1, 0]]
    elif enc == "mono8":
        img = np.repeat(img, 3, axis=2)
    return np.array(img[..., :3], dtype=np.uint8, copy=True)


def _numbers(value: Any) -> list[float]:
    """Every number in a message (field order), skipping headers and strings."""
    if isinstance(value, np.ndarray):
        return value.astype(np.float64).ravel().tolist() if np.issubdtype(value.dtype, np.number) else []
    if isinstance(value, bool | int | float):
        return [float(value)]
    if isinstance(value, list | tuple):
        return [x for v in value for x in _numbers(v)]
    if is_dataclass(value):
        return [x for f in fields(value) if f.name not in ("header", "stamp") for x in _numbers(getattr(value, f.name))]
    return []


def _vector(msg: Any, field: str | None, where: str, stamp: float) -> np.ndarray:
    value = msg
    for part in (field or "").split(".") if field else []:
        if not hasattr(value, part):
            names = [f.name for f in fields(value)] if is_dataclass(value) else []
            raise RecordingError(f"{where} at t={stamp:.3f} s: message has no field {part!r} (fields: {names})")
        value = getattr(value, part)
    return np.asarray(_numbers(value), dtype=np.float64)


# --------------------------------------------------------------------------------------------------------
# Transforms
# --------------------------------------------------------------------------------------------------------
def _pose(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q)
    m[:3, 3] = t
    return m


class TfBuffer:
    """``/tf`` and ``/tf_static`` of a bag: parent-from-child transforms, looked up at a time.

    Args:
        tolerance: A dynamic edge with no sample within this many seconds of the time asked is missing
            (between two samples it is interpolated: linear translation, normalised-lerp rotation).
    """

    def __init__(self, tolerance: float) -> None:
        self.tolerance = float(tolerance)
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.dynamic: dict[str, tuple[str, list[float], list[np.ndarray]]] = {}
        self._sorted: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, msg: Any, static: bool) -> None:
        """Add every transform of a ``tf2_msgs/TFMessage``."""
        for tr in msg.transforms:
            parent, child = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
            tl, rot = tr.transform.translation, tr.transform.rotation
            vec = np.array([tl.x, tl.y, tl.z, rot.x, rot.y, rot.z, rot.w], dtype=np.float64)
            if static:
                self.static[child] = (parent, _pose(vec[:3], vec[3:]))
            else:
                self._sorted.pop(child, None)
                entry = self.dynamic.setdefault(child, (parent, [], []))
                entry[1].append(tr.header.stamp.sec + tr.header.stamp.nanosec * 1e-9)
                entry[2].append(vec)

    def frames(self) -> list[str]:
        """Every frame named in the buffer."""
        names = set(self.static) | set(self.dynamic)
        names |= {p for p, _ in self.static.values()} | {p for p, _, _ in self.dynamic.values()}
        return sorted(names)

    def chain(self, frame: str, world: str) -> list[str]:
        """The frames from ``frame`` up to ``world``.

        Raises:
            RecordingError: If ``frame`` is not connected to ``world``.
        """
        path, cur = [frame], frame
        while cur != world:
            edge = self.static.get(cur) or self.dynamic.get(cur)
            if edge is None or edge[0] in path:
                raise RecordingError(
                    f"no transform from camera frame {frame!r} to world frame {world!r} in /tf or /tf_static "
                    f"(frames there: {self.frames()})"
                )
            cur = edge[0]
            path.append(cur)
        return path

    def _edge(self, child: str, t: float) -> np.ndarray | None:
        if child in self.static:
            return self.static[child][1]
        if child not in self._sorted:  # sorted once, on the first lookup of the edge
            _, times, vecs = self.dynamic[child]
            order = np.argsort(np.asarray(times))
            self._sorted[child] = (np.asarray(times)[order], np.stack(vecs)[order])
        ts, vs = self._sorted[child]
        i = int(np.searchsorted(ts, t))
        if 0 < i < len(ts):
            if min(t - ts[i - 1], ts[i] - t) > self.tolerance and ts[i] - ts[i - 1] > 2 * self.tolerance:
                return None
            w = (t - ts[i - 1]) / max(ts[i] - ts[i - 1], 1e-12)
            va, vb = vs[i - 1], vs[i]
            qb = vb[3:] if np.dot(va[3:], vb[3:]) >= 0 else -vb[3:]
            return _pose((1 - w) * va[:3] + w * vb[:3], (1 - w) * va[3:] + w * qb)
        j = 0 if i == 0 else len(ts) - 1
        if abs(ts[j] - t) > self.tolerance:
            return None
        return _pose(vs[j][:3], vs[j][3:])

    def lookup(self, frame: str, world: str, t: float) -> np.ndarray | None:
        """World-from-``frame`` ``(4, 4)`` at time ``t`` (``None`` when a moving link has no sample near ``t``)."""
        m = np.eye(4)
        for child in self.chain(frame, world)[:-1]:
            e = self._edge(child, t)
            if e is None:
                return None
            m = e @ m
        return m


# --------------------------------------------------------------------------------------------------------
# Alignment
# --------------------------------------------------------------------------------------------------------
def _nearest(times: np.ndarray, t: float, tol: float) -> int | None:
    i = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1)) if len(times) > 1 else 0
    if len(times) > 1 and abs(times[i - 1] - t) <= abs(times[i] - t):
        i -= 1
    return i if abs(times[i] - t) <= tol else None


def _sample(times: np.ndarray, values: np.ndarray, t: float, tol: float, align: str) -> np.ndarray | None:
    if align == "interpolate" and len(times) > 1 and times[0] <= t <= times[-1]:
        i = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
        w = (t - times[i - 1]) / max(times[i] - times[i - 1], 1e-12)
        return (1 - w) * values[i - 1] + w * values[i]
    i = _nearest(times, t, tol)
    return None if i is None else values[i]


def read_rosbag(
    bag: str | os.PathLike[str], mapping: str | os.PathLike[str] | Mapping[str, Any]
) -> tuple[ArrayEpisode, ImportReport]:
    """Read one bag into an episode on the control clock of the mapping.

    Args:
        bag: A ROS 1 ``.bag`` file or a ROS 2 bag folder.
        mapping: The mapping YAML (or dict), see the module docstring.

    Returns:
        The episode and what was dropped.

    Raises:
        MappingError: On a malformed mapping.
        RecordingError: On a topic that is missing, a camera frame with no transform chain to the world
            frame, an unreadable image encoding, or no frame left (file, topic and time named).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    m = load_mapping(mapping, ROSBAG_MAPPING, "rosbag")
    where_map = m["_file"]
    if not m["cameras"]:
        raise MappingError(f"{where_map}: cameras: at least one camera (depth + info topics) is required")
    if m["align"] not in ("nearest", "interpolate"):
        raise MappingError(f"{where_map}: align: must be 'nearest' or 'interpolate', got {m['align']!r}")
    tol = float(m["tolerance"])
    streams = {"actions": stream_spec(m["actions"], where_map, "actions", None)}
    if m["states"] is not None:
        streams["states"] = stream_spec(m["states"], where_map, "states", None)
    bag = Path(bag)
    name = bag.name
    report = ImportReport(str(bag))
    roles: dict[str, list[tuple[str, str]]] = {}
    for cam, spec in m["cameras"].items():
        for kind in ("depth", "info", "rgb"):
            if spec[kind]:
                roles.setdefault(spec[kind], []).append((cam, kind))
    for key, (topic, _) in streams.items():
        roles.setdefault(topic, []).append((key, "vector"))
    depth: dict[str, list[tuple[float, np.ndarray, str]]] = {c: [] for c in m["cameras"]}
    rgb: dict[str, list[tuple[float, np.ndarray]]] = {c: [] for c in m["cameras"]}
    info: dict[str, np.ndarray] = {}
    vectors: dict[str, list[tuple[float, np.ndarray]]] = {k: [] for k in streams}
    tf = TfBuffer(tol)
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as err:  # rosbags raises several unrelated types for unreadable bags
        raise RecordingError(f"{bag}: not a readable ROS bag ({type(err).__name__}: {err})") from err
    try:
        present = {c.topic for c in reader.connections}
        for topic, users in roles.items():
            if topic not in present:
                who = ", ".join(f"{a}.{b}" if b != "vector" else a for a, b in users)
                raise RecordingError(
                    f"{bag}: topic {topic!r} (mapping {where_map}: {who}) is not in the bag (topics: {sorted(present)})"
                )
        wanted = [c for c in reader.connections if c.topic in roles or c.topic in ("/tf", "/tf_static")]
        for conn, bag_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic in ("/tf", "/tf_static"):
                tf.add(msg, static=conn.topic == "/tf_static")
            for user, kind in roles.get(conn.topic, []):
                stamp = _stamp(msg, bag_ns)
                where = f"{bag}:{conn.topic}"
                if kind == "depth":
                    frame = (m["cameras"][user]["frame"] or msg.header.frame_id).lstrip("/")
                    depth[user].append((stamp, _image(msg, "depth", where, stamp), frame))
                elif kind == "rgb":
                    rgb[user].append((stamp, _image(msg, "rgb", where, stamp)))
                elif kind == "info" and user not in info:
                    k = getattr(msg, "k", None)
                    k = getattr(msg, "K", None) if k is None else k
                    info[user] = np.asarray(k, dtype=np.float64).reshape(3, 3)
                elif kind == "vector":
                    field = streams[user][1] or _DEFAULT_FIELDS.get(conn.msgtype)
                    vectors[user].append((stamp, _vector(msg, field, where, stamp)))
    finally:
        reader.close()
    for cam, spec in m["cameras"].items():
        if not depth[cam]:
            raise RecordingError(f"{bag}: topic {spec['depth']!r} (camera {cam!r} depth) holds no message")
        if cam not in info:
            raise RecordingError(f"{bag}: topic {spec['info']!r} (camera {cam!r} info) holds no CameraInfo")
        if depth[cam][0][2] != m["world_frame"]:
            try:
                tf.chain(depth[cam][0][2], m["world_frame"])
            except RecordingError as err:
                raise RecordingError(f"{bag}: camera {cam!r}: {err}") from err
    arrays: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for key, items in vectors.items():
        topic = streams[key][0]
        if not items:
            raise RecordingError(f"{bag}: topic {topic!r} ({key}) holds no message")
        sizes = {len(v) for _, v in items}
        if len(sizes) > 1:
            raise RecordingError(f"{bag}: topic {topic!r} ({key}): messages differ in length {sorted(sizes)}")
        items.sort(key=lambda x: x[0])
        arrays[key] = (np.array([s for s, _ in items]), np.stack([v for _, v in items]))
    for cam in m["cameras"]:
        depth[cam].sort(key=lambda x: x[0])
        rgb[cam].sort(key=lambda x: x[0])
    first_cam = next(iter(m["cameras"]))
    dtimes = {c: np.array([s for s, _, _ in depth[c]]) for c in m["cameras"]}
    ctimes = {c: np.array([s for s, _ in rgb[c]]) for c in m["cameras"]}
    all_times = [dtimes[c] for c in m["cameras"]] + [a[0] for a in arrays.values()]
    start, stop = max(t[0] for t in all_times) - tol, min(t[-1] for t in all_times) + tol
    if m["rate"]:
        clock = np.arange(start + tol, stop - tol + 1e-9, 1.0 / float(m["rate"]))
    else:
        clock = dtimes[first_cam][(dtimes[first_cam] >= start) & (dtimes[first_cam] <= stop)]
    outside = len(dtimes[first_cam]) - int(((dtimes[first_cam] >= start) & (dtimes[first_cam] <= stop)).sum())
    if outside and not m["rate"]:
        report.drop(
            "frames outside the span every stream covers",
            str(bag),
            m["cameras"][first_cam]["depth"],
            f"{outside} depth frame(s) before the first or after the last state/action message",
        )
    keep_t, acts, sts = [], [], []
    cam_depth: dict[str, list[np.ndarray]] = {c: [] for c in m["cameras"]}
    cam_rgb: dict[str, list[np.ndarray]] = {c: [] for c in m["cameras"]}
    cam_ext: dict[str, list[np.ndarray]] = {c: [] for c in m["cameras"]}
    for tc in clock:
        row: dict[str, Any] = {}
        reason = None
        for cam, spec in m["cameras"].items():
            i = _nearest(dtimes[cam], tc, tol)
            if i is None:
                reason = ("frames without depth within the tolerance", spec["depth"], f"no depth image within {tol} s")
                break
            stamp, img, frame = depth[cam][i]
            ext = np.eye(4) if frame == m["world_frame"] else tf.lookup(frame, m["world_frame"], stamp)
            if ext is None:
                reason = ("frames with a missing transform", "/tf", f"no transform {frame!r} -> {m['world_frame']!r}")
                break
            colour = None
            if spec["rgb"]:
                j = _nearest(ctimes[cam], tc, tol) if len(ctimes[cam]) else None
                if j is None:
                    reason = ("frames without colour within the tolerance", spec["rgb"], f"no image within {tol} s")
                    break
                colour = rgb[cam][j][1]
            row[cam] = (img, colour, ext)
        if reason is None:
            for key, (times, values) in arrays.items():
                v = _sample(times, values, tc, tol, m["align"])
                if v is None:
                    reason = (
                        f"frames without {key} within the tolerance",
                        streams[key][0],
                        f"no message within {tol} s",
                    )
                    break
                row[key] = v
        if reason is not None:
            report.drop(reason[0], str(bag), reason[1], f"t={tc:.3f} s: {reason[2]}")
            continue
        keep_t.append(tc)
        acts.append(row["actions"])
        sts.append(row.get("states", np.zeros(0)))
        for cam in m["cameras"]:
            img, colour, ext = row[cam]
            cam_depth[cam].append(img)
            cam_ext[cam].append(ext)
            if colour is not None:
                cam_rgb[cam].append(colour)
    if not keep_t:
        raise RecordingError(f"{bag}: no frame left after aligning the streams (dropped: {dict(report.dropped)})")
    cams = {
        cam: CameraStream(
            intrinsics=info[cam],
            extrinsics=np.stack(cam_ext[cam]),
            depth=cam_depth[cam],
            rgb=cam_rgb[cam] if spec["rgb"] else None,
            pixel_center=0.0,
            where=spec["depth"],
        )
        for cam, spec in m["cameras"].items()
    }
    report.episodes, report.frames = 1, len(keep_t)
    meta = {"goal": str(m["goal"]), "task": str(m["task"]), "source_format": "rosbag", "bag": str(bag)}
    episode = ArrayEpisode(
        bag, name, meta, np.stack(acts), np.stack(sts).reshape(len(keep_t), -1), np.asarray(keep_t), cams
    )
    return episode, report
