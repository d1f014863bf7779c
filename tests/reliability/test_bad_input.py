"""Bad input: every malformed file, value, checkpoint or config gives a clear error naming what and where."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from fourierpc import Observation
from fourierpc.data import EpisodeWriter
from fourierpc.features import FourierFeatures
from fourierpc.geometry import EmptyCloudError, PointCloudPreprocessor
from fourierpc.goals import LearnedGoalEmbedding
from fourierpc.integrations.real import RealRobotDataModule, RecordingError, check_recording, open_recording
from fourierpc.policy import Policy, instantiate
from reliability._helpers import tiny_episodes

T, H, W = 3, 6, 8


def _recording(folder: Path, name: str = "episode_000000.h5", **override) -> Path:  # noqa: ANN003
    """One valid real-robot episode in the recording format (``override`` replaces datasets)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    k = np.array([[8.0, 0, W / 2], [0, 8.0, H / 2], [0, 0, 1]])
    cam2world = np.eye(4)
    cam2world[2, 3] = 1.0
    data = {
        "timestamps": np.arange(T, dtype=np.float64) * 0.1,
        "actions": np.zeros((T, 2), np.float32),
        "states": np.zeros((T, 3), np.float32),
        "cameras/front/depth": np.full((T, H, W), 500, np.uint16),
        "cameras/front/intrinsics": k,
        "cameras/front/extrinsics": cam2world,
    }
    data.update(override)
    with h5py.File(path, "w") as f:
        f.attrs.update(format="fourierpc-real-v1", goal="open the drawer", task="drawer")
        f.attrs["cameras"] = json.dumps(["front"])
        f.attrs["meta"] = json.dumps({})
        for key, value in data.items():
            if value is not None:
                f.create_dataset(key, data=value)
    return path


def _errors(path: Path) -> list[str]:
    return [str(p) for p in check_recording(path) if p.severity == "error"]


# ----------------------------------------------------------------------------------- recordings (HDF5)
def test_clean_recording_has_no_errors(tmp_path: Path) -> None:
    _recording(tmp_path / "rec")
    assert _errors(tmp_path / "rec") == []


def test_truncated_hdf5_names_the_file(tmp_path: Path) -> None:
    path = _recording(tmp_path / "rec")
    with path.open("r+b") as f:
        f.truncate(path.stat().st_size // 3)
    errors = _errors(tmp_path / "rec")
    assert errors and str(path) in errors[0] and "not a readable HDF5 file" in errors[0]
    with pytest.raises(RecordingError, match="episode_000000.h5: not a readable HDF5 file"):
        RealRobotDataModule(str(tmp_path / "rec"), cache_dir=str(tmp_path / "cache"), num_workers=0).prepare_data()
    assert not (tmp_path / "cache").exists()  # nothing half-built


def test_garbage_file_with_h5_suffix(tmp_path: Path) -> None:
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "episode_000000.h5").write_bytes(b"this is not hdf5" * 100)
    assert "not a readable HDF5 file" in _errors(tmp_path / "rec")[0]


def test_missing_key_is_named(tmp_path: Path) -> None:
    _recording(tmp_path / "rec", actions=None)
    errors = _errors(tmp_path / "rec")
    assert any("'actions'" in e and "missing" in e for e in errors), errors


def test_wrong_shape_is_named(tmp_path: Path) -> None:
    _recording(tmp_path / "rec", **{"cameras/front/depth": np.full((T, H), 500, np.uint16)})
    errors = _errors(tmp_path / "rec")
    assert any("cameras/front/depth" in e and "(T, H, W)" in e for e in errors), errors


def test_wrong_dtype_is_named(tmp_path: Path) -> None:
    _recording(tmp_path / "rec", actions=np.array([[b"a", b"b"]] * T))
    errors = _errors(tmp_path / "rec")
    assert any("actions" in e and "numeric" in e for e in errors), errors


def test_wrong_length_is_named(tmp_path: Path) -> None:
    _recording(tmp_path / "rec", states=np.zeros((T + 2, 3), np.float32))
    errors = _errors(tmp_path / "rec")
    assert any("states" in e for e in errors), errors


