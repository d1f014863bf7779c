"""Bring your own recordings: ROS 1 / ROS 2 bags, DP3 zarr stores and LeRobot v3 folders made here.

Every source is written by its own library (``rosbags``, ``zarr``, ``pyarrow`` + ``av``), converted, and the
clouds compared with an independent pinhole unprojection of the depth written (or, for DP3, with the zarr
clouds themselves); states and actions are checked against the timestamps they were written at. The
readers (the ``import`` extra) are part of the test install, so these tests run, never skip, in CI.
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_data_real import H, W, intrinsics, look_down, no_downsampling, tree_hash

from fourierpc.integrations.real import (
    H5Episode,
    RealRobotDataModule,
    RecordingError,
    check_recording,
    open_recording,
    preprocess_frame,
)
from fourierpc.integrations.real.imports import MappingError, convert, detect_format, read_source, scan

FRAMES = 12  # depth at 10 Hz: t = 1.0, 1.1, ..., 2.1 s
T0 = 1.0


def depth_image(t: int) -> np.ndarray:
    """A smooth, frame-dependent depth image in millimetres (uint16), a few pixels without depth."""
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    d = (500 + 7 * rows + 3 * cols + 11 * t).astype(np.uint16)
    d[0, :2] = 0
    return d


def unproject(d_mm: np.ndarray, k: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
    """Independent reference: the pinhole formula per pixel (OpenCV centres), valid pixels, world frame."""
    d = d_mm.astype(np.float64) / 1000.0
    rows, cols = np.meshgrid(np.arange(d.shape[0]), np.arange(d.shape[1]), indexing="ij")
    pts = np.stack([(cols - k[0, 2]) / k[0, 0] * d, (rows - k[1, 2]) / k[1, 1] * d, d], -1).reshape(-1, 3)
    world = pts @ cam2world[:3, :3].T + cam2world[:3, 3]
    return world[d.reshape(-1) > 0]


def tiny_fit(tmp_path: Path, *data_args: str) -> None:
    """One-batch ``fourierpc fit`` with the shipped ``real.yaml`` (tiny sizes, no crop box) on a source."""
    from test_configs_run import TINY_MODEL, TINY_TRAINER

    from fourierpc.cli.main import main

    common = ["batch_size=2", "num_workers=0", "crop_min=null", "crop_max=null", "horizon=4"]
    args = [
        "fit",
        "--config",
        "real.yaml",
        *TINY_MODEL,
        *TINY_TRAINER,
        f"--data.init_args.cache_dir={tmp_path / 'cache'}",
    ]
    assert main([*args, *(f"--data.init_args.{a}" for a in common), *data_args]) is None


# --------------------------------------------------------------------------------------------------------
# ROS bags
# --------------------------------------------------------------------------------------------------------
BASE = look_down(0.3, -0.1, 0.0, 0.4)  # world <- base_link (static)


def hand(t_s: float) -> np.ndarray:
    """base_link <- camera optical frame (moving: an in-hand camera), linear in time."""
    return look_down(0.05 * (t_s - T0), 0.02, 0.7)


def _quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix to quaternion (x, y, z, w), robust branch selection."""
    m = r
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        return np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
    q = np.zeros(4)
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return q


