"""robosuite end to end on CPU: scripted Lift demos in robomimic layout -> replay to depth -> cache, and the adapter.

Slow: runs MuJoCo with offscreen EGL rendering (see .ci/setup-sim.sh).
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch
from sim_env import require_robosuite

require_robosuite()

pytestmark = [pytest.mark.slow, pytest.mark.sim]

SIZE = 64


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from fourierpc.cli.demos import robosuite_demos_main

    out = tmp_path_factory.mktemp("robosuite")
    args = ["--env", "Lift", "--num", "2", "--out", str(out), "--camera-size", str(SIZE)]
    assert robosuite_demos_main(args) == 0
    cache = out / "Lift" / "cache"
    depth_files = sorted((out / "Lift").glob("cache.depth/*.hdf5"))
    return {"source": out / "Lift" / "demo.hdf5", "cache": cache, "depth": depth_files[0]}


def test_robomimic_layout(demos) -> None:
    with h5py.File(demos["source"]) as f:
        args = json.loads(f["data"].attrs["env_args"])
        assert args["env_name"] == "Lift" and args["type"] == 1
        g = f["data/demo_0"]
        assert g["states"].shape[0] == g["actions"].shape[0] == g.attrs["num_samples"]
        assert json.loads(g.attrs["ep_meta"])["lang"] == "Lift the cube."
        assert "<mujoco" in g.attrs["model_file"]
        assert f["data"].attrs["total"] == sum(f[f"data/{d}"].attrs["num_samples"] for d in ("demo_0", "demo_1"))


def test_cache_and_depth_against_independent_unprojection(demos) -> None:
    from fourierpc.data import EpisodeCache
    from fourierpc.geometry import PointCloudPreprocessor
    from fourierpc.integrations.robosuite import ROBOSUITE_CAMERAS

    cache = EpisodeCache(demos["cache"])
    assert cache.num_episodes == 2 and cache.action_dim == 7 and cache.proprio_dim == 9
    assert cache.goals == ["Lift the cube."] * 2
    with h5py.File(demos["depth"]) as f:
        g = f["data/demo_0"]
        cams = [(g[f"obs/{c}_depth"][0, ..., 0], g[f"obs/{c}_intrinsics"][0], g[f"obs/{c}_extrinsics"][0])
                for c in ROBOSUITE_CAMERAS]  # fmt: skip
        state0 = g["states"][0]
    # independent pinhole unprojection in numpy (pixel centres, OpenCV axes, camera-to-world)
    ref = []
    for depth, k, t in cams:
        v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
        cam = np.stack([(u + 0.5 - k[0, 2]) * depth / k[0, 0], (v + 0.5 - k[1, 2]) * depth / k[1, 1], depth], -1)
        world = cam.reshape(-1, 3) @ t[:3, :3].T + t[:3, 3]
        ref.append(world[(depth.reshape(-1) > 0) & (depth.reshape(-1) <= 10.0)])
    ref = np.concatenate(ref)
    pre = PointCloudPreprocessor(max_depth=10.0, num_random=None, voxel_size=None)
    ours = pre.from_depth(
        torch.from_numpy(np.stack([c[0] for c in cams])),
        torch.from_numpy(np.stack([c[1] for c in cams])),
        torch.from_numpy(np.stack([c[2] for c in cams])),
    )
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-4)
    # the cloud sees the cube where the simulator state puts it (the flip and extrinsics are right)
    from fourierpc.integrations.robosuite import make_robosuite

    env = make_robosuite("Lift", cameras=False)
    env.reset()
    env.sim.set_state_from_flattened(state0)
    env.sim.forward()
    cube = env.sim.data.body_xpos[env.cube_body_id].copy()
    env.close()
    near = np.abs(ref - cube).max(1) < 0.025
    assert near.sum() > 10
    assert abs(ref[near][:, 2].max() - (cube[2] + 0.02)) < 0.01  # the cube's top face (half size about 2 cm)
    frame = cache.frame(0, 0)["points"]
    assert np.abs(frame - cube).max(1).min() < 0.02


def test_adapter_matches_converter_frame_and_runs(demos) -> None:
    from fourierpc.integrations.robosuite import RobosuiteEnv, render_depth
    from fourierpc.integrations.robosuite.datamodule import _restore

    env = RobosuiteEnv("Lift", camera_size=SIZE, max_episode_steps=5)
    try:
        with h5py.File(demos["depth"]) as f:
            g = f["data/demo_0"]
            _restore(env.env, g.attrs["model_file"], json.loads(g.attrs["ep_meta"]))
            env.env.sim.set_state_from_flattened(g["states"][0])
            env.env.sim.forward()
            depth, k, t = env.depth()
            for i, cam in enumerate(env.cameras):
                np.testing.assert_allclose(depth[i], g[f"obs/{cam}_depth"][0, ..., 0], atol=1e-6)
                np.testing.assert_allclose(t[i], g[f"obs/{cam}_extrinsics"][0], atol=1e-6)
        assert render_depth(env.env.sim, env.cameras[:1], SIZE, SIZE)[0].shape == (1, SIZE, SIZE)
        obs = env.reset(seed=0)
        assert obs.points.shape[0] == 1 and obs.points.shape[1] > 100 and obs.proprio.shape == (1, 9)
        _check_base_frame(env, obs)
        done = False
        steps = 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(np.zeros(7))
            steps += 1
            done = terminated or truncated
        assert steps == 5 and info["success"] is False and torch.isfinite(obs.points).all()

        def cube_at(seed: int) -> np.ndarray:  # env.sim is rebuilt on every reset: read it afresh
            env.reset(seed=seed)
            return np.array(env.env.sim.data.body_xpos[env.env.cube_body_id])

        first, again, other = cube_at(3), cube_at(3), cube_at(4)
        np.testing.assert_array_equal(first, again)  # same seed, same placement
        assert np.abs(first - other).max() > 1e-4
    finally:
        env.close()


def test_scene_past_three_metres_round_trips_through_the_cache_without_proprio(demos, tmp_path) -> None:
    """The paper's RoboCasa preprocessing crops nothing: every point within 10 m of depth, also those past the
    old int16 cache limit of +-3.2767 m, reaches the cache to 0.1 mm; the datamodule also runs with
    proprioception off. robosuite's arena reaches 3.0 m from its origin, so the real renders are expressed in
    a world frame whose origin lies 2.5 m away (as a kitchen's corner would be): the extrinsics shift."""
    import shutil

    from fourierpc.geometry import PointCloudPreprocessor
    from fourierpc.integrations.robosuite import ROBOSUITE_CAMERAS, RoboCasaDataModule, robocasa_preprocessor

    shift = np.array([2.5, -1.5, 0.0])
    depth_dir = tmp_path / "depth"
    depth_dir.mkdir()
    moved = depth_dir / demos["depth"].name
    shutil.copy(demos["depth"], moved)
    with h5py.File(moved, "r+") as f:
        for demo in f["data"]:
            for c in ROBOSUITE_CAMERAS:
                f[f"data/{demo}/obs/{c}_extrinsics"][:, :3, 3] += shift
        g = f["data/demo_0"]
        cams = [(g[f"obs/{c}_depth"][0, ..., 0], g[f"obs/{c}_intrinsics"][0], g[f"obs/{c}_extrinsics"][0])
                for c in ROBOSUITE_CAMERAS]  # fmt: skip
    full = PointCloudPreprocessor(max_depth=10.0, num_random=None, voxel_size=None).from_depth(
        *(torch.from_numpy(np.stack([c[i] for c in cams])) for i in range(3))
    )
    reach = float(full.abs().max())
    assert reach > 3.3, f"the scene spans only {reach:.2f} m"
    pre = robocasa_preprocessor(num_random=None, voxel_size=None)
    assert pre.params()["crop_min"] is None
    dm = RoboCasaDataModule(
        paths=[str(demos["source"])], cache_dir=str(tmp_path / "cache"), depth_dir=str(depth_dir),
        camera_size=SIZE, num_demos=2, preprocessor=pre, proprio_keys=[], action_dims=7, num_workers=0,
    )  # fmt: skip
    assert dm.proprio_dim == 0
    dm.prepare_data()
    dm.setup()
    cached = dm.cache.frame(0, 0)["points"]
    assert cached.shape == full.shape and dm.cache.proprio_dim == 0
    assert np.abs(cached - full.numpy()).max() <= 0.5e-4 + 1e-6  # 0.1 mm steps, far points included
    lo, hi = dm.cache.extent()
    assert max(np.abs(lo).max(), np.abs(hi).max()) > 3.3
    batch = next(iter(dm.train_dataloader()))
    assert batch["obs"].proprio is None


def _check_base_frame(env, obs) -> None:  # noqa: ANN001
    """The base pose of a real robosuite reset places a BaseFrame that agrees with MuJoCo's own rotation."""
    from fourierpc.frames import BaseFrame

    root = env.env.robots[0].robot_model.root_body
    xmat = torch.as_tensor(np.asarray(env.env.sim.data.get_body_xmat(root)), dtype=torch.float32)
    assert obs.base_pose is not None and obs.base_pose.shape == (1, 7)
    world = obs.points[0]
    based = BaseFrame(rotation="full").observation(obs).points[0]
    # the base's quaternion is MuJoCo's scalar-first one: the frame agrees with MuJoCo's rotation matrix
    torch.testing.assert_close(based, (world - obs.base_pose[0, :3]) @ xmat, atol=1e-5, rtol=0)
    # robosuite's table top (0.8 m up, centred on the world origin) lies 0.56 m ahead of the Panda's base and
    # 0.11 m below it: that is where the base frame puts it
    top = (world[:, 2] - 0.8).abs() < 0.01
    top &= (world[:, 0].abs() < 0.3) & (world[:, 1].abs() < 0.3)
    assert int(top.sum()) > 20
    centre = based[top].mean(0)
    assert abs(float(centre[0]) - 0.56) < 0.1 and abs(float(centre[2]) + 0.11) < 0.02