def test_missing_recording_folder(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        open_recording(tmp_path / "nowhere")


# ------------------------------------------------------------------------------- depth and clouds
def test_nan_and_inf_depth_are_dropped_and_counted() -> None:
    depth = torch.full((1, H, W), 0.5)
    depth[0, 0, :3] = float("nan")
    depth[0, 1, :2] = float("inf")
    depth[0, 2, 0] = -1.0
    k = torch.tensor([[8.0, 0, W / 2], [0, 8.0, H / 2], [0, 0, 1]])
    pre = PointCloudPreprocessor(num_random=None, voxel_size=None)
    pts = pre.from_depth(depth, k, torch.eye(4))
    assert pts.shape == (H * W - 6, 3) and torch.isfinite(pts).all()
    assert pre.last_stats["nonfinite_depth"] == 5 and pre.last_stats["nonpositive_depth"] == 1


def test_all_nan_depth_is_an_empty_cloud_error() -> None:
    k = torch.tensor([[8.0, 0, W / 2], [0, 8.0, H / 2], [0, 0, 1]])
    with pytest.raises(EmptyCloudError, match="empty after the 'invalid' stage"):
        PointCloudPreprocessor().from_depth(torch.full((1, H, W), float("nan")), k, None)


def test_empty_cloud_after_cropping_names_the_stage() -> None:
    pre = PointCloudPreprocessor(max_depth=None, crop_min=[0, 0, 0], crop_max=[0.1, 0.1, 0.1])
    with pytest.raises(EmptyCloudError, match="empty after the 'crop' stage .*after_crop=0"):
        pre.from_points(torch.full((50, 3), 2.0))
    assert PointCloudPreprocessor(crop_min=[0, 0, 0], crop_max=[0.1] * 3, allow_empty=True).from_points(
        torch.full((5, 3), 2.0)
    ).shape == (0, 3)


def test_empty_cloud_in_a_recording_is_a_recording_error(tmp_path: Path) -> None:
    _recording(tmp_path / "rec")
    dm = RealRobotDataModule(
        str(tmp_path / "rec"), cache_dir=str(tmp_path / "cache"), crop_min=[5, 5, 5], crop_max=[6, 6, 6], num_workers=0
    )
    with pytest.raises((RecordingError, EmptyCloudError), match="crop"):
        dm.prepare_data()


def test_coordinates_beyond_the_fourier_range_warn_with_the_range() -> None:
    ff = FourierFeatures()  # wavelengths 4 m .. 2 cm: unique range [-2, 2] m
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ff(torch.full((4, 3), 1.9))  # inside: silent
    with pytest.warns(UserWarning, match=r"inputs span \[.*5\.000\] m, outside the unique range \[-2, 2\] m"):
        ff(torch.tensor([[0.0, 0.0, 5.0]]))
    assert FourierFeatures(include_input=True)(torch.tensor([[0.0, 0.0, 5.0]])).shape == (1, 99)


# --------------------------------------------------------------------------------- episode caches
@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda e: setattr(e, "actions", e.actions[:, :, None]), "key 'actions' must have shape"),
        (lambda e: setattr(e, "points", e.points[:-1]), "key 'points' has 7 frames but 'actions' has 8"),
        (lambda e: e.points.__setitem__(2, e.points[2][:, :2]), "frame 2: key 'points' must have shape"),
        (lambda e: e.points.__setitem__(1, e.points[1][:0]), "frame 1: key 'points' is an empty cloud"),
        (lambda e: e.actions.__setitem__((3, 0), np.nan), "key 'actions' holds NaN or inf"),
        (lambda e: e.proprio.__setitem__((0, 0), np.inf), "key 'proprio' holds NaN or inf"),
        (lambda e: setattr(e, "rgb", np.zeros((8, 1, 4, 4, 3), np.float32)), "key 'rgb' must be uint8"),
        (lambda e: e.points.__setitem__(0, e.points[0] + 1.0e6), "outside the cache range"),
    ],
)
def test_malformed_episode_is_refused_with_episode_and_key(tmp_path: Path, change, message: str) -> None:  # noqa: ANN001
    good, bad = tiny_episodes(num=2)
    change(bad)
    with pytest.raises(ValueError, match=message) as info:
        with EpisodeWriter(tmp_path / "cache", {"source": "x"}) as w:
            w.add(good)
            w.add(bad)
    assert "episode 1" in str(info.value)
    assert not (tmp_path / "cache").exists()