def write_bag(
    path: Path,
    ros1: bool,
    encoding: str = "16UC1",
    gap: tuple[float, float] | None = (1.52, 1.78),
    with_actions: bool = True,
    camera_frame: str = "cam_optical",
    mcap: bool = False,
    compressed: bool = False,
) -> dict:
    """A bag with depth + camera info + rgb at 10 Hz, /tf_static and a moving /tf, joint states at 50 Hz
    (none inside ``gap``), and commanded actions at 10 Hz, 20 ms after each image. Returns what was written."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # the ROS 1 store leaves tf2_msgs out
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(t_s: float, frame: str):
        stamp = Time(sec=int(t_s), nanosec=int(round((t_s - int(t_s)) * 1e9)))
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    def tfs(t_s: float, parent: str, child: str, m: np.ndarray):
        q = _quat(m[:3, :3])
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t_s, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=m[0, 3], y=m[1, 3], z=m[2, 3]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    Image, Info = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CameraInfo"]
    Compressed = T["sensor_msgs/msg/CompressedImage"]
    k = intrinsics()
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3)
    written = {"depth_t": [], "states": [], "actions": []}
    msgs = []  # (t_ns, topic, msg)
    for i in range(FRAMES):
        t_s = T0 + 0.1 * i
        d = depth_image(i)
        rgb = np.full((H, W, 3), (10 * i, 100, 200), dtype=np.uint8)
        if compressed:  # image_transport's compressedDepth: 12-byte header (format, quant A, quant B) + PNG
            if encoding == "32FC1":  # quantised inverse depth, inv = A / depth_m + B
                inv = np.where(d > 0, np.round(5000.0 / np.maximum(d, 1) * 1000 + 10), 0).astype(np.uint16)
                payload, params = _png(inv), (5000.0, 10.0)
            else:
                payload, params = _png(d), (0.0, 0.0)
            head = np.array([0], "<i4").tobytes() + np.array(params, "<f4").tobytes()
            fmt = f"{encoding}; compressedDepth png"
            depth_msg = Compressed(
                header=header(t_s, camera_frame), format=fmt, data=np.frombuffer(head + payload, dtype=np.uint8)
            )
            rgb_msg = Compressed(
                header=header(t_s, camera_frame),
                format="rgb8; png compressed rgb8",
                data=np.frombuffer(_png(rgb), dtype=np.uint8),
            )
        else:
            if encoding == "32FC1":
                data = (d.astype(np.float32) / 1000).view(np.uint8).ravel()
                step = W * 4
            else:
                data, step = d.view(np.uint8).ravel(), W * 2
            depth_msg = Image(
                header=header(t_s, camera_frame),
                height=H,
                width=W,
                encoding=encoding,
                is_bigendian=0,
                step=step,
                data=data,
            )
            rgb_msg = Image(
                header=header(t_s, camera_frame),
                height=H,
                width=W,
                encoding="rgb8",
                is_bigendian=0,
                step=W * 3,
                data=rgb.ravel(),
            )
        msgs.append((t_s, "/cam/depth", depth_msg))
        msgs.append((t_s, "/cam/rgb", rgb_msg))
        info_kw = {
            "K" if ros1 else "k": k.ravel(),
            "D" if ros1 else "d": np.zeros(5),
            "R" if ros1 else "r": np.eye(3).ravel(),
            "P" if ros1 else "p": np.zeros(12),
        }
        msgs.append(
            (
                t_s,
                "/cam/info",
                Info(
                    header=header(t_s, camera_frame),
                    height=H,
                    width=W,
                    distortion_model="plumb_bob",
                    binning_x=0,
                    binning_y=0,
                    roi=T["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                    **info_kw,
                ),
            )
        )
        if with_actions:
            a = np.array([i, -i, 0.5 * i], dtype=np.float64)
            msgs.append(
                (
                    t_s + 0.02,
                    "/action",
                    T["std_msgs/msg/Float64MultiArray"](
                        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=a
                    ),
                )
            )
            written["actions"].append((t_s + 0.02, a))
        written["depth_t"].append(t_s)
    for j in range(int(0.9 / 0.02), int(2.3 / 0.02)):
        t_s = round(j * 0.02, 6)
        msgs.append(
            (t_s, "/tf", T["tf2_msgs/msg/TFMessage"](transforms=[tfs(t_s, "base_link", "cam_optical", hand(t_s))]))
        )
        if gap and gap[0] <= t_s <= gap[1]:
            continue
        q = np.array([t_s, 2 * t_s, -t_s, 0.1])
        msgs.append(
            (
                t_s,
                "/joint_states",
                T["sensor_msgs/msg/JointState"](
                    header=header(t_s, ""),
                    name=["a", "b", "c", "d"],
                    position=q,
                    velocity=np.zeros(4),
                    effort=np.zeros(4),
                ),
            )
        )
        written["states"].append((t_s, q))
    msgs.append((0.5, "/tf_static", T["tf2_msgs/msg/TFMessage"](transforms=[tfs(0.5, "world", "base_link", BASE)])))
    msgs.sort(key=lambda x: x[0])
    types = {
        "/cam/depth": Compressed if compressed else Image,
        "/cam/rgb": Compressed if compressed else Image,
        "/cam/info": Info,
        "/action": T["std_msgs/msg/Float64MultiArray"],
        "/tf": T["tf2_msgs/msg/TFMessage"],
        "/tf_static": T["tf2_msgs/msg/TFMessage"],
        "/joint_states": T["sensor_msgs/msg/JointState"],
    }
    with writer:
        conns = {topic: writer.add_connection(topic, typ.__msgtype__, typestore=ts) for topic, typ in types.items()}
        for t_s, topic, msg in msgs:
            writer.write(conns[topic], int(round(t_s * 1e9)), ser(msg, types[topic].__msgtype__))
    return written


BAG_MAPPING = {
    "world_frame": "world",
    "cameras": {"wrist": {"depth": "/cam/depth", "info": "/cam/info", "rgb": "/cam/rgb"}},
    "states": {"topic": "/joint_states", "field": "position"},
    "actions": "/action",
    "tolerance": 0.05,
    "goal": "insert the peg",
    "task": "peg",
}


def write_mapping(path: Path, mapping: dict) -> Path:
    path.write_text(yaml.safe_dump(mapping))
    return path


@pytest.mark.parametrize(
    ("ros1", "mcap", "compressed"),
    [(False, False, False), (False, True, False), (True, False, False), (False, False, True)],
    ids=["ros2", "mcap", "ros1", "compressedDepth"],
)
@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_bag_converts_clouds_states_and_actions_on_their_timestamps(
    tmp_path: Path, ros1: bool, mcap: bool, compressed: bool, encoding: str
) -> None:
    bag = tmp_path / ("demo.bag" if ros1 else "demo")
    written = write_bag(bag, ros1, encoding, mcap=mcap, compressed=compressed)
    atol = 2e-4 if (compressed and encoding == "32FC1") else 2e-5  # quantised inverse depth: < 0.1 mm here
    if mcap:
        assert list(bag.glob("*.mcap")) and detect_format(next(bag.glob("*.mcap"))) == "rosbag"
    mapping = write_mapping(tmp_path / "rig.yaml", BAG_MAPPING)
    assert detect_format(bag) == "rosbag"
    before = tree_hash(bag) if bag.is_dir() else {"bag": bag.read_bytes()}
    files, report = convert(bag, tmp_path / "out", mapping=mapping)
    assert (tree_hash(bag) if bag.is_dir() else {"bag": bag.read_bytes()}) == before  # the source is only read
    # joint states are missing from 1.52 to 1.78 s: the frames at 1.6 and 1.7 s have none within 50 ms
    assert report.dropped == {"frames without states within the tolerance": 2}
    assert any("t=1.600 s" in str(p) and "/joint_states" in str(p) for p in report.problems)
    assert len(files) == 1 and report.frames == FRAMES - 2
    with H5Episode(files[0]) as ep:
        stamps = ep.array("timestamps")
        kept = [i for i in range(FRAMES) if round(T0 + 0.1 * i, 3) not in (1.6, 1.7)]
        np.testing.assert_allclose(stamps, [T0 + 0.1 * i for i in kept], atol=1e-6)
        # actions: the command nearest each image (20 ms later); states: the joint state at the same time
        acts = dict((round(t, 3), a) for t, a in written["actions"])
        np.testing.assert_allclose(ep.array("actions"), [acts[round(T0 + 0.1 * i + 0.02, 3)] for i in kept], atol=1e-6)
        sts = dict((round(t, 3), q) for t, q in written["states"])
        np.testing.assert_allclose(ep.array("states"), [sts[round(T0 + 0.1 * i, 3)] for i in kept], atol=1e-5)
        assert ep.meta()["goal"] == "insert the peg" and ep.cameras() == ["wrist"]
        assert ep.rgb("wrist", 3)[0, 0].tolist() == [10 * kept[3], 100, 200]
        for t, i in enumerate(kept):
            cloud, _ = preprocess_frame(ep, t, no_downsampling())
            ref = unproject(depth_image(i), intrinsics(), BASE @ hand(T0 + 0.1 * i))
            assert cloud.shape == ref.shape
            np.testing.assert_allclose(cloud, ref, atol=atol)  # pixel order kept


def test_bag_interpolation_and_control_rate(tmp_path: Path) -> None:
    bag = tmp_path / "demo"
    write_bag(bag, ros1=False, gap=None)
    m = dict(BAG_MAPPING, rate=20.0, align="interpolate")
    episodes, report = read_source(bag, mapping=m)
    ep = episodes[0]
    stamps = ep.array("timestamps")
    assert len(stamps) == ep.num_frames and np.allclose(np.diff(stamps), 0.05)
    # joint states are linear in time: interpolated exactly at every control time
    np.testing.assert_allclose(ep.array("states")[:, :3], np.stack([stamps, 2 * stamps, -stamps], 1), atol=1e-6)
    assert report.frames == len(stamps)


def test_bag_folder_trains_through_the_shipped_real_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:

    bags = tmp_path / "bags"
    bags.mkdir()
    write_bag(bags / "a.bag", ros1=True)
    write_bag(bags / "b.bag", ros1=True, gap=None)
    mapping = write_mapping(tmp_path / "rig.yaml", BAG_MAPPING)
    assert len(open_recording(bags, mapping)) == 2
    monkeypatch.chdir(tmp_path)
    tiny_fit(
        tmp_path,
        f"--data.init_args.paths=[{bags}]",
        f"--data.init_args.mapping={mapping}",
        "--data.init_args.image_size=32",
    )
    dm = RealRobotDataModule(
        paths=[str(bags)],
        mapping=str(mapping),
        cache_dir=str(tmp_path / "cache2"),
        num_workers=0,
        max_depth=None,
        num_random=None,
        voxel_size=None,
        image_size=None,
    )
    dm.prepare_data()
    dm.setup()
    assert dm.cache.num_episodes == 2 and dm.cache.num_frames == (FRAMES - 2) + FRAMES


@pytest.mark.parametrize(
    ("kwargs", "mapping", "pattern"),
    [
        ({}, {"actions": "/nope"}, r"topic '/nope' \(mapping .*actions\) is not in the bag"),
        ({"camera_frame": "floating_cam"}, {}, r"no transform from camera frame 'floating_cam' to world frame 'world'"),
        ({"encoding": "8UC3"}, {}, r"/cam/depth at t=1.000 s: depth encoding '8UC3' cannot be read"),
        ({"with_actions": False}, {}, r"topic '/action' \(actions\) holds no message"),
    ],
    ids=["missing-topic", "no-transform", "depth-encoding", "no-actions"],
)
def test_bad_bags_get_one_clear_message(tmp_path: Path, kwargs: dict, mapping: dict, pattern: str) -> None:
    bag = tmp_path / "bad"
    write_bag(bag, ros1=False, **kwargs)
    before = tree_hash(bag)
    m = write_mapping(tmp_path / "rig.yaml", {**BAG_MAPPING, **mapping})
    with pytest.raises(RecordingError, match=pattern):
        convert(bag, tmp_path / "out", mapping=m)
    assert not (tmp_path / "out").exists() and tree_hash(bag) == before
    problems = check_recording(bag, False, mapping=m)
    assert [p.severity for p in problems] == ["error"] and pytest.importorskip("re").search(
        pattern, problems[0].message
    )


def test_mapping_errors_name_file_and_key(tmp_path: Path) -> None:
    bag = tmp_path / "demo"
    write_bag(bag, ros1=False)
    bad = write_mapping(tmp_path / "rig.yaml", {**BAG_MAPPING, "camras": {}})
    with pytest.raises(MappingError, match=r"rig.yaml: camras: unknown key"):
        read_source(bag, mapping=bad)
    m = {**BAG_MAPPING, "cameras": {"wrist": {"depth": "/cam/depth"}}}
    with pytest.raises(MappingError, match=r"cameras.wrist.info: required key missing"):
        read_source(bag, mapping=write_mapping(tmp_path / "rig2.yaml", m))
    with pytest.raises(MappingError, match="needs a mapping YAML"):
        read_source(bag)


def test_data_check_reports_dropped_frames(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from fourierpc.cli.data import data_main

    bag = tmp_path / "demo"
    write_bag(bag, ros1=False)
    m = write_mapping(tmp_path / "rig.yaml", BAG_MAPPING)
    assert data_main(["check", str(bag), "--mapping", str(m)]) == 0
    out = capsys.readouterr().out
    assert "warning:" in out and "/joint_states" in out and "t=1.700 s" in out and "0 errors, 2 warnings" in out
    assert data_main(["convert", str(bag), "--out", str(tmp_path / "rec"), "--mapping", str(m)]) == 0
    out = capsys.readouterr().out
    assert "2 frames without states within the tolerance" in out and "wrote 1 episodes" in out


# --------------------------------------------------------------------------------------------------------
# DP3 zarr
# --------------------------------------------------------------------------------------------------------
def write_dp3(path: Path, zarr_format: int, lengths=(5, 7), points: int = 64, channels: int = 6) -> dict:
    import zarr

    rng = np.random.default_rng(zarr_format)
    n = sum(lengths)
    clouds = rng.uniform(-0.4, 0.4, size=(n, points, channels)).astype(np.float32)
    state = rng.normal(size=(n, 9)).astype(np.float32)
    action = rng.normal(size=(n, 4)).astype(np.float32)
    root = zarr.open_group(str(path), mode="w", zarr_format=zarr_format)
    data, meta = root.create_group("data"), root.create_group("meta")
    for name, arr in (("point_cloud", clouds), ("state", state), ("action", action)):
        data.create_array(name, shape=arr.shape, dtype=arr.dtype, chunks=(4, *arr.shape[1:]))[:] = arr
    ends = np.cumsum(lengths).astype(np.int64)
    meta.create_array("episode_ends", shape=ends.shape, dtype=ends.dtype)[:] = ends
    return {"clouds": clouds, "state": state, "action": action, "ends": ends}


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_dp3_store_converts_exactly(tmp_path: Path, zarr_format: int) -> None:
    store = tmp_path / "metaworld_assembly.zarr"
    w = write_dp3(store, zarr_format)
    assert detect_format(store) == "dp3"
    before = tree_hash(store)
    files, report = convert(store, tmp_path / "rec")
    assert tree_hash(store) == before and len(files) == 2 and report.frames == 12
    assert report.dropped == {"colour channels not kept": 1}
    starts = [0, 5]
    for f, a, n in zip(files, starts, (5, 7)):
        with H5Episode(f) as ep:
            assert ep.cameras() == [] and ep.meta()["goal"] == "metaworld_assembly"
            np.testing.assert_array_equal(ep.array("actions"), w["action"][a : a + n])
            np.testing.assert_array_equal(ep.array("states"), w["state"][a : a + n])
            for t in range(n):
                np.testing.assert_array_equal(ep.points(t), w["clouds"][a + t, :, :3])
                cloud, _ = preprocess_frame(ep, t, no_downsampling(max_depth=None))
                np.testing.assert_array_equal(cloud, w["clouds"][a + t, :, :3])
    assert check_recording(tmp_path / "rec", no_downsampling(max_depth=None)) == []


def test_dp3_store_trains_directly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from test_configs_run import ENCODER

    from fourierpc.cli.main import resolve_config

    store = tmp_path / "pour.zarr"
    w = write_dp3(store, 2, lengths=(6, 6), channels=3)
    dm = RealRobotDataModule(
        str(store),
        cache_dir=str(tmp_path / "c"),
        num_workers=0,
        use_rgb=False,
        max_depth=None,
        num_random=None,
        voxel_size=None,
        horizon=4,
    )
    dm.prepare_data()
    dm.setup()
    assert dm.cache.num_episodes == 2 and dm.proprio_dim == 9 and dm.action_dim == 4
    np.testing.assert_allclose(dm.cache.frame(1, 2)["points"], w["clouds"][8], atol=1e-4)  # 0.1 mm cache steps
    monkeypatch.chdir(tmp_path)
    enc = [f"--model.init_args.encoder.init_args.{a}" for a in ENCODER["PointPatch"]]
    tiny_fit(
        tmp_path,
        f"--model.init_args.encoder={resolve_config('encoders/point_patch.yaml')}",
        *enc,
        f"--data.init_args.recording_dir={store}",
        "--data.init_args.use_rgb=false",
    )


def test_bad_dp3_stores(tmp_path: Path) -> None:
    import zarr

    store = tmp_path / "s.zarr"
    write_dp3(store, 2)
    with pytest.raises(RecordingError, match=r"key 'data/actions' not in the zarr store"):
        read_source(store, mapping={"actions": "data/actions"})
    g = zarr.open_group(str(store), mode="a")
    g["meta/episode_ends"][:] = np.array([5, 11])  # one frame short of the 12 stored
    with pytest.raises(RecordingError, match=r"episode_ends' must rise from 0 to the 12 frames"):
        read_source(store)
    g["meta/episode_ends"][:] = np.array([12, 12])  # the second episode is empty
    episodes, report = read_source(store)
    assert len(episodes) == 1 and report.dropped["episodes without actions"] == 1


# --------------------------------------------------------------------------------------------------------
# LeRobot v3
# --------------------------------------------------------------------------------------------------------
def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def write_lerobot(root: Path, lengths=(4, 6), fps: int = 10, version: str = "v3.0") -> dict:
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(1)
    n = sum(lengths)
    state = rng.normal(size=(n, 6)).astype(np.float32)
    action = rng.normal(size=(n, 3)).astype(np.float32)
    ep_idx = np.repeat(np.arange(len(lengths)), lengths)
    frame_idx = np.concatenate([np.arange(k) for k in lengths])
    depth = [depth_image(i) for i in range(n)]
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    vid = root / "videos" / "observation.images.front" / "chunk-000"
    vid.mkdir(parents=True)
    table = pa.table(
        {
            "observation.state": [list(map(float, s)) for s in state],
            "action": [list(map(float, a)) for a in action],
            "observation.images.depth": [{"bytes": _png(d), "path": None} for d in depth],
            "timestamp": (frame_idx / fps).astype(np.float32),
            "frame_index": frame_idx,
            "episode_index": ep_idx,
            "index": np.arange(n),
            "task_index": ep_idx % 2,
        }
    )
    pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
    pq.write_table(
        pa.table({"task": ["open the drawer", "close the drawer"], "task_index": [0, 1]}),
        root / "meta" / "tasks.parquet",
    )
    # one video file holding both episodes back to back (mpeg4, like LeRobot's concatenated files)
    colours = [(20 * i % 256, 128, 64) for i in range(n)]
    with av.open(str(vid / "file-000.mp4"), mode="w") as out:
        stream = out.add_stream("mpeg4", rate=fps)
        stream.width, stream.height, stream.pix_fmt = 32, 32, "yuv420p"
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(np.full((32, 32, 3), colours[i], dtype=np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    pq.write_table(
        pa.table(
            {
                "episode_index": np.arange(len(lengths)),
                "length": list(lengths),
                "data/chunk_index": [0] * len(lengths),
                "data/file_index": [0] * len(lengths),
                "videos/observation.images.front/chunk_index": [0] * len(lengths),
                "videos/observation.images.front/file_index": [0] * len(lengths),
                "videos/observation.images.front/from_timestamp": (starts / fps).tolist(),
                "videos/observation.images.front/to_timestamp": ((starts + np.asarray(lengths)) / fps).tolist(),
            }
        ),
        root / "meta" / "episodes" / "chunk-000" / "file-000.parquet",
    )
    feats = {
        "observation.state": {"dtype": "float32", "shape": [6]},
        "action": {"dtype": "float32", "shape": [3]},
        "observation.images.depth": {"dtype": "image", "shape": [H, W, 1]},
        "observation.images.front": {"dtype": "video", "shape": [32, 32, 3]},
        "timestamp": {"dtype": "float32", "shape": [1]},
    }
    (root / "meta" / "info.json").write_text(
        json.dumps(
            {
                "codebase_version": version,
                "fps": fps,
                "features": feats,
                "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            }
        )
    )
    return {"state": state, "action": action, "depth": depth, "colours": colours, "lengths": lengths}


LEROBOT_MAPPING = {
    "cameras": {
        "front": {
            "depth": "observation.images.depth",
            "rgb": "observation.images.front",
            "intrinsics": intrinsics().tolist(),
            "extrinsics": look_down(0.1, 0.2, 0.9, 0.5).tolist(),
        }
    },
}


def test_lerobot_folder_converts_and_trains(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:

    root = tmp_path / "so100_drawer"
    w = write_lerobot(root)
    assert detect_format(root) == "lerobot"
    mapping = write_mapping(tmp_path / "lr.yaml", LEROBOT_MAPPING)
    before = tree_hash(root)
    files, report = convert(root, tmp_path / "rec", mapping=mapping)
    assert tree_hash(root) == before and len(files) == 2 and report.frames == 10 and not report.dropped
    start = 0
    for f, n, goal in zip(files, w["lengths"], ("open the drawer", "close the drawer")):
        with H5Episode(f) as ep:
            assert ep.meta()["goal"] == goal and ep.meta()["task"] == "so100_drawer"
            np.testing.assert_allclose(ep.array("timestamps"), np.arange(n) / 10, atol=1e-6)
            np.testing.assert_array_equal(ep.array("actions"), w["action"][start : start + n])
            np.testing.assert_array_equal(ep.array("states"), w["state"][start : start + n])
            for t in range(n):
                cloud, _ = preprocess_frame(ep, t, no_downsampling())
                ref = unproject(w["depth"][start + t], intrinsics(), look_down(0.1, 0.2, 0.9, 0.5))
                np.testing.assert_allclose(cloud, ref, atol=2e-5)
                colour = ep.rgb("front", t)[16, 16].astype(int)
                assert np.abs(colour - np.array(w["colours"][start + t])).max() <= 12  # lossy mpeg4
        start += n
    monkeypatch.chdir(tmp_path)
    tiny_fit(
        tmp_path,
        f"--data.init_args.recording_dir={root}",
        f"--data.init_args.mapping={mapping}",
        "--data.init_args.image_size=32",
    )


def test_bad_lerobot_folders(tmp_path: Path) -> None:
    root = tmp_path / "old"
    write_lerobot(root, version="v2.1")
    with pytest.raises(RecordingError, match=r"codebase_version 'v2.1': only the v3 layout is read"):
        read_source(root, mapping=LEROBOT_MAPPING)
    root = tmp_path / "ok"
    write_lerobot(root)
    m = {"cameras": {"front": {**LEROBOT_MAPPING["cameras"]["front"], "depth": "observation.images.z"}}}
    with pytest.raises(MappingError, match=r"feature 'observation.images.z' is not in .*info.json"):
        read_source(root, mapping=m)
    m = {"cameras": {"front": {**LEROBOT_MAPPING["cameras"]["front"], "intrinsics": [[1, 0], [0, 1]]}}}
    with pytest.raises(MappingError, match=r"cameras.front.intrinsics: must be a finite 3x3 matrix"):
        read_source(root, mapping=m)
    with pytest.raises(MappingError, match="needs a mapping YAML"):
        read_source(root)
    episodes, _ = read_source(root, mapping={**LEROBOT_MAPPING, "episodes": [1]})
    assert len(episodes) == 1 and episodes[0].meta()["episode"] == 1
    scan(episodes)


# --------------------------------------------------------------------------------------------------------
# LeRobot v3 as lerobot's own LeRobotDataset (0.4.x) writes it
# --------------------------------------------------------------------------------------------------------
class _Array2D:
    """``datasets``' ``Array2DExtensionType`` (what ``datasets.Array2D`` features are stored as), built on demand."""

    _cls = None

    @classmethod
    def make(cls, shape: tuple[int, int], dtype: str):
        import pyarrow as pa

        if cls._cls is None:

            class Array2DExtensionType(pa.ExtensionType):
                def __init__(self, shape: tuple[int, ...], dtype: str) -> None:
                    self.shape, self.value_type = tuple(shape), dtype
                    storage = pa.list_(pa.list_(pa.from_numpy_dtype(np.dtype(dtype))))  # nested, not fixed-size
                    pa.ExtensionType.__init__(self, storage, "datasets.features.features.Array2DExtensionType")

                def __arrow_ext_serialize__(self) -> bytes:
                    return json.dumps((self.shape, self.value_type)).encode()

                @classmethod
                def __arrow_ext_deserialize__(cls_, storage_type, serialized):  # noqa: N804
                    return cls_(*json.loads(serialized))

            cls._cls = Array2DExtensionType
        return cls._cls(shape, dtype)


