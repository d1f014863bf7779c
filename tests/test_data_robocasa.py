"""RoboCasaDataModule on files in RoboCasa's robomimic layout that already hold depth (fast, no simulator)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from fourierpc.integrations.robosuite import RoboCasaDataModule, demo_names, has_depth

CAMS = ("robot0_agentview_left", "robot0_agentview_right", "robot0_eye_in_hand")


def _write(path, with_depth: bool = True, t_len: int = 4, env_name: str = "TurnOnStove") -> None:
    k = np.array([[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]], np.float32)
    t = np.eye(4, dtype=np.float32)
    t[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    t[:3, 3] = [0, 0, 2.0]
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {"layout_ids": 1}})
        for d in range(2):
            g = data.create_group(f"demo_{d}")
            g["actions"] = rng.uniform(-1, 1, (t_len, 12))
            g["states"] = rng.normal(size=(t_len, 20))
            g.attrs["model_file"] = "<mujoco/>"
            g.attrs["ep_meta"] = json.dumps({"lang": f"turn on burner {d}"})
            for key, dim in (("robot0_base_to_eef_pos", 3), ("robot0_base_to_eef_quat", 4), ("robot0_gripper_qpos", 2)):
                g[f"obs/{key}"] = rng.normal(size=(t_len, dim))
            if with_depth:
                for c in CAMS:
                    g[f"obs/{c}_depth"] = rng.uniform(0.5, 1.5, (t_len, 32, 32, 1)).astype(np.float32)
                g.attrs["camera_info"] = json.dumps(
                    {c: {"intrinsics": k.tolist(), "extrinsics": t.tolist()} for c in CAMS}
                )
        f["mask/train"] = np.array([b"demo_1"])


def test_reads_depth_files_directly(tmp_path) -> None:
    path = tmp_path / "demo.hdf5"
    _write(path)
    with h5py.File(path) as f:
        assert has_depth(f, CAMS) and demo_names(f, "train") == ["demo_1"]
    dm = RoboCasaDataModule(paths=[str(path)], cache_dir=str(tmp_path / "cache"), num_workers=0, batch_size=2)
    assert (dm.action_dim, dm.proprio_dim, dm.target_dim) == (7, 9, 0)
    dm.prepare_data()
    dm.setup()
    cache = dm.cache
    assert cache.num_episodes == 2 and sorted(cache.goals) == ["turn on burner 0", "turn on burner 1"]
    with h5py.File(path) as f:
        depth = f["data/demo_0/obs/robot0_eye_in_hand_depth"][1, ..., 0]
        actions = f["data/demo_0/actions"][:, :7]
    np.testing.assert_allclose(cache.actions(0), actions, atol=1e-6)
    pts = cache.frame(0, 1)["points"]
    # all three cameras sit 2 m above the origin looking down: z = 2 - depth within a 1 cm voxel
    assert pts[:, 2].min() > 2.0 - depth.max() - 0.01 and pts[:, 2].max() < 2.0 - depth.min() + 0.01
    batch = next(iter(dm.train_dataloader()))
    assert batch["actions"].shape[1:] == (20, 7)


def test_filter_key_and_errors(tmp_path) -> None:
    path = tmp_path / "demo.hdf5"
    _write(path)
    dm = RoboCasaDataModule(paths=[str(path)], cache_dir=str(tmp_path / "c"), filter_key="train", num_workers=0)
    dm.prepare_data()
    dm.setup()
    assert dm.cache.num_episodes == 1
    with pytest.raises(KeyError, match="mask/nope"):
        RoboCasaDataModule(paths=[str(path)], cache_dir=str(tmp_path / "c2"), filter_key="nope").prepare_data()
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as f:
        f.create_group("data")
    with pytest.raises(ValueError, match="no data/demo_N"):
        RoboCasaDataModule(paths=[str(bad)], cache_dir=str(tmp_path / "c3")).prepare_data()


def write_task_demos(root, tasks) -> list[str]:
    """Tiny demo files (with depth) at ``<root>/<task>/demo.hdf5``, the layout ``tasks`` reads."""
    for task in tasks:
        (root / task).mkdir(parents=True, exist_ok=True)
        _write(root / task / "demo.hdf5", env_name=task)
    return list(tasks)


def test_shipped_config_parses_with_paper_settings(tmp_path) -> None:
    from fourierpc.cli.main import FourierCLI
    from fourierpc.integrations.robosuite import ROBOCASA_TASKS

    write_task_demos(tmp_path / "demos", ROBOCASA_TASKS)
    args = ["--config", "robocasa.yaml", f"--data.init_args.root={tmp_path / 'demos'}",
            f"--data.init_args.cache_dir={tmp_path}/c"]  # fmt: skip
    cli = FourierCLI(args, run=False)
    dm = cli.datamodule
    assert type(dm).__name__ == "RoboCasaDataModule" and dm.horizon == 20 and dm.num_demos == 50
    assert dm.cameras == CAMS and dm.preprocessor.max_depth == 10.0 and dm.train_transform.sigma_max == 0.002
    assert dm.train_transform.distribution == "uniform"  # the paper's VariableJitter
    assert dm.preprocessor.params()["crop_min"] is None  # no crop, as in the paper
    assert cli.trainer.max_epochs == 50 and dm.action_dim == 7 and dm.camera_size == 224
    assert dm.train_tasks() == list(ROBOCASA_TASKS) and len(ROBOCASA_TASKS) == 16
    assert dm.proprio_dim == 0 and cli.model.hparams["action_steps"] == 1
    specs = dm.eval_envs()
    assert [s["env_name"] for s in specs] == list(ROBOCASA_TASKS)
    assert all(s["name"] == "robocasa" and s["proprio_keys"] == [] and s["camera_size"] == 224 for s in specs)


def test_paper_goal_texts_and_dynamic_goals(tmp_path) -> None:
    from fourierpc.integrations.robosuite import ROBOCASA_GOALS, robocasa_goal

    assert robocasa_goal("CloseDrawer", "close the left drawer") == "Close a drawer."
    assert robocasa_goal("TurnOnStove", "turn on the front left burner") == "turn on the front left burner"
    assert robocasa_goal("CloseDrawer", "close the left drawer", source="episode") == "close the left drawer"
    assert robocasa_goal("Lift", "Lift the cube.") == "Lift the cube."
    tasks = write_task_demos(tmp_path, ["CloseDrawer", "TurnOnStove"])
    dm = RoboCasaDataModule(tasks=tasks, root=str(tmp_path), num_workers=0, batch_size=2, proprio_keys=[])
    assert (dm.action_dim, dm.proprio_dim) == (7, 0)
    dm.prepare_data()
    dm.setup()
    by_task = {}
    for i in range(dm.cache.num_episodes):
        by_task.setdefault(dm.cache.tasks[i], set()).add(dm.cache.goals[i])
    assert by_task["CloseDrawer"] == {ROBOCASA_GOALS["CloseDrawer"]}  # the paper's table text
    assert by_task["TurnOnStove"] == {"turn on burner 0", "turn on burner 1"}  # varies per episode: kept
    assert next(iter(dm.train_dataloader()))["obs"].proprio is None
    with pytest.raises(ValueError, match="either paths"):
        RoboCasaDataModule()
    with pytest.raises(ValueError, match="goal_source"):
        RoboCasaDataModule(tasks=tasks, root=str(tmp_path), goal_source="nope")