# ------------------------------------------------------------------------ checkpoints versus the env
def _spec(num_cameras: int | None = None) -> dict:
    if num_cameras is not None:
        return {
            "class_path": "fourierpc.encoders.RGB",
            "init_args": {"backbone": "test_resnet", "token_dim": 8, "num_cameras": num_cameras},
        }
    return {
        "class_path": "fourierpc.encoders.DP3",
        "init_args": {"hidden_dims": [8], "token_dim": 8,
                      "point_features": {"class_path": "fourierpc.features.FourierFeatures",
                                         "init_args": {"num_bands": 2}}},
    }  # fmt: skip


def _checkpoint(path: Path, action_dim: int, proprio_dim: int, encoder: dict) -> Path:
    """A checkpoint laid out as ``fourierpc fit`` writes it (class_path hyper-parameters, EMA weights)."""
    goal = {"class_path": "fourierpc.goals.LearnedGoalEmbedding",
            "init_args": {"goals": ["insert the peg into the middle slot"], "dim": 4}}  # fmt: skip
    small = dict(embed_dim=8, num_blocks=1, num_heads=1, num_steps=2, horizon=2)
    policy = Policy(instantiate(encoder), instantiate(goal), action_dim=action_dim, proprio_dim=proprio_dim, **small)
    state = {f"ema_model.{k}": v for k, v in policy.state_dict().items()}
    hp = {"encoder": encoder, "goal_encoder": goal, "action_dim": action_dim, "proprio_dim": proprio_dim, **small}
    torch.save({"hyper_parameters": hp, "state_dict": state}, path)
    return path


