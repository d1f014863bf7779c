"""Tests of ``fourierpc rollout`` with real checkpoints of the deployable policy."""

from __future__ import annotations

import copy
import json

import pytest
import torch
from torch import nn

from fourierpc.cli.main import main
from fourierpc.cli.rollout import default_output_path, method_label
from fourierpc.policy import ConcatEncoders, Policy, instantiate
from fourierpc.sim.results import read_results

ENCODER = {
    "class_path": "fourierpc.encoders.DP3",
    "init_args": {
        "point_features": {"class_path": "fourierpc.features.FourierFeatures"},
        "hidden_dims": [16, 16],
        "token_dim": 16,
    },
}
ARGS = {
    "action_dim": 2,
    "proprio_dim": 2,
    "target_dim": 2,
    "horizon": 4,
    "embed_dim": 32,
    "num_blocks": 1,
    "num_heads": 2,
    "num_steps": 2,
}
GOALS = [f"reach target {s}" for s in range(20)]


def _checkpoint(
    path, pickled: bool = False, eval_env: dict | None = None, eval_envs: list[dict] | None = None
) -> Policy:
    """A Lightning-layout DiffusionPolicy checkpoint (class_path hyper-parameters, EMA weights).

    ``eval_env`` is stored as a datamodule's state (under its class name, as Lightning saves it).
    """
    goal = {"class_path": "fourierpc.goals.LearnedGoalEmbedding", "init_args": {"goals": GOALS, "dim": 8}}
    policy = Policy(instantiate(copy.deepcopy(ENCODER)), instantiate(goal), **ARGS)
    encoder = policy.encoder if pickled else ENCODER
    hp = {"encoder": encoder, "goal_encoder": goal, **ARGS}
    state = {f"ema_model.{k}": v for k, v in policy.state_dict().items()}
    data = {"hyper_parameters": hp, "state_dict": state}
    if eval_env is not None:
        data["PointReachDataModule"] = {"epoch": 1, "eval_env": eval_env}
    if eval_envs is not None:  # a multi-task datamodule's state (ManiSkill, RoboCasa)
        data["PointReachDataModule"] = {"epoch": 1, "eval_envs": eval_envs}
    torch.save(data, path)
    return policy.eval()


def test_rollout_writes_json_table_and_animation(tmp_path, capsys) -> None:
    ckpt = tmp_path / "ckpts" / "last.ckpt"
    ckpt.parent.mkdir()
    _checkpoint(ckpt)
    html = tmp_path / "ep0.html"
    argv = ["rollout", "--ckpt", str(ckpt), "--env", "test_evaluate:PointReachEnv", "--episodes", "3", "--seed", "5"]
    argv += ["--env-kwargs", '{"max_episode_steps": 4}', "--num-envs", "2", "--no-progress", "--animation", str(html)]
    assert main(argv) == 0
    out = default_output_path(ckpt, "test_evaluate:PointReachEnv", 5)
    assert out == tmp_path / "ckpts" / "rollouts" / "last_test_evaluate_PointReachEnv_seed5.json"
    res = read_results(out)
    assert res.checkpoint == str(ckpt.resolve()) and res.method == "DP3+FF"
    assert res.env == "test_evaluate:PointReachEnv" and res.env_kwargs == {"max_episode_steps": 4} and res.seed == 5
    assert [(e.seed, e.length, e.goal, e.error) for e in res.episodes] == [
        (s, 4, f"reach target {s}", None) for s in (5, 6, 7)
    ]
    printed = capsys.readouterr().out
    assert printed.splitlines()[0].split()[:2] == ["task", "episodes"]
    assert "0/3 successful" in printed and str(out) in printed
    assert html.is_file() and (tmp_path / "plotly.min.js").is_file()

    # the same seed gives the same rollouts (rewards depend on every sampled action); another seed does not
    again, other = tmp_path / "again.json", tmp_path / "other.json"
    base = ["rollout", "--ckpt", str(ckpt), "--env", "test_evaluate:PointReachEnv", "--episodes", "3", "--no-progress"]
    base += ["--env-kwargs", '{"max_episode_steps": 4}', "--num-envs", "2", "--method", "mine"]
    assert main([*base, "--seed", "5", "--out", str(again)]) == 0
    assert main([*base, "--seed", "6", "--out", str(other)]) == 0
    rewards = [e["total_reward"] for e in json.loads(out.read_text())["episodes"]]
    assert [e["total_reward"] for e in json.loads(again.read_text())["episodes"]] == rewards
    assert read_results(again).method == "mine"
    shifted = {e.seed: e.total_reward for e in read_results(other).episodes}
    assert shifted[6] != rewards[1]  # same initial state, other sampling noise


