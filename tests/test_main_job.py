"""README's main job, shrunk: demos -> ``fourierpc fit`` (precision.yaml) -> rollouts -> success table.

Then the written checkpoint is used the three ways a user would: ``fourierpc rollout``,
``DiffusionPolicy.load_from_checkpoint`` outside the CLI, and ``fourierpc.policy.load`` for a robot.
"""

from __future__ import annotations

import json

import pytest
import torch
import yaml

from fourierpc.cli.main import main

pytestmark = pytest.mark.slow


def test_main_job_end_to_end(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    callbacks = {
        "trainer": {
            "callbacks": [
                {
                    "class_path": "RolloutCallback",
                    "init_args": {"envs": ["precision"], "every_n_epochs": 0, "episodes_per_task": 3, "max_steps": 12},
                },
                {"class_path": "lightning.pytorch.callbacks.ModelCheckpoint", "init_args": {"save_last": True}},
            ]
        }
    }
    (tmp_path / "small.yaml").write_text(yaml.safe_dump(callbacks))
    args = [
        "fit",
        "--config",
        "precision.yaml",
        "--config",
        str(tmp_path / "small.yaml"),
        "--data.init_args.num_demos=4",
        "--data.init_args.batch_size=8",
        "--data.init_args.num_workers=0",
        f"--data.init_args.cache_dir={tmp_path / 'cache'}",
        "--trainer.max_epochs=2",
        "--trainer.check_val_every_n_epoch=1",
        f"--trainer.default_root_dir={tmp_path / 'runs'}",
    ]
    assert main(args) is None
    out = capsys.readouterr().out
    # The run ends with the per-task success table of the rollout callback.
    assert "success" in out.lower() and "precision" in out
    ckpts = sorted((tmp_path / "runs").rglob("last.ckpt"))
    assert ckpts, list((tmp_path / "runs").rglob("*"))
    ckpt = ckpts[0]
    rollouts = sorted((tmp_path / "runs").rglob("rollouts/*.json"))
    assert rollouts, "the callback wrote no rollout JSON"
    record = json.loads(rollouts[-1].read_text())
    assert record["schema"] == "fourierpc.rollout/1" and len(record["episodes"]) == 3

    # fourierpc rollout on the checkpoint, same env and seeds.
    res = tmp_path / "rollout.json"
    assert main(["rollout", "--ckpt", str(ckpt), "--env", "precision", "--episodes", "2", "--out", str(res)]) in (
        0,
        None,
    )
    data = json.loads(res.read_text())
    assert [e["seed"] for e in data["episodes"]] == [0, 1]

    # The checkpoint reloads outside the CLI, and the deployable policy acts.
    from fourierpc.policy import DiffusionPolicy, load
    from fourierpc.sim import make_env

    module = DiffusionPolicy.load_from_checkpoint(str(ckpt), map_location="cpu")
    assert module.hparams["action_dim"] == 4
    policy = load(str(ckpt))
    env = make_env("precision")
    obs = env.reset(seed=0)
    action = policy.select_action(obs, [env.goal])
    assert action.shape == (1, 4) and torch.isfinite(action).all()
