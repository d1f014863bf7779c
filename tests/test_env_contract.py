"""One contract over every registered env (like the encoder one): attributes, seeded reset, step, success flag, close.

Each env of ``list_envs()`` runs against its real simulator on CPU (ManiSkill3 through lavapipe, robosuite
through MuJoCo EGL; see .ci/setup-sim.sh). An env registered without an entry in ``SMALL`` fails the test,
so a new integration cannot skip the contract by accident.
"""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np
import pytest
import sim_env
import torch

from fourierpc import Observation
from fourierpc.sim import list_envs, make_env

SMALL: dict[str, dict[str, Any]] = {
    "precision": {"max_episode_steps": 5},
    "maniskill": {"env_id": "PushCube-v1", "max_episode_steps": 5},
    "robosuite": {"env_name": "Lift", "camera_size": 64, "max_episode_steps": 5},
    "robocasa": {"env_name": "PnPCounterToCab", "camera_size": 64, "max_episode_steps": 5},
}
"""Small settings of each registered env for the contract."""


def _require(name: str) -> None:
    if name == "maniskill":
        sim_env.require_maniskill()
    elif name == "robosuite":
        sim_env.require_robosuite()
    elif name == "robocasa":
        sim_env.require_robosuite()
        if importlib.util.find_spec("robocasa") is None:
            pytest.skip("robocasa and its kitchen assets are not installable from the package index")


def _check_obs(obs: Any, env: Any, where: str) -> None:
    assert isinstance(obs, Observation), f"{where}: {type(obs).__name__} is not an Observation"
    assert obs.batch_size == 1, where
    assert obs.points.ndim == 3 and obs.points.shape[0] == 1 and obs.points.shape[2] == 3, where
    assert obs.points.dtype == torch.float32 and torch.isfinite(obs.points).all(), where
    n = int(obs.lengths[0]) if obs.lengths is not None else obs.points.shape[1]
    assert n > 0, f"{where}: empty cloud"
    if env.proprio_dim:
        assert obs.proprio is not None and tuple(obs.proprio.shape) == (1, env.proprio_dim), where
    else:
        assert obs.proprio is None or obs.proprio.shape[-1] == 0, where


def _valid_points(obs: Observation) -> torch.Tensor:
    n = int(obs.lengths[0]) if obs.lengths is not None else obs.points.shape[1]
    return obs.points[0, :n]


def test_every_registered_env_has_small_settings() -> None:
    assert sorted(list_envs()) == sorted(SMALL), "add the new env's small settings to SMALL"


@pytest.mark.parametrize(
    "name",
    [n if n == "precision" else pytest.param(n, marks=[pytest.mark.slow, pytest.mark.sim]) for n in sorted(SMALL)],
)
def test_env_contract(name: str) -> None:
    _require(name)
    env = make_env(name, **SMALL[name])
    try:
        for attr, kind in [("name", str), ("task", str), ("action_dim", int), ("proprio_dim", int),
                           ("max_episode_steps", int)]:  # fmt: skip
            assert isinstance(getattr(env, attr), kind), f"{name}.{attr} is not a {kind.__name__}"
        assert env.name == name
        assert env.max_episode_steps == SMALL[name]["max_episode_steps"]
        first = env.reset(seed=7)
        _check_obs(first, env, f"{name}.reset")
        assert isinstance(env.goal, str) and env.goal, f"{name}: reset set no goal text"
        goal = env.goal
        again = env.reset(seed=7)
        assert env.goal == goal, f"{name}: the same seed gave another goal"
        assert torch.equal(_valid_points(first), _valid_points(again)), f"{name}: the same seed gave another cloud"
        action = np.zeros(env.action_dim, dtype=np.float32)
        steps = 0
        truncated = terminated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            _check_obs(obs, env, f"{name}.step")
            assert np.isfinite(float(reward)), f"{name}: reward {reward}"
            assert isinstance(bool(terminated), bool) and isinstance(bool(truncated), bool)
            assert "success" in info and isinstance(bool(info["success"]), bool), f"{name}: info lacks success"
            assert steps <= env.max_episode_steps, f"{name}: no truncation after max_episode_steps"
        assert steps == env.max_episode_steps or terminated, f"{name}: ended after {steps} steps without a reason"
    finally:
        env.close()