def test_rollout_without_env_takes_the_checkpoints_env(tmp_path, capsys) -> None:
    ckpt = tmp_path / "last.ckpt"
    _checkpoint(ckpt, eval_env={"name": "test_evaluate:PointReachEnv", "max_episode_steps": 3, "task": "trained"})
    assert main(["rollout", str(ckpt), "--episodes", "2", "--seed", "4", "--no-progress"]) == 0
    res = read_results(default_output_path(ckpt, "test_evaluate:PointReachEnv", 4))
    assert res.env == "test_evaluate:PointReachEnv" and res.env_kwargs == {"max_episode_steps": 3, "task": "trained"}
    assert [(e.seed, e.length, e.task) for e in res.episodes] == [(4, 3, "trained"), (5, 3, "trained")]
    assert "env from the checkpoint" in capsys.readouterr().out

    # --env-kwargs change the checkpoint's env; --env replaces it
    out = tmp_path / "r.json"
    argv = ["rollout", "--ckpt", str(ckpt), "--episodes", "1", "--no-progress", "--out", str(out)]
    assert main([*argv, "--env-kwargs", '{"max_episode_steps": 2}']) == 0
    assert read_results(out).env_kwargs == {"max_episode_steps": 2, "task": "trained"}
    assert main([*argv, "--env", "test_evaluate:PointReachEnv", "--env-kwargs", '{"max_episode_steps": 2}']) == 0
    res = read_results(out)
    assert res.env_kwargs == {"max_episode_steps": 2} and res.episodes[0].task == "reach"

    # a checkpoint whose datamodule stored no env needs --env; CKPT and --ckpt must agree
    plain = tmp_path / "plain.ckpt"
    _checkpoint(plain)
    assert main(["rollout", str(plain), "--episodes", "1", "--no-progress", "--out", str(out)]) == 2
    assert "give --env" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["rollout", str(plain), "--ckpt", str(ckpt), "--env", "precision"])
    with pytest.raises(SystemExit):
        main(["rollout", "--env", "precision"])


def test_multi_task_checkpoint_rolls_out_the_task_named(tmp_path, capsys) -> None:
    """A multi-task checkpoint stores one env per task; --env-kwargs' env_id picks one, none is an error."""
    ckpt = tmp_path / "multi.ckpt"
    env = "test_evaluate:PointReachEnv"
    specs = [{"name": env, "env_id": t, "max_episode_steps": 2} for t in ("PushCube-v1", "RollBall-v1")]
    _checkpoint(ckpt, eval_envs=specs)
    out = tmp_path / "r.json"
    argv = ["rollout", str(ckpt), "--episodes", "1", "--no-progress", "--out", str(out)]
    assert main(argv) == 2
    assert "trained on 2 tasks (PushCube-v1, RollBall-v1); --env-kwargs names none" in capsys.readouterr().err
    assert main([*argv, "--env-kwargs", '{"env_id": "PokeCube-v1"}']) == 2
    assert "names 'PokeCube-v1', not one of them" in capsys.readouterr().err
    assert main([*argv, "--env-kwargs", '{"env_id": "RollBall-v1"}']) == 0
    res = read_results(out)
    assert res.episodes[0].task == "RollBall-v1" and res.env_kwargs == {"env_id": "RollBall-v1", "max_episode_steps": 2}
    # without --out each task gets its own file beside the checkpoint
    assert main(argv[:-2] + ["--env-kwargs", '{"env_id": "PushCube-v1"}']) == 0
    default = default_output_path(ckpt, f"{env}-PushCube-v1", 0)
    assert read_results(default).episodes[0].task == "PushCube-v1"
    _checkpoint(ckpt, eval_envs=specs[:1])
    assert main(argv) == 0  # one task: no need to name it
    assert read_results(out).episodes[0].task == "PushCube-v1"