def _encode_episode_video(path: Path, frames: list[np.ndarray], fps: int, vcodec: str) -> None:
    """lerobot's ``encode_video_frames``: ``g=2``, ``crf=30``, ``yuv420p``, RGB frames."""
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream(vcodec, fps, options={"g": "2", "crf": "30"})
        stream.pix_fmt, stream.width, stream.height = "yuv420p", frames[0].shape[1], frames[0].shape[0]
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def _concatenate_videos(parts: list[Path], out_path: Path) -> None:
    """lerobot's ``concatenate_video_files``: the ffconcat demuxer, packets copied (no re-encoding)."""
    import av

    listing = out_path.with_suffix(".ffconcat")
    listing.write_text("ffconcat version 1.0\n" + "".join(f"file '{p.resolve()}'\n" for p in parts))
    with av.open(str(listing), mode="r", format="concat", options={"safe": "0"}) as src:
        with av.open(str(out_path), mode="w", options={"movflags": "faststart"}) as dst:
            streams = {}
            for s in src.streams:
                if s.type == "video":
                    streams[s.index] = dst.add_stream_from_template(template=s, opaque=True)
                    streams[s.index].time_base = s.time_base
            for packet in src.demux():
                if packet.stream.index not in streams or packet.dts is None:
                    continue
                packet.stream = streams[packet.stream.index]
                dst.mux(packet)
    listing.unlink()


