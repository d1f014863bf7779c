"""Scripted robosuite demonstrations recorded in RoboCasa's robomimic HDF5 layout."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc._io import atomic_path
from fourierpc.integrations.robosuite.env import make_robosuite, seed_robosuite
from fourierpc.integrations.robosuite.tasks import ROBOSUITE_GOALS

__all__ = ["LOW_DIM_KEYS", "record_robosuite_demos"]


LOW_DIM_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "object-state")


def record_robosuite_demos(
    env_name: str,
    num: int,
    path: str | os.PathLike[str],
    seed: int = 0,
    max_steps: int = 250,
    hold_steps: int = 5,
    max_attempts: int | None = None,
) -> dict[str, Any]:
    """Record ``num`` successful scripted demos in RoboCasa's robomimic HDF5 layout.

    Layout: ``data.attrs["env_args"]`` (JSON: ``env_name``, ``type`` 1, ``env_version``, ``env_kwargs``),
    ``data.attrs["total"]``; per demo ``data/demo_N/{actions, states, rewards, dones, obs/<low-dim keys>}``
    with attributes ``model_file`` (MJCF XML), ``ep_meta`` (JSON with ``lang``, the goal text) and
    ``num_samples``; ``mask/train`` and ``mask/valid`` list the demo names. ``states[t]`` is the flattened
    MuJoCo state before ``actions[t]``. Written to a temporary file and renamed.

    Args:
        env_name: A task in [`SCRIPTED_ROBOSUITE`][fourierpc.integrations.robosuite.experts.SCRIPTED_ROBOSUITE].
        num: Successful demos wanted.
        path: Output ``.hdf5`` path.
        seed: First seed (one per attempt).
        max_steps: Step limit per attempt.
        hold_steps: Steps recorded after the first success.
        max_attempts: Give up after this many (default ``5 * num``).

    Returns:
        ``{"successes", "attempts", "success_rate", "path"}``.

    Raises:
        KeyError: If the task has no scripted expert.
        RuntimeError: If fewer than ``num`` attempts succeed.
    """
    import h5py
    import robosuite

    from fourierpc.integrations.robosuite.experts import SCRIPTED_ROBOSUITE

    if env_name not in SCRIPTED_ROBOSUITE:
        raise KeyError(f"no scripted robosuite expert for {env_name!r} (have: {sorted(SCRIPTED_ROBOSUITE)})")
    env_kwargs: dict[str, Any] = dict(robots=["Panda"], control_freq=20, reward_shaping=False, ignore_done=True)
    env = make_robosuite(env_name, cameras=False, **env_kwargs)
    expert = SCRIPTED_ROBOSUITE[env_name]()
    goal = ROBOSUITE_GOALS.get(env_name, f"Solve {env_name}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    max_attempts = max_attempts if max_attempts is not None else 5 * num
    successes = attempts = 0
    try:
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                data = f.create_group("data")
                total = 0
                while successes < num and attempts < max_attempts:
                    seed_robosuite(env, seed + attempts)
                    attempts += 1
                    obs = env.reset()
                    expert.reset(env)
                    xml = env.sim.model.get_xml()
                    states, actions, rewards, low_dim = [], [], [], {k: [] for k in LOW_DIM_KEYS if k in obs}
                    first_success = None
                    for t in range(max_steps):
                        states.append(np.asarray(env.sim.get_state().flatten(), dtype=np.float64))
                        for k in low_dim:
                            low_dim[k].append(np.asarray(obs[k], dtype=np.float64))
                        action = expert.act(env)
                        obs, reward, _, _ = env.step(action)
                        actions.append(action)
                        rewards.append(float(reward))
                        if first_success is None and env._check_success():
                            first_success = t
                        if first_success is not None and t >= first_success + hold_steps:
                            break
                    if first_success is None:
                        continue
                    n = len(actions)
                    demo = data.create_group(f"demo_{successes}")
                    demo.create_dataset("actions", data=np.asarray(actions, dtype=np.float64))
                    demo.create_dataset("states", data=np.asarray(states))
                    demo.create_dataset("rewards", data=np.asarray(rewards))
                    dones = np.zeros(n, dtype=np.int64)
                    dones[-1] = 1
                    demo.create_dataset("dones", data=dones)
                    for k, v in low_dim.items():
                        demo.create_dataset(f"obs/{k}", data=np.asarray(v))
                    demo.attrs["model_file"] = xml
                    demo.attrs["ep_meta"] = json.dumps({"lang": goal, "seed": seed + attempts - 1})
                    demo.attrs["num_samples"] = n
                    total += n
                    successes += 1
                names = [f"demo_{i}" for i in range(successes)]
                n_valid = max(1, successes // 10) if successes > 1 else 0
                f.create_dataset("mask/train", data=np.array(names[n_valid:], dtype="S"))
                f.create_dataset("mask/valid", data=np.array(names[:n_valid], dtype="S"))
                data.attrs["total"] = total
                data.attrs["env_args"] = json.dumps(
                    {"env_name": env_name, "type": 1, "env_version": robosuite.__version__, "env_kwargs": env_kwargs}
                )
            if successes < num:
                raise RuntimeError(
                    f"{env_name}: only {successes}/{attempts} scripted attempts succeeded (wanted {num})"
                )
    finally:
        env.close()
    return {"successes": successes, "attempts": attempts, "success_rate": successes / attempts, "path": str(path)}