def test_pickled_checkpoint_needs_trust(tmp_path, capsys) -> None:
    ckpt = tmp_path / "p.ckpt"
    _checkpoint(ckpt, pickled=True)
    argv = ["rollout", "--ckpt", str(ckpt), "--env", "test_evaluate:PointReachEnv", "--episodes", "1"]
    argv += ["--max-steps", "1", "--no-progress", "--out", str(tmp_path / "r.json")]
    assert main(argv) == 2
    assert "weights_only=False" in capsys.readouterr().err
    assert main([*argv, "--trust-checkpoint"]) == 0
    assert read_results(tmp_path / "r.json").method == "DP3+FF"


def test_bad_arguments(tmp_path, capsys) -> None:
    ckpt = tmp_path / "c.ckpt"
    _checkpoint(ckpt)
    base = ["rollout", "--ckpt", str(ckpt), "--episodes", "1", "--no-progress"]
    assert main([*base, "--env", "precision", "--env-kwargs", "{bad"]) == 2
    assert "--env-kwargs is not valid JSON" in capsys.readouterr().err
    assert main([*base, "--env", "no_such_env"]) == 2
    assert "unknown env 'no_such_env'" in capsys.readouterr().err
    assert main(["rollout", "--ckpt", str(tmp_path / "missing.ckpt"), "--env", "precision"]) == 2
    assert "missing.ckpt" in capsys.readouterr().err
    assert main(["--help"]) == 0
    assert "rollout" in capsys.readouterr().out


def test_method_label() -> None:
    assert method_label(ENCODER) == "DP3+FF"
    rff = {
        "class_path": "fourierpc.encoders.PointPatch",
        "init_args": {"point_features": {"class_path": "GaussianFourierFeatures"}},
    }
    assert method_label(rff) == "PointPatch+RFF"
    plain = {
        "class_path": "fourierpc.encoders.PCM",
        "init_args": {"point_features": {"class_path": "CartesianFeatures"}},
    }
    assert method_label(plain) == "PCM"
    concat = {
        "class_path": "fourierpc.policy.ConcatEncoders",
        "init_args": {"encoders": [ENCODER, {"class_path": "RGB"}]},
    }
    assert method_label(concat) == "DP3+RGB+FF"
    assert method_label(instantiate(copy.deepcopy(ENCODER))) == "DP3+FF"
    dp3 = instantiate(copy.deepcopy(ENCODER))
    assert method_label(ConcatEncoders([dp3, copy.deepcopy(dp3)])) == "DP3+FF"
    assert method_label(nn.Sequential(nn.Linear(1, 1))) == "Sequential"
    assert method_label(None) is None


@pytest.mark.slow
def test_rollout_precision_env_with_workers(tmp_path) -> None:
    from fourierpc.integrations.precision import PrecisionEnv

    goal = {
        "class_path": "fourierpc.goals.LearnedGoalEmbedding",
        "init_args": {"goals": PrecisionEnv().goals, "dim": 8},
    }
    args = {**ARGS, "action_dim": 4, "proprio_dim": 5, "target_dim": 0}
    policy = Policy(instantiate(copy.deepcopy(ENCODER)), instantiate(goal), **args)
    state = {f"ema_model.{k}": v for k, v in policy.state_dict().items()}
    ckpt = tmp_path / "prec.ckpt"
    torch.save({"hyper_parameters": {"encoder": ENCODER, "goal_encoder": goal, **args}, "state_dict": state}, ckpt)
    out = tmp_path / "prec.json"
    argv = ["rollout", "--ckpt", str(ckpt), "--env", "precision", "--episodes", "2", "--workers", "2"]
    argv += ["--max-steps", "2", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    res = read_results(out)
    assert [(e.seed, e.length, e.task, e.error) for e in res.episodes] == [
        (0, 2, "precision", None),
        (1, 2, "precision", None),
    ]
    assert all(e.goal in PrecisionEnv().goals for e in res.episodes)
