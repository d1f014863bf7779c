"""ManiSkill frame conversion and ManiSkillDataModule on files in ManiSkill's replay layout (fast, no simulator)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.maniskill import ManiSkillDataModule, depth_frame, maniskill_preprocessor, pointcloud_frame


def _camera() -> tuple[np.ndarray, np.ndarray]:
    k = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]], np.float32)
    # camera 1 m above the origin looking down: OpenCV z forward = world -z
    cam2world = np.array([[1, 0, 0, 0.1], [0, -1, 0, 0.0], [0, 0, -1, 1.0], [0, 0, 0, 1]], np.float64)
    return k, np.linalg.inv(cam2world)[:3].astype(np.float32)


def test_pointcloud_frame_drops_invalid_and_segments_and_computes_depth() -> None:
    _, extr = _camera()
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.3, 0.3, (100, 3)).astype(np.float32)
    w = (rng.random(100) > 0.3).astype(np.float32)
    seg = rng.integers(0, 4, 100)
    pts, depth = pointcloud_frame(np.concatenate([xyz, w[:, None]], 1), seg[:, None], extr, drop_segmentation_ids=[2])
    keep = (w > 0) & (seg != 2)
    np.testing.assert_allclose(pts.numpy(), xyz[keep])
    # camera looks down from z = 1: depth is 1 - z
    np.testing.assert_allclose(depth.numpy(), 1.0 - xyz[keep, 2], atol=1e-6)


def test_depth_frame_matches_pinhole_reference() -> None:
    k, extr = _camera()
    h, w = 48, 64
    rng = np.random.default_rng(1)
    depth_mm = rng.integers(300, 1500, (1, h, w)).astype(np.int16)
    depth_mm[0, :5] = 0  # invalid rows
    pts, d = depth_frame(depth_mm, k[None], extr[None])
    v, u = np.mgrid[0:h, 0:w]
    z = depth_mm[0] / 1000.0
    x = (u + 0.5 - k[0, 2]) * z / k[0, 0]
    y = (v + 0.5 - k[1, 2]) * z / k[1, 1]
    cam = np.stack([x, y, z], -1).reshape(-1, 3)
    world = cam @ np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]]).T + [0.1, 0, 1.0]
    valid = z.reshape(-1) > 0
    np.testing.assert_allclose(pts.numpy(), world[valid], atol=1e-5)
    np.testing.assert_allclose(d.numpy(), z.reshape(-1)[valid], atol=1e-6)


def _write_replay(path, num_eps: int = 2, t_len: int = 5, env_id: str = "PushCube-v1") -> None:
    _, extr = _camera()
    rng = np.random.default_rng(2)
    eps = []
    with h5py.File(path, "w") as f:
        for e in range(num_eps):
            g = f.create_group(f"traj_{e}")
            g["actions"] = rng.uniform(-1, 1, (t_len, 4)).astype(np.float32)
            xyz = rng.uniform(-0.2, 0.2, (t_len + 1, 256, 3)).astype(np.float32)
            xyz[..., 2] = np.abs(xyz[..., 2]) + 0.01
            xyz[:, :32, 2] = 0.0  # table points
            xyzw = np.concatenate([xyz, np.ones((t_len + 1, 256, 1), np.float32)], -1)
            xyzw[:, -16:, 3] = 0  # invalid
            g["obs/pointcloud/xyzw"] = xyzw
            g["obs/pointcloud/segmentation"] = np.zeros((t_len + 1, 256, 1), np.int16)
            g["obs/sensor_param/base_camera/extrinsic_cv"] = np.repeat(extr[None], t_len + 1, 0)
            g["obs/agent/qpos"] = rng.normal(size=(t_len + 1, 9)).astype(np.float32)
            g["obs/extra/tcp_pose"] = rng.normal(size=(t_len + 1, 7)).astype(np.float32)
            g["env_states/actors/goal_region"] = rng.normal(size=(t_len + 1, 13)).astype(np.float32)
            eps.append({"episode_id": e, "episode_seed": 10 + e, "success": True})
    meta = {"env_info": {"env_id": env_id, "env_kwargs": {}}, "episodes": eps}
    path.with_suffix(".json").write_text(json.dumps(meta))


def write_task_replays(root, tasks=None, num_eps: int = 2) -> list[str]:
    """Tiny replays where ``fourierpc demos maniskill --out root`` puts each task's (``demo_path``)."""
    from fourierpc.integrations.maniskill import PAPER_TASKS, demo_path

    tasks = list(tasks or PAPER_TASKS)
    for env_id in tasks:
        path = demo_path(root, env_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_replay(path, num_eps=num_eps, env_id=env_id)
    return tasks


def test_datamodule_builds_cache_from_replay_layout(tmp_path) -> None:
    path = tmp_path / "traj.h5"
    _write_replay(path)
    dm = ManiSkillDataModule(paths=[str(path)], cache_dir=str(tmp_path / "cache"), num_workers=0, batch_size=3)
    assert (dm.action_dim, dm.proprio_dim, dm.target_dim) == (4, 16, 3)
    dm.prepare_data()
    dm.setup()
    cache = dm.cache
    assert cache.num_episodes == 2 and cache.episode_lengths == [5, 5]
    assert dm.goals == ["Push the cube into the target."]
    with h5py.File(path) as f:
        xyzw = f["traj_1/obs/pointcloud/xyzw"][2]
        target = f["traj_1/env_states/actors/goal_region"][:5, :3]
        qpos = f["traj_1/obs/agent/qpos"][:5]
    keep = (xyzw[:, 3] > 0) & (xyzw[:, 2] > 0.005)
    ref = PointCloudPreprocessor(**{**maniskill_preprocessor().params(), "voxel_size": None}).from_points(
        torch.from_numpy(xyzw[keep, :3])
    )
    frame = cache.frame(1, 2)
    # voxelisation can only merge points: every cached point lies within a voxel of a reference point
    d = np.linalg.norm(frame["points"][:, None] - ref.numpy()[None], axis=-1).min(1)
    assert d.max() < 0.01 * np.sqrt(3)
    assert frame["points"][:, 2].min() > 0.005
    np.testing.assert_allclose(frame["target"], target[2], atol=1e-6)
    np.testing.assert_allclose(cache.proprio(1)[:, :9], qpos, atol=1e-6)
    batch = next(iter(dm.train_dataloader()))
    assert batch["actions"].shape[1:] == (10, 4) and batch["obs"].target.shape[1] == 3


def test_datamodule_reports_bad_files(tmp_path) -> None:
    path = tmp_path / "traj.h5"
    _write_replay(path, num_eps=1)
    with h5py.File(path, "r+") as f:
        del f["traj_0/obs/pointcloud"]
    dm = ManiSkillDataModule(paths=[str(path)], cache_dir=str(tmp_path / "cache"), num_workers=0)
    with pytest.raises(KeyError, match="neither pointcloud"):
        dm.prepare_data()
    (tmp_path / "lonely.h5").write_bytes(path.read_bytes())
    with pytest.raises(FileNotFoundError, match="sidecar"):
        ManiSkillDataModule(paths=[str(tmp_path / "lonely.h5")], cache_dir=str(tmp_path / "c2")).prepare_data()


def test_shipped_config_parses_with_paper_settings(tmp_path) -> None:
    from fourierpc.cli.main import FourierCLI

    tasks = write_task_replays(tmp_path / "demos", num_eps=1)
    args = [
        "--config",
        "maniskill.yaml",
        f"--data.init_args.root={tmp_path / 'demos'}",
        f"--data.init_args.cache_dir={tmp_path}/c",
    ]
    cli = FourierCLI(args, run=False)
    dm = cli.datamodule
    assert dm.train_tasks() == tasks == ["PullCube-v1", "PushCube-v1", "PokeCube-v1", "RollBall-v1"]
    assert dm.proprio_keys == () and dm.proprio_dim == 0  # the paper's policies see no proprioception
    assert cli.model.hparams["action_steps"] == 1
    assert type(dm).__name__ == "ManiSkillDataModule" and dm.horizon == 10 and dm.history == 1
    assert dm.num_demos == 500 and dm.preprocessor.params()["table_height"] == 0.0
    assert dm.preprocessor.max_depth == 2.0 and dm.train_transform.sigma_max == 0.005
    assert cli.trainer.max_epochs == 150 and cli.model.hparams["target_dim"] == 3
    assert cli.model.hparams["goal_encoder"]["class_path"].endswith("CLIPGoalEncoder")


def test_tasks_drive_paths_and_eval_envs_and_proprio_can_be_off(tmp_path) -> None:
    tasks = write_task_replays(tmp_path, ["PushCube-v1", "RollBall-v1"])
    dm = ManiSkillDataModule(tasks=tasks, root=str(tmp_path), num_workers=0, batch_size=2, proprio_keys=[])
    assert dm.cache_dir == str(tmp_path / "cache")
    assert [e["env_id"] for e in dm.eval_envs()] == tasks and all(e["proprio_keys"] == [] for e in dm.eval_envs())
    assert (dm.action_dim, dm.proprio_dim, dm.target_dim) == (4, 0, 3)
    dm.prepare_data()
    dm.setup()
    assert sorted(set(dm.cache.tasks)) == sorted(tasks) and dm.cache.proprio_dim == 0
    batch = next(iter(dm.train_dataloader()))
    assert batch["obs"].proprio is None and batch["obs"].target is not None
    # the same files named by path: the tasks come from the sidecars
    by_path = ManiSkillDataModule(paths=dm.paths, cache_dir=str(tmp_path / "c2"), num_workers=0)
    assert by_path.train_tasks() == tasks and by_path.proprio_dim == 16  # proprioception on (the default)
    with pytest.raises(ValueError, match="either paths"):
        ManiSkillDataModule(paths=dm.paths, tasks=tasks)
    with pytest.raises(ValueError, match="twice"):
        ManiSkillDataModule(tasks=["PushCube-v1", "PushCube-v1"], root=str(tmp_path))


def test_demo_paths_and_multi_task_demo_arguments(tmp_path, capsys) -> None:
    from fourierpc.cli.demos import maniskill_demos_main
    from fourierpc.integrations.maniskill import PAPER_TASKS, demo_path

    assert PAPER_TASKS == ("PullCube-v1", "PushCube-v1", "PokeCube-v1", "RollBall-v1")
    assert demo_path(tmp_path, "PushCube-v1") == (
        tmp_path / "PushCube-v1" / "motionplanning" / "trajectory.pointcloud.pd_ee_delta_pos.physx_cpu.h5"
    )
    assert demo_path(tmp_path, "RollBall-v1").parent == tmp_path / "RollBall-v1" / "scripted"
    for argv, message in (
        (["--env", "all", "--cache-dir", str(tmp_path / "c")], "--cache-dir names one task"),
        (["--env", " , "], "--env"),
        (["--env", "all", "--num", "0"], "--num must be >= 1"),
    ):
        with pytest.raises(SystemExit) as err:
            maniskill_demos_main(argv)
        assert err.value.code == 2 and message in capsys.readouterr().err


def test_rollouts_on_demonstration_seeds_are_warned_about(tmp_path) -> None:
    """Evaluating on a demonstration's seed measures a training state: the callback says so."""
    import types
    import warnings

    from fourierpc.callbacks import RolloutCallback

    tasks = write_task_replays(tmp_path, ["PushCube-v1", "RollBall-v1"])  # episode seeds 10 and 11
    dm = ManiSkillDataModule(tasks=tasks, root=str(tmp_path), num_workers=0, num_demos=1)
    assert dm.demo_seeds() == {"PushCube-v1": [10], "RollBall-v1": [10]}
    trainer = types.SimpleNamespace(datamodule=dm)
    with pytest.warns(UserWarning, match=r"evaluation episodes of PushCube-v1 \(seeds 8-12\) replay demonstration"):
        RolloutCallback(envs=None, episodes_per_task=5, seed=8).setup(trainer, None, "fit")  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RolloutCallback(envs=None, episodes_per_task=5, seed=11).setup(trainer, None, "fit")  # type: ignore[arg-type]


def test_demos_count_replayed_episodes_not_expert_successes(tmp_path) -> None:
    """A success the replay tool could not convert is no demonstration: the next shard makes up for it."""
    from fourierpc.integrations.maniskill import make_maniskill_demos_many
    from fourierpc.integrations.maniskill.demos import _stamp

    shards = tmp_path / "PushCube-v1" / "shards"
    shards.mkdir(parents=True)
    (shards / "settings.json").write_text(json.dumps(_stamp(0, 3, "pd_ee_delta_pos", 100)) + "\n")
    for k, (successes, replayed) in enumerate([([0, 1, 2], [0, 2]), ([3, 4, 5], [3, 4, 5])]):
        path = shards / f"shard_{k:04d}.pointcloud.pd_ee_delta_pos.physx_cpu.h5"
        _write_replay(path, num_eps=len(replayed))
        meta = json.loads(path.with_suffix(".json").read_text())
        for entry, seed in zip(meta["episodes"], replayed, strict=True):
            entry["episode_seed"] = seed
        path.with_suffix(".json").write_text(json.dumps(meta))
        done = {"index": k, "seeds": [3 * k, 3 * k + 1, 3 * k + 2], "successes": successes, "replayed": str(path)}
        (shards / f"shard_{k:04d}.done.json").write_text(json.dumps(done))  # marked before replayed_seeds existed
    made = make_maniskill_demos_many(["PushCube-v1"], num=3, out_dir=tmp_path, workers=1, shard_size=3, progress=False)
    info = made["PushCube-v1"]
    assert (info["shards"], info["resumed_shards"], info["successes"], info["replay_dropped"]) == (2, 2, 6, 1)
    meta = json.loads(Path(info["replayed"]).with_suffix(".json").read_text())
    assert [e["episode_seed"] for e in meta["episodes"]] == [0, 2, 3]