def test_checkpoint_with_wrong_action_dim_for_the_env(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from fourierpc.cli.rollout import rollout_main

    ckpt = _checkpoint(tmp_path / "a3.ckpt", action_dim=3, proprio_dim=5, encoder=_spec())
    code = rollout_main(["--ckpt", str(ckpt), "--env", "precision", "--episodes", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert "action_dim 3" in err and "action_dim 4" in err and "'precision'" in err, err
    assert not (tmp_path / "rollouts").exists()


def test_checkpoint_with_wrong_proprio_dim_for_the_env(tmp_path: Path) -> None:
    from fourierpc.policy import load
    from fourierpc.sim.evaluate import evaluate

    policy = load(_checkpoint(tmp_path / "p2.ckpt", action_dim=4, proprio_dim=2, encoder=_spec()))
    with pytest.raises(ValueError, match=r"obs.proprio must be \[B\*T, 2\] \(proprio_dim\), got \(1, 5\)"):
        evaluate(policy, "precision", episodes=1, progress=False)


def test_checkpoint_with_other_camera_set(tmp_path: Path) -> None:
    from fourierpc.policy import load

    policy = load(_checkpoint(tmp_path / "cams.ckpt", action_dim=4, proprio_dim=0, encoder=_spec(num_cameras=2)))
    obs = Observation(points=torch.zeros(1, 4, 3), rgb=torch.zeros(1, 3, 3, 16, 16, dtype=torch.uint8))
    with pytest.raises(ValueError, match="built for num_cameras=2, got Observation.rgb with V=3"):
        policy.predict_action_chunk(obs, "insert the peg into the middle slot")


def test_unknown_goal_for_a_learned_goal_table() -> None:
    table = LearnedGoalEmbedding(["open the drawer", "close the drawer"], dim=4)
    with pytest.raises(KeyError, match=r"unknown goal\(s\) \['open the door'\]; known goals: 'open the drawer'"):
        table(["open the drawer", "open the door"])


def test_checkpoint_that_is_not_a_policy(tmp_path: Path) -> None:
    from fourierpc.policy import load

    torch.save({"weights": torch.zeros(2)}, tmp_path / "x.ckpt")
    with pytest.raises(ValueError, match="is not a Lightning checkpoint \\(no 'hyper_parameters' key\\)"):
        load(tmp_path / "x.ckpt")
    (tmp_path / "torn.ckpt").write_bytes(b"\x80\x02garbage")
    with pytest.raises((ValueError, RuntimeError)):
        load(tmp_path / "torn.ckpt")
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        load(tmp_path / "missing.ckpt")


# --------------------------------------------------------------------------------------- configs
def test_config_with_a_typo(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from fourierpc.cli.main import main
    from reliability._helpers import fit_config

    config = json.loads(fit_config(tmp_path).read_text())
    config["model"]["init_args"]["embed_dimm"] = 32
    path = tmp_path / "typo.yaml"
    path.write_text(json.dumps(config))
    with pytest.raises(SystemExit) as info:
        main(["fit", "--config", str(path)])
    assert info.value.code == 2
    assert "embed_dimm" in capsys.readouterr().err


def test_command_line_typo(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from fourierpc.cli.main import main
    from reliability._helpers import fit_config

    with pytest.raises(SystemExit) as info:
        main(["fit", "--config", str(fit_config(tmp_path)), "--trainer.max_stpes=3"])
    assert info.value.code == 2
    assert "max_stpes" in capsys.readouterr().err


def test_unknown_shipped_config_name(capsys: pytest.CaptureFixture) -> None:
    from fourierpc.cli.main import main

    assert main(["fit", "--config", "no_such_config.yaml"]) == 2
    assert "neither a file nor a shipped config" in capsys.readouterr().err


# ----------------------------------------------------------------------------------- issue-20 cases
@pytest.mark.parametrize("fill", [0, np.nan])
def test_check_fails_a_recording_whose_frames_yield_no_point(tmp_path: Path, fill: float, capsys) -> None:  # noqa: ANN001
    from fourierpc.cli.main import main

    depth = np.full((T, H, W), fill, np.float32) if np.isnan(fill) else np.zeros((T, H, W), np.uint16)
    _recording(tmp_path / "rec", **{"cameras/front/depth": depth})
    errors = _errors(tmp_path / "rec")
    assert len(errors) == T and all("no point left after preprocessing" in e for e in errors)
    assert main(["data", "check", str(tmp_path / "rec")]) == 1
    assert f"{T} errors" in capsys.readouterr().out


def test_check_uses_the_config_preprocessing(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from fourierpc.cli.main import main

    _recording(tmp_path / "rec")  # depth 0.5 m along +z from a camera at z = 1: points at z = 1.5
    assert main(["data", "check", str(tmp_path / "rec")]) == 0
    cfg = tmp_path / "crop.yaml"
    cfg.write_text("data:\n  init_args:\n    crop_min: [-1, -1, -1]\n    crop_max: [1, 1, 0.2]\n")
    assert main(["data", "check", str(tmp_path / "rec"), "--config", str(cfg)]) == 1
    assert "empty after the 'crop' stage" in capsys.readouterr().out


def test_info_reports_timestamps_that_do_not_match_actions(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from fourierpc.cli.main import main

    _recording(tmp_path / "rec", timestamps=np.arange(T - 1, dtype=np.float64) * 0.1)
    assert main(["data", "info", str(tmp_path / "rec")]) == 0
    out = capsys.readouterr().out
    assert f"{T - 1} timestamps for {T} actions" in out


def test_damaged_cache_and_edited_manifest_get_one_line_rc_1(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from fourierpc.cli.main import main

    cache = tmp_path / "cache"
    with EpisodeWriter(cache, {"source": "test"}) as w:
        for ep in tiny_episodes(3):
            w.add(ep)
    manifest = json.loads((cache / "manifest.json").read_text())
    manifest["episodes"][1]["length"] += 2
    (cache / "manifest.json").write_text(json.dumps(manifest))
    for verb in ("info", "check"):
        assert main(["data", verb, str(cache)]) == 1
        cap = capsys.readouterr()
        text = (cap.out + cap.err).strip().splitlines()[-1]
        assert "episode 1 has" in text and "manifest says length" in text and "delete its folder" in text