def write_lerobot_native(
    root: Path, depth_dtype: str = "uint16", vcodec: str = "libsvtav1", lengths=(4, 6), fps: int = 10
) -> dict:
    """A dataset laid out as ``LeRobotDataset`` 0.4.x writes it: numeric ``[H, W]`` depth, colour as a video.

    ``meta/info.json`` holds every feature with dtype and shape (``observation.depth.front`` a numeric
    ``[H, W]`` feature, as lerobot refuses 1-channel images); the data parquet is what ``datasets`` writes
    for those features (``Array2D`` as nested lists under its extension type, 1-D features as fixed-size
    lists, its ``huggingface`` schema metadata), one row group per episode through ``pq.ParquetWriter``;
    each episode's video is encoded on its own with lerobot's options and the episodes concatenated by
    packet copy into ``videos/<key>/chunk-000/file-000.mp4``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(2)
    n = sum(lengths)
    state = rng.normal(size=(n, 6)).astype(np.float32)
    action = rng.normal(size=(n, 3)).astype(np.float32)
    depth_mm = [depth_image(i) for i in range(n)]
    if depth_dtype == "uint16":
        depth = depth_mm
    else:  # metres, no depth as NaN
        depth = [
            np.where(d > 0, d.astype(np.float32) / np.float32(1000.0), np.nan).astype(np.float32) for d in depth_mm
        ]
    colours = [(20 * i % 256, 128, 64) for i in range(n)]
    vkey, dkey = "observation.images.front", "observation.depth.front"
    feats = {
        "action": {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]},
        "observation.state": {"dtype": "float32", "shape": [6], "names": [f"j{i}" for i in range(6)]},
        dkey: {"dtype": depth_dtype, "shape": [H, W], "names": ["height", "width"]},
        vkey: {
            "dtype": "video",
            "shape": [64, 64, 3],
            "names": ["height", "width", "channels"],
            "info": {"video.height": 64, "video.width": 64, "video.codec": vcodec, "video.pix_fmt": "yuv420p"},
        },
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    depth_type = _Array2D.make((H, W), depth_dtype)
    schema = pa.schema(
        [
            ("action", pa.list_(pa.float32(), 3)),
            ("observation.state", pa.list_(pa.float32(), 6)),
            (dkey, depth_type),
            ("timestamp", pa.float32()),
            ("frame_index", pa.int64()),
            ("episode_index", pa.int64()),
            ("index", pa.int64()),
            ("task_index", pa.int64()),
        ],
        metadata={"huggingface": json.dumps({"info": {"features": {k: v for k, v in feats.items() if k != vkey}}})},
    )
    data = root / "data" / "chunk-000" / "file-000.parquet"
    data.parent.mkdir(parents=True)
    vids = root / "videos" / vkey / "chunk-000"
    vids.mkdir(parents=True)
    start, parts, rows = 0, [], []
    with pq.ParquetWriter(data, schema=schema, compression="snappy", use_dictionary=True) as writer:
        for e, k in enumerate(lengths):
            sl = slice(start, start + k)
            storage = pa.array([d.tolist() for d in depth[sl]], type=depth_type.storage_type)
            table = pa.table(
                {
                    "action": pa.array(action[sl].tolist(), pa.list_(pa.float32(), 3)),
                    "observation.state": pa.array(state[sl].tolist(), pa.list_(pa.float32(), 6)),
                    dkey: pa.ExtensionArray.from_storage(depth_type, storage),
                    "timestamp": pa.array(np.arange(k, dtype=np.float32) / fps),
                    "frame_index": pa.array(np.arange(k)),
                    "episode_index": pa.array(np.full(k, e)),
                    "index": pa.array(np.arange(start, start + k)),
                    "task_index": pa.array(np.full(k, e % 2)),
                },
                schema=schema,
            )
            writer.write_table(table)
            part = vids / f"ep{e}.mp4"
            _encode_episode_video(part, [np.full((64, 64, 3), c, np.uint8) for c in colours[sl]], fps, vcodec)
            parts.append(part)
            rows.append(
                {
                    "episode_index": e,
                    "tasks": [("open the drawer", "close the drawer")[e % 2]],
                    "length": k,
                    "data/chunk_index": 0,
                    "data/file_index": 0,
                    "dataset_from_index": start,
                    "dataset_to_index": start + k,
                    f"videos/{vkey}/chunk_index": 0,
                    f"videos/{vkey}/file_index": 0,
                    f"videos/{vkey}/from_timestamp": start / fps,
                    f"videos/{vkey}/to_timestamp": (start + k) / fps,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "stats/action/mean": action[sl].mean(0).astype(np.float64).tolist(),
                    "stats/action/count": [k],
                }
            )
            start += k
    _concatenate_videos(parts, vids / "file-000.mp4")
    for part in parts:
        part.unlink()
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pandas_meta = {"index_columns": ["__index_level_0__"], "columns": [], "pandas_version": "2.2.3"}
    pq.write_table(  # pandas' to_parquet of DataFrame({"task_index": ...}, index=tasks)
        pa.table(
            {"task_index": [0, 1], "__index_level_0__": ["open the drawer", "close the drawer"]},
        ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)}),
        root / "meta" / "tasks.parquet",
    )
    info = {
        "codebase_version": "v3.0",
        "robot_type": "so100_follower",
        "total_episodes": len(lengths),
        "total_frames": n,
        "total_tasks": 2,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": feats,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return {
        "state": state,
        "action": action,
        "depth_mm": depth_mm,
        "depth": depth,
        "colours": colours,
        "lengths": lengths,
    }


NATIVE_MAPPING = {
    "cameras": {
        "front": {
            "depth": "observation.depth.front",
            "rgb": "observation.images.front",
            "intrinsics": intrinsics().tolist(),
            "extrinsics": look_down(0.1, 0.2, 0.9, 0.5).tolist(),
        }
    },
}


def _check_native(files: list[Path], w: dict, colour_tol: int = 12) -> None:
    start = 0
    for f, n, goal in zip(files, w["lengths"], ("open the drawer", "close the drawer"), strict=True):
        with H5Episode(f) as ep:
            assert ep.meta()["goal"] == goal
            np.testing.assert_array_equal(ep.array("actions"), w["action"][start : start + n])
            np.testing.assert_array_equal(ep.array("states"), w["state"][start : start + n])
            for t in range(n):
                cloud, _ = preprocess_frame(ep, t, no_downsampling())
                ref = unproject(w["depth_mm"][start + t], intrinsics(), look_down(0.1, 0.2, 0.9, 0.5))
                np.testing.assert_allclose(cloud, ref, atol=2e-5)
                colour = ep.rgb("front", t)[32, 32].astype(int)
                assert np.abs(colour - np.array(w["colours"][start + t])).max() <= colour_tol
        start += n


@pytest.mark.parametrize(
    ("depth_dtype", "vcodec"),
    [("uint16", "libsvtav1"), ("float32", "libsvtav1"), ("uint16", "h264"), ("float32", "hevc")],
)
def test_lerobot_native_layout_converts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], depth_dtype: str, vcodec: str
) -> None:
    """Numeric [H, W] depth (uint16 mm / float32 m, unit by dtype) and AV1 / H.264 / HEVC colour, via the CLI."""
    from fourierpc.cli.main import main

    root = tmp_path / "so100_drawer"
    w = write_lerobot_native(root, depth_dtype, vcodec)
    mapping = write_mapping(tmp_path / "lr.yaml", NATIVE_MAPPING)
    before = tree_hash(root)
    out = tmp_path / "rec"
    assert main(["data", "convert", "--from", "lerobot", str(root), "--out", str(out), "--mapping", str(mapping)]) == 0
    printed = capsys.readouterr().out
    assert "wrote 2 episodes" in printed and tree_hash(root) == before
    if depth_dtype == "float32":  # the NaN pixels (no depth) are warnings, not errors
        assert "2 NaN/inf pixels (dropped)" in printed
    _check_native(sorted(out.glob("*.h5")), w)
    with H5Episode(sorted(out.glob("*.h5"))[0]) as ep:
        assert ep.depth("front", 0).dtype == (np.uint16 if depth_dtype == "uint16" else np.float32)


def test_lerobot_native_layout_trains_and_reads_with_datasets_loaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """AV1 colour and uint16 depth: converted by the CLI, then a one-batch ``real.yaml`` fit on the recording."""
    import pyarrow as pa

    from fourierpc.cli.main import main

    root = tmp_path / "so100_drawer"
    w = write_lerobot_native(root, "uint16", "libsvtav1")
    mapping = write_mapping(tmp_path / "lr.yaml", NATIVE_MAPPING)
    # with `datasets` imported its extension type is registered, and pyarrow hands back extension arrays
    ext = _Array2D.make((H, W), "uint16")
    pa.register_extension_type(ext)
    try:
        episodes, _ = read_source(root, mapping=mapping)
        np.testing.assert_array_equal(episodes[1].depth("front", 2), w["depth_mm"][w["lengths"][0] + 2])
    finally:
        pa.unregister_extension_type(ext.extension_name)
    out = tmp_path / "rec"
    assert main(["data", "convert", "--from", "lerobot", str(root), "--out", str(out), "--mapping", str(mapping)]) == 0
    monkeypatch.chdir(tmp_path)
    tiny_fit(tmp_path, f"--data.init_args.recording_dir={out}", "--data.init_args.image_size=32")


def test_lerobot_native_layout_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """All-NaN float depth is refused by convert (nothing written); a bad depth shape or unit gets one message."""
    from fourierpc.cli.main import main

    root = tmp_path / "so100_drawer"
    write_lerobot_native(root, "float32", "libsvtav1", lengths=(3, 3))
    info = json.loads((root / "meta" / "info.json").read_text())
    mapping = write_mapping(tmp_path / "lr.yaml", NATIVE_MAPPING)
    m = {"cameras": {"front": {**NATIVE_MAPPING["cameras"]["front"], "depth_unit": -1}}}
    with pytest.raises(MappingError, match=r"cameras.front.depth_unit: metres per stored unit, must be > 0"):
        read_source(root, mapping=m)
    m = {"cameras": {"front": {**NATIVE_MAPPING["cameras"]["front"], "depth": "observation.state"}}}
    with pytest.raises(MappingError, match=r"'observation.state' has shape \[6\]; a numeric depth feature must be"):
        read_source(root, mapping=m)
    bad = dict(info)
    bad["features"] = {**info["features"], "observation.depth.front": {"dtype": "float32", "shape": [H, W + 1]}}
    (root / "meta" / "info.json").write_text(json.dumps(bad))
    episodes, _ = read_source(root, mapping=mapping)
    with pytest.raises(RecordingError, match=r"episode 0, frame 0: .*values for the shape \[12, 17\]"):
        episodes[0].depth("front", 0)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    # every depth value of episode 1 NaN: `data check` reports errors, so `data convert` refuses them
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = root / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(data)
    col = table.column("observation.depth.front").combine_chunks()
    rows = col.to_pylist()
    ep = table.column("episode_index").to_pylist()
    rows = [[[float("nan")] * W] * H if e == 1 else r for r, e in zip(rows, ep, strict=True)]
    index = table.schema.get_field_index("observation.depth.front")
    table = table.set_column(index, table.schema.field(index), pa.array(rows, type=col.type))
    pq.write_table(table, data)
    out = tmp_path / "rec"
    assert main(["data", "check", "--from", "lerobot", str(root), "--mapping", str(mapping)]) == 1
    assert main(["data", "convert", "--from", "lerobot", str(root), "--out", str(out), "--mapping", str(mapping)]) == 1
    err = capsys.readouterr().err
    assert "3 error(s) found by `fourierpc data check`; nothing written" in err
    assert re.search(r"so100_drawer#episode1:observation.depth.front frame 2: depth: no point left", err), err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["lr.yaml", "so100_drawer"]
