from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from PIL import Image

from fourierpc.data import EpisodeCache
from fourierpc.geometry import EmptyCloudError, PointCloudPreprocessor
from fourierpc.integrations.real import (
    FolderEpisode,
    H5Episode,
    RealRobotDataModule,
    RecordingError,
    check_recording,
    convert_folder,
    open_recording,
    preprocess_frame,
)

H, W = 12, 16
CAMS = ("left", "wrist")


def look_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """Camera-to-world (OpenCV axes) of a camera at (x, y, z) looking straight down."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    flip = np.diag([1.0, -1.0, -1.0])  # camera z (forward) points to world -z
    m = np.eye(4)
    m[:3, :3] = rz @ flip
    m[:3, 3] = [x, y, z]
    return m


def intrinsics() -> np.ndarray:
    return np.array([[20.0, 0, (W - 1) / 2], [0, 18.0, (H - 1) / 2], [0, 0, 1]])


def make_folder(root: Path, episodes: int = 2, frames: int = 4, seed: int = 0, npy_depth: bool = False) -> Path:
    """A synthetic real-robot recording in the plain frame-folder layout."""
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        ep = root / f"ep{e:02d}"
        cams = {
            "left": {"intrinsics": intrinsics().tolist(), "extrinsics": look_down(0.1, 0.0, 1.0, 0.3).tolist()},
            "wrist": {"intrinsics": intrinsics().tolist(), "extrinsics": np.eye(4).tolist(), "pixel_center": 0.5},
        }
        (ep / "extrinsics").mkdir(parents=True)
        np.save(ep / "extrinsics" / "wrist.npy", np.stack([look_down(0.0, 0.02 * t, 0.6) for t in range(frames)]))
        (ep / "cameras.json").write_text(json.dumps(cams))
        (ep / "meta.json").write_text(
            json.dumps({"goal": f"put the red cube in drawer {e}", "task": "drawer", "op": "x"})
        )
        np.save(ep / "actions.npy", rng.normal(size=(frames, 7)).astype(np.float32))
        np.save(ep / "states.npy", rng.normal(size=(frames, 8)).astype(np.float32))
        np.save(ep / "timestamps.npy", np.arange(frames) / 15.0)
        for cam in CAMS:
            (ep / "depth" / cam).mkdir(parents=True)
            (ep / "rgb" / cam).mkdir(parents=True)
            for t in range(frames):
                d = rng.integers(300, 1000, size=(H, W)).astype(np.uint16)
                d[0, :3] = 0  # missing depth
                if npy_depth:
                    np.save(ep / "depth" / cam / f"{t:06d}.npy", d.astype(np.float32))
                else:
                    Image.fromarray(d).save(ep / "depth" / cam / f"{t:06d}.png")
                rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
                Image.fromarray(rgb).save(ep / "rgb" / cam / f"{t:06d}.png")
    return root


def reference_cloud(ep_dir: Path, t: int) -> np.ndarray:
    """Independent unprojection: explicit pinhole formula per camera, row-major, valid pixels only."""
    cams = json.loads((ep_dir / "cameras.json").read_text())
    out = []
    for cam, cal in cams.items():
        k = np.array(cal["intrinsics"])
        pc = cal.get("pixel_center", 0.0)
        ext = ep_dir / "extrinsics" / f"{cam}.npy"
        m = np.load(ext)[t] if ext.exists() else np.array(cal["extrinsics"])
        p = ep_dir / "depth" / cam / f"{t:06d}.png"
        d = (np.array(Image.open(p)) if p.exists() else np.load(p.with_suffix(".npy"))).astype(np.float64) / 1000
        rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        x = (cols + pc - k[0, 2]) / k[0, 0] * d
        y = (rows + pc - k[1, 2]) / k[1, 1] * d
        cam_pts = np.stack([x, y, d], -1).reshape(-1, 3)
        world = cam_pts @ m[:3, :3].T + m[:3, 3]
        valid = np.isfinite(d.reshape(-1)) & (d.reshape(-1) > 0)
        out.append(world[valid])
    return np.concatenate(out)


def no_downsampling(**kw) -> PointCloudPreprocessor:
    return PointCloudPreprocessor(max_depth=kw.pop("max_depth", 5.0), num_random=None, voxel_size=None, **kw)


def tree_hash(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_unprojection_matches_independent_reference(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1)
    ep = FolderEpisode(rec / "ep00")
    for t in range(3):
        cloud, stats = preprocess_frame(ep, t, no_downsampling())
        ref = reference_cloud(rec / "ep00", t)
        assert cloud.shape == ref.shape
        np.testing.assert_allclose(cloud, ref, atol=1e-5)
        assert stats["nonpositive_depth"] == 2 * 3


def test_datamodule_cache_matches_reference_and_crop(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec")
    before = tree_hash(rec)
    lo, hi = [-0.3, -0.3, -0.5], [0.3, 0.3, 0.5]
    dm = RealRobotDataModule(
        str(rec),
        cache_dir=str(tmp_path / "cache"),
        crop_min=lo,
        crop_max=hi,
        num_random=None,
        voxel_size=None,
        max_depth=5.0,
        image_size=8,
        use_point_maps=True,
        horizon=3,
        num_workers=0,
        val_fraction=0.5,
        batch_size=2,
    )
    assert (dm.action_dim, dm.proprio_dim, dm.target_dim) == (7, 8, 0)  # known before prepare_data
    dm.prepare_data()
    dm.setup()
    cache = dm.cache
    assert cache.num_episodes == 2 and cache.episode_lengths == [4, 4]
    assert cache.goals == ["put the red cube in drawer 0", "put the red cube in drawer 1"]
    assert cache.episode(0)["meta"]["op"] == "x" and cache.episode(0)["task"] == "drawer"
    for t in range(4):
        ref = reference_cloud(rec / "ep01", t)
        ref = ref[np.all((ref >= lo) & (ref <= hi), axis=1)]
        got = cache.frame(1, t)["points"]
        assert got.shape == ref.shape and len(ref) > 0
        np.testing.assert_allclose(got, ref, atol=1e-4)
        assert cache.frame(1, t)["rgb"].shape == (2, 8, 8, 3)
        assert cache.frame(1, t)["point_maps"].shape == (2, 8, 8, 3)
    np.testing.assert_array_equal(cache.actions(0), np.load(rec / "ep00" / "actions.npy"))
    batch = next(iter(dm.train_dataloader()))
    assert batch["obs"].rgb.shape == (2, 2, 3, 8, 8) and batch["obs"].proprio.shape == (2, 8)
    assert batch["actions"].shape == (2, 3, 7)
    assert tree_hash(rec) == before  # the source is never modified
    assert not any(p.name.endswith(".cache") for p in rec.iterdir())


def test_paper_defaults_voxelise(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=2)
    dm = RealRobotDataModule(str(rec), num_workers=0, image_size=None, val_fraction=0.0)
    assert dm.cache_dir == str(tmp_path / "rec.cache")
    assert dm.horizon == 20 and dm.preprocessor.params()["voxel_size"] == 0.01
    dm.prepare_data()
    dm.setup()
    pts = dm.cache.frame(0, 0)["points"]
    keys = np.floor(pts / 0.01 + 1e-3).astype(np.int64)
    assert len(np.unique(keys, axis=0)) >= len(pts) - 2  # about one point per 1 cm voxel
    assert dm.cache.rgb_shape == (2, H, W, 3)


def test_preprocessor_given_as_an_object_like_the_other_sources(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=2)
    pre = PointCloudPreprocessor(max_depth=1.5, num_random=None, voxel_size=0.02)
    dm = RealRobotDataModule(str(rec), preprocessor=pre, num_workers=0, image_size=None, val_fraction=0.0)
    assert dm.preprocessor is pre and dm.cache_params()["preprocess"] == pre.params()
    dm.prepare_data()
    dm.setup()
    pts = dm.cache.frame(0, 0)["points"]
    keys = np.floor(pts / 0.02 + 1e-3).astype(np.int64)
    assert len(np.unique(keys, axis=0)) >= len(pts) - 2  # the object's 2 cm voxels, not the default 1 cm
    with pytest.raises(ValueError, match=r"either as preprocessor or as \['voxel_size'\], not both"):
        RealRobotDataModule(str(rec), preprocessor=pre, voxel_size=0.005)


def test_converter_roundtrip_and_h5_equivalence(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec")
    before = tree_hash(rec)
    files = convert_folder(rec, tmp_path / "h5")
    assert [f.name for f in files] == ["episode_000000.h5", "episode_000001.h5"]
    assert tree_hash(rec) == before
    assert check_recording(tmp_path / "h5") == [] or all(
        p.severity == "warning" for p in check_recording(tmp_path / "h5")
    )
    with h5py.File(files[1], "r") as f:
        assert f.attrs["format"] == "fourierpc-real-v1" and f.attrs["goal"] == "put the red cube in drawer 1"
        assert json.loads(f.attrs["cameras"]) == list(CAMS)
        assert f["cameras/left/depth"].dtype == np.uint16 and f["cameras/wrist/extrinsics"].shape == (4, 4, 4)
        np.testing.assert_array_equal(
            f["cameras/left/depth"][2], np.array(Image.open(rec / "ep01/depth/left/000002.png"))
        )
        np.testing.assert_array_equal(
            f["cameras/wrist/rgb"][3], np.array(Image.open(rec / "ep01/rgb/wrist/000003.png"))
        )
    src, h5 = FolderEpisode(rec / "ep01"), H5Episode(files[1])
    for t in range(4):
        a, _ = preprocess_frame(src, t, no_downsampling())
        b, _ = preprocess_frame(h5, t, no_downsampling())
        np.testing.assert_array_equal(a, b)
    h5.close()
    with pytest.raises(FileExistsError, match="already exists"):
        convert_folder(rec, tmp_path / "h5")
    with pytest.raises(RecordingError, match="outside the source"):
        convert_folder(rec, rec / "out")
    # a datamodule on the converted recording works the same
    dm = RealRobotDataModule(str(tmp_path / "h5"), cache_dir=str(tmp_path / "c2"), num_workers=0, image_size=8)
    dm.prepare_data()
    dm.setup()
    assert dm.cache.num_frames == 8


def test_rebuild_when_params_change(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=2)
    kw = dict(cache_dir=str(tmp_path / "c"), num_workers=0, image_size=8)
    dm = RealRobotDataModule(str(rec), voxel_size=0.01, **kw)
    dm.prepare_data()
    stamp = EpisodeCache(tmp_path / "c").params
    assert EpisodeCache.is_valid(tmp_path / "c", RealRobotDataModule(str(rec), voxel_size=0.01, **kw).cache_params())
    dm2 = RealRobotDataModule(str(rec), voxel_size=0.05, **kw)
    assert not EpisodeCache.is_valid(tmp_path / "c", dm2.cache_params())
    dm2.prepare_data()
    assert EpisodeCache(tmp_path / "c").params["preprocess"]["voxel_size"] == 0.05 != stamp["preprocess"]["voxel_size"]


def test_nan_depth_dropped_and_counted(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=2, npy_depth=True)
    p = rec / "ep00" / "depth" / "left" / "000001.npy"
    d = np.load(p)
    d[2, 2:7] = np.nan
    d[3, 0] = np.inf
    np.save(p, d)
    problems = check_recording(rec)
    assert [(x.severity, x.frame, x.key) for x in problems] == [("warning", 1, "depth")]
    assert "6 NaN/inf" in problems[0].message and "000001.npy" in problems[0].file
    cloud, stats = preprocess_frame(FolderEpisode(rec / "ep00"), 1, no_downsampling())
    assert stats["nonfinite_depth"] == 6 and np.isfinite(cloud).all()
    assert len(cloud) == 2 * (H * W - 3) - 6
    dm = RealRobotDataModule(str(rec), cache_dir=str(tmp_path / "c"), num_workers=0, image_size=8)
    with pytest.warns(UserWarning, match="dropped 6 NaN/inf depth"):
        dm.prepare_data()
    assert EpisodeCache(tmp_path / "c").episode(0)["meta"]["nonfinite_depth"] == 6


def test_empty_after_crop_errors_or_skips(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=3)
    # frame 1: every depth beyond the crop's reach (far below the table) for both cameras
    for cam in CAMS:
        Image.fromarray(np.full((H, W), 1900, np.uint16)).save(rec / "ep00" / "depth" / cam / "000001.png")
    kw = dict(cache_dir=str(tmp_path / "c"), num_workers=0, image_size=8, crop_min=[-1, -1, -0.5], crop_max=[1, 1, 1])
    dm = RealRobotDataModule(str(rec), **kw)
    with pytest.raises(EmptyCloudError, match=r"episode 0: .*ep00, frame 1: .*'crop'"):
        dm.prepare_data()
    assert not (tmp_path / "c").exists()
    dm = RealRobotDataModule(str(rec), skip_empty=True, **kw)
    with pytest.warns(UserWarning, match="skipping empty frame"):
        dm.prepare_data()
    cache = EpisodeCache(tmp_path / "c")
    assert cache.episode_lengths == [2] and cache.episode(0)["meta"]["skipped_frames"] == [1]
    acts = np.load(rec / "ep00" / "actions.npy")
    np.testing.assert_array_equal(cache.actions(0), acts[[0, 2]])


def test_check_reports_every_problem_with_file_and_frame(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=2)
    e0, e1 = rec / "ep00", rec / "ep01"
    (e0 / "depth" / "left" / "000002.png").unlink()  # missing file
    meta = json.loads((e0 / "meta.json").read_text())
    del meta["goal"]  # missing key
    (e0 / "meta.json").write_text(json.dumps(meta))
    cams = json.loads((e1 / "cameras.json").read_text())
    cams["left"]["intrinsics"] = [[1, 0], [0, 1]]  # wrong shape
    (e1 / "cameras.json").write_text(json.dumps(cams))
    Image.fromarray(np.zeros((H, W), np.uint8)).save(e1 / "depth" / "wrist" / "000001.png")  # wrong dtype (8-bit)
    np.save(e1 / "timestamps.npy", np.array([0.0, 0.1, 0.1, 0.3]))  # not increasing
    np.save(e1 / "extrinsics" / "wrist.npy", np.stack([np.eye(4)] * 3))  # wrong frame count
    problems = [p for p in check_recording(rec) if p.severity == "error"]
    text = "\n".join(map(str, problems))
    found = {
        (Path(p.file).parent.name if p.key in ("depth", "rgb") else Path(p.file).name, p.key, p.frame) for p in problems
    }
    assert ("left", "depth", 2) in found, text
    assert ("meta.json", "goal", None) in found, text
    assert ("cameras.json", "intrinsics", None) in found, text
    assert ("wrist", "depth", 1) in found, text
    assert ("timestamps.npy", "timestamps", 2) in found, text
    assert any(p.key == "extrinsics" and "3 per-frame extrinsics for 4 frames" in p.message for p in problems), text
    assert "000002.png" in text and "must be uint16" in text and "must be 3x3" in text
    # the datamodule refuses the bad episode, naming it
    with pytest.raises(RecordingError, match=r"episode 0 .*ep00.*goal"):
        RealRobotDataModule(str(rec), cache_dir=str(tmp_path / "c"), num_workers=0).prepare_data()


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda ep: (ep / "actions.npy").unlink(), r"actions\.npy: missing file"),
        (lambda ep: (ep / "cameras.json").unlink(), r"cameras\.json: missing file"),
        (lambda ep: np.save(ep / "states.npy", np.zeros((3, 8))), "frame counts differ"),
        (lambda ep: np.save(ep / "actions.npy", np.zeros(4)), r"actions.*must be a numeric array with 2 dims"),
        (lambda ep: np.save(ep / "actions.npy", np.full((4, 7), np.nan)), r"actions.*frame 0.*NaN"),
        (
            lambda ep: (
                Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(ep / "rgb/left/000000.png", "PNG")
                or np.save(ep / "rgb/left/000001.npy", np.zeros((H, W, 3), np.float32))
                or (ep / "rgb/left/000001.png").unlink()
            ),
            r"rgb.*must be \(H, W, 3\) uint8",
        ),
    ],
)
def test_bad_input_names_file_and_key(tmp_path: Path, mutate, pattern: str) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=4)
    mutate(rec / "ep00")
    text = "\n".join(map(str, check_recording(rec)))
    assert any(__import__("re").search(pattern, line) for line in text.splitlines()), text
    with pytest.raises(RecordingError):
        convert_folder(rec, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_open_recording_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        open_recording(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="holds no episodes"):
        open_recording(tmp_path / "empty")
    bad = tmp_path / "x.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "other"
    with pytest.raises(RecordingError, match="attribute 'format'"):
        open_recording(bad)
    assert "format" in str(check_recording(bad)[0])


def test_generator_makes_random_stage_deterministic(tmp_path: Path) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=1)
    pre = PointCloudPreprocessor(max_depth=5.0, num_random=50, voxel_size=None)
    ep = FolderEpisode(rec / "ep00")
    a, _ = preprocess_frame(ep, 0, pre, generator=torch.Generator().manual_seed(1))
    b, _ = preprocess_frame(ep, 0, pre, generator=torch.Generator().manual_seed(1))
    assert a.shape == (50, 3)
    np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_shipped_real_config_parses_with_paper_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.chdir(tmp_path)
    from fourierpc.cli.main import FourierCLI, resolve_config

    rec = make_folder(tmp_path / "rec", episodes=2, frames=3)
    cli = FourierCLI(
        ["--config", resolve_config("real.yaml"), "--data.init_args.recording_dir", str(rec), "--trainer.logger=false"],
        run=False,
    )
    dm, model = cli.datamodule, cli.model
    assert isinstance(dm, RealRobotDataModule)
    assert dm.preprocessor.params()["max_depth"] == 2.0 and dm.preprocessor.num_random == 32768
    assert dm.preprocessor.voxel_size == 0.01 and dm.preprocessor.crop_min is not None
    assert type(dm.train_transform).__name__ == "VariableJitter" and dm.train_transform.sigma_max == 0.001
    assert dm.horizon == model.hparams.horizon == 20 and dm.history == model.hparams.history == 1
    assert model.hparams.action_dim == 7  # linked from the recording
    assert model.hparams.proprio_dim == 0 and not dm.use_states  # the paper's policies see no proprioception
    assert model.hparams.action_steps == 1 and dm.train_transform.distribution == "uniform"
    on = RealRobotDataModule(str(rec), cache_dir=str(tmp_path / "c_on"), num_workers=0)
    off = RealRobotDataModule(str(rec), cache_dir=str(tmp_path / "c_off"), num_workers=0, use_states=False)
    assert (on.proprio_dim, off.proprio_dim) == (8, 0)
    off.prepare_data()
    off.setup()
    assert off.cache.proprio_dim == 0 and next(iter(off.train_dataloader()))["obs"].proprio is None
    enc = model.model.encoder
    assert type(enc).__name__ == "MultiModal"
    assert [type(e).__name__ for e in enc.encoders] == ["PointPatch", "RGB"]
    assert type(enc.encoders[0].point_features).__name__ == "FourierFeatures"
