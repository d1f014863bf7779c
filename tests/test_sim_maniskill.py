"""ManiSkill3 end to end on CPU: motion-planned demos -> point-cloud replay -> cache, and the adapter.

Slow: boots the real simulator (Vulkan lavapipe on CPU, see .ci/setup-sim.sh).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from sim_env import require_maniskill

require_maniskill()

pytestmark = [pytest.mark.slow, pytest.mark.sim]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from fourierpc.cli.demos import maniskill_demos_main

    out = tmp_path_factory.mktemp("maniskill")
    assert maniskill_demos_main(["--env", "PushCube-v1", "--num", "2", "--out", str(out)]) == 0
    replayed = out / "PushCube-v1" / "motionplanning" / "trajectory.pointcloud.pd_ee_delta_pos.physx_cpu.h5"
    return {"out": out, "replayed": replayed, "cache": out / "PushCube-v1" / "cache"}


@pytest.fixture(scope="module")
def env():
    from fourierpc.integrations.maniskill import ManiSkillEnv

    e = ManiSkillEnv("PushCube-v1", max_episode_steps=100)
    yield e
    e.close()


def test_demo_command_builds_cache(demos) -> None:
    from fourierpc.data import EpisodeCache

    cache = EpisodeCache(demos["cache"])
    assert cache.num_episodes == 2
    assert (cache.action_dim, cache.proprio_dim, cache.target_dim) == (4, 16, 3)
    assert all(60 <= n <= 100 for n in cache.episode_lengths)
    assert cache.goals == ["Push the cube into the target."] * 2
    pts = cache.frame(0, 0)["points"]
    assert pts.shape[0] > 200 and pts[:, 2].min() > 0.005  # table and ground removed


def test_adapter_matches_datamodule_frame_and_replays_to_success(demos, env) -> None:
    from fourierpc.data import EpisodeCache

    meta = json.loads(demos["replayed"].with_suffix(".json").read_text())
    seed = meta["episodes"][0]["episode_seed"]
    cache = EpisodeCache(demos["cache"])
    obs = env.reset(seed=seed)
    frame = cache.frame(0, 0)
    assert obs.points.shape == (1, frame["points"].shape[0], 3)
    # identical preprocessing of the same frame, up to the cache's 0.1 mm quantisation
    np.testing.assert_allclose(np.sort(obs.points[0].numpy(), 0), np.sort(frame["points"], 0), atol=6e-5)
    np.testing.assert_allclose(obs.proprio[0].numpy(), frame["proprio"], atol=1e-5)
    np.testing.assert_allclose(obs.target[0].numpy(), frame["target"], atol=1e-5)
    success = False
    for a in cache.actions(0):
        obs, reward, terminated, truncated, info = env.step(a)
        success = success or info["success"]
    assert success and isinstance(reward, float)


def test_depth_mode_unprojection_matches_maniskill_pointcloud(env) -> None:
    import gymnasium as gym

    from fourierpc.integrations.maniskill import depth_frame

    rgbd = gym.make("PushCube-v1", obs_mode="depth", sim_backend="physx_cpu", render_backend="cpu",
                    sensor_configs=dict(shader_pack="minimal"))  # fmt: skip
    try:
        o, _ = rgbd.reset(seed=3)
    finally:
        rgbd.close()
    env.reset(seed=3)
    xyzw = env.last_raw["xyzw"][0]
    ref = xyzw[xyzw[:, 3] > 0, :3].numpy()
    p = o["sensor_param"]["base_camera"]
    pts, _ = depth_frame(o["sensor_data"]["base_camera"]["depth"][0][None], p["intrinsic_cv"], p["extrinsic_cv"])
    # ManiSkill's own cloud vs our unprojection of its (millimetre) depth image, nearest neighbours
    d = torch.cdist(pts[::7], torch.from_numpy(ref)).min(1).values
    assert pts.shape[0] > 0.9 * ref.shape[0]
    # measured: median about 0.1 mm, 99th percentile about 2.4 mm (far background at millimetre depth steps)
    assert float(d.median()) < 1e-3 and float(d.quantile(0.99)) < 4e-3 and float(d.max()) < 1e-2


def test_scripted_pokecube_expert_succeeds(tmp_path) -> None:
    from fourierpc.integrations.maniskill import record_seeds

    ok = record_seeds("PokeCube-v1", range(4), tmp_path / "poke.h5")
    assert len(ok) >= 2 and (tmp_path / "poke.json").is_file()
    meta = json.loads((tmp_path / "poke.json").read_text())
    assert [e["episode_seed"] for e in meta["episodes"]] == ok


def _trajectories(path) -> list[np.ndarray]:  # noqa: ANN001
    import h5py

    with h5py.File(path) as f:
        return [np.asarray(f[f"traj_{i}/actions"]) for i in range(len(f))]


def test_demos_on_two_workers_are_the_one_workers_and_resume(tmp_path, capfd, monkeypatch) -> None:
    """The same seeds, episodes and replayed actions whatever the number of workers; done shards are kept.

    Also: ManiSkill's "not installed with git" notice, printed by every worker of a library call, is gone from
    the workers of a process that set the CLI's quiet-notices variable.
    """
    from fourierpc._notices import QUIET_ENV
    from fourierpc.integrations.maniskill import make_maniskill_demos_many

    notice = "mani_skill is not installed with git"
    kw = dict(num=3, shard_size=2, progress=False)
    monkeypatch.delenv(QUIET_ENV, raising=False)
    capfd.readouterr()
    one = make_maniskill_demos_many(["PushCube-v1"], out_dir=tmp_path / "one", workers=1, **kw)["PushCube-v1"]
    assert notice in capfd.readouterr().err  # the library alone keeps ManiSkill's notices
    monkeypatch.setenv(QUIET_ENV, "1")  # what the CLI's quiet_notices sets
    two = make_maniskill_demos_many(["PushCube-v1"], out_dir=tmp_path / "two", workers=2, **kw)["PushCube-v1"]
    assert notice not in capfd.readouterr().err
    seeds = [
        [e["episode_seed"] for e in json.loads(Path(r["replayed"]).with_suffix(".json").read_text())["episodes"]]
        for r in (one, two)
    ]
    assert seeds[0] == seeds[1] and len(seeds[0]) == 3
    for a, b in zip(_trajectories(one["replayed"]), _trajectories(two["replayed"]), strict=True):
        np.testing.assert_array_equal(a, b)
    assert (one["attempts"], one["success_rate"]) == (two["attempts"], two["success_rate"])
    # an interrupted run: the last shard's mark is gone; a rerun redoes that shard only
    shards = tmp_path / "one" / "PushCube-v1" / "shards"
    first = shards / "shard_0000.done.json"
    stamp = first.stat().st_mtime_ns
    (shards / f"shard_{one['shards'] - 1:04d}.done.json").unlink()
    again = make_maniskill_demos_many(["PushCube-v1"], out_dir=tmp_path / "one", workers=1, **kw)["PushCube-v1"]
    assert again["resumed_shards"] == one["shards"] - 1 and first.stat().st_mtime_ns == stamp
    for a, b in zip(_trajectories(one["replayed"]), _trajectories(again["replayed"]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_reset_takes_one_seed_per_sub_env(env) -> None:
    """The vectorised-evaluation path passes a list of seeds (one per sub-env); with one env it is that seed."""
    a = env.reset(seed=[3])
    b = env.reset(seed=3)
    assert torch.equal(a.points, b.points) and torch.equal(a.target, b.target)
    with pytest.raises(ValueError, match="2 seeds for num_envs=1"):
        env.reset(seed=[1, 2])


def test_end_effector_frame_reads_the_tcp_pose_of_a_real_reset(demos, env) -> None:
    from fourierpc.data import EpisodeCache
    from fourierpc.frames import EndEffectorFrame, quaternion_matrix

    obs = env.reset(seed=0)
    assert obs.ee_pose is not None and obs.ee_pose.shape == (1, 7)
    # ManiSkill's tcp_pose is [p, q] with q scalar first: the Panda's gripper points down, so the
    # frame's z axis (its approach direction) is the world's -z, and its position is the proprio's tail
    rot = quaternion_matrix(obs.ee_pose[:, 3:])[0]
    assert float(rot[2, 2]) < -0.95
    torch.testing.assert_close(obs.ee_pose, obs.proprio[:, -7:])
    frame = EndEffectorFrame(rotation="full", action_dims=[0, 1, 2], target_dims=3)
    frame.check(action_dim=env.action_dim, target_dim=3)
    seen = frame.observation(obs)
    expected = (obs.points - obs.ee_pose[:, None, :3]) @ rot
    torch.testing.assert_close(seen.points, expected)
    assert float(seen.points[0, :, 2].max()) > 0.0  # the table side lies ahead of the gripper (+z in its frame)
    torch.testing.assert_close(seen.target[0], (obs.target[0] - obs.ee_pose[0, :3]) @ rot)
    # the demonstrations' cache holds the same pose per frame, so the labels can be expressed in the frame
    cache = EpisodeCache(demos["cache"])
    poses = cache.vector(0, "ee_pose")
    assert poses.shape == (cache.episode_lengths[0], 7)
    np.testing.assert_allclose(poses, cache.proprio(0)[:, -7:], atol=1e-6)


def test_tcp_heading_is_the_root_frame_that_actions_move_in() -> None:
    """The premise of the TCP-frame lever (studies/maniskill/ego_frame.yaml), on RollBall (robot turned -90 deg).

    ``pd_ee_delta_pos`` moves the TCP in the robot root's axes, and the TCP's heading is the root's, so
    ``EndEffectorFrame(rotation="yaw")`` expresses the cloud in the axes the actions already live in: the
    same action means the same motion of the gripper relative to the scene on every task.
    """
    from fourierpc.frames import EndEffectorFrame, quaternion_matrix
    from fourierpc.integrations.maniskill import ManiSkillEnv

    env = ManiSkillEnv("RollBall-v1", max_episode_steps=100)
    try:
        obs = env.reset(seed=3)
        root = quaternion_matrix(env._unwrapped.agent.robot.pose.q.reshape(1, 4).float())[0]
        tcp = quaternion_matrix(obs.ee_pose[:, 3:].float())[0]
        root_yaw = float(torch.atan2(root[1, 0], root[0, 0]))
        tcp_yaw = float(torch.atan2(tcp[1, 0], tcp[0, 0]))
        assert abs(np.degrees(root_yaw) + 90.0) < 0.1 and abs(np.degrees(tcp_yaw - root_yaw)) < 3.0
        before = obs.ee_pose[0, :3].clone()
        for _ in range(5):
            obs, *_ = env.step(np.array([1.0, 0.0, 0.0, 1.0], np.float32))  # +x of the root: world -y here
        moved = obs.ee_pose[0, :3] - before
        assert float(moved[1]) < -0.05 and abs(float(moved[0])) < 0.3 * abs(float(moved[1]))
        frame = EndEffectorFrame(rotation="yaw", target_dims=3)
        seen = frame.observation(obs)
        rel = obs.target[0, :2] - obs.ee_pose[0, :2]  # the goal, about 1.2 m beyond the ball along world -y
        assert float(seen.target[0, 0]) == pytest.approx(float(-rel[1]), abs=0.06)  # ... ahead: along +x
    finally:
        env.close()


def test_an_emptied_cloud_becomes_the_tcp_point() -> None:
    """A frame whose preprocessing leaves nothing (the arm out of the workspace box) still has one point."""
    from fourierpc.integrations.maniskill import ManiSkillEnv, maniskill_preprocessor

    nothing = maniskill_preprocessor(crop_min=(5.0, 5.0, 5.0), crop_max=(6.0, 6.0, 6.0))  # a box with no scene in it
    env = ManiSkillEnv("PushCube-v1", preprocessor=nothing)
    try:
        obs = env.reset(seed=0)
        assert obs.points.shape == (1, 1, 3) and env.empty_frames == 1
        torch.testing.assert_close(obs.points[0, 0], obs.ee_pose[0, :3])
    finally:
        env.close()
