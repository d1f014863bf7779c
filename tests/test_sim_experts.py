"""Scripted experts in the real simulators: RollBall-v1 (ManiSkill3) and Door (robosuite) on measured seeds.

Slow: boots ManiSkill3 (Vulkan lavapipe on CPU) and MuJoCo without rendering (see .ci/setup-sim.sh).
Seeds 0-2 succeeded when measured (RollBall 49/50 over seeds 0-49, Door 20/20 over seeds 0-19); each test
asks for at least 2 of 3.
"""

from __future__ import annotations

import pytest
from sim_env import require_maniskill, require_robosuite

pytestmark = [pytest.mark.slow, pytest.mark.sim]

SEEDS = (0, 1, 2)


def test_rollball_expert_rolls_the_ball_into_the_goal() -> None:
    require_maniskill()
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401

    from fourierpc.integrations.maniskill import RollBallExpert
    from fourierpc.integrations.maniskill.experts import _np

    env = gym.make(
        "RollBall-v1",
        obs_mode="none",
        control_mode="pd_ee_delta_pos",
        sim_backend="physx_cpu",
        render_backend="cpu",
        max_episode_steps=100,
    )
    expert = RollBallExpert()
    successes = []
    try:
        for seed in SEEDS:
            env.reset(seed=seed)
            expert.reset(env)
            ok = False
            for _ in range(100):
                _, _, terminated, truncated, info = env.step(expert.act(env))
                ok = bool(_np(info["success"])[0])
                if ok or bool(_np(terminated)[0]) or bool(_np(truncated)[0]):
                    break
            successes.append(ok)
    finally:
        env.close()
    assert sum(successes) >= 2, successes


def test_door_expert_opens_the_latched_door() -> None:
    require_robosuite()
    import robosuite

    from fourierpc.integrations.robosuite import DoorExpert, seed_robosuite

    env = robosuite.make(
        "Door",
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        horizon=300,
        control_freq=20,
    )
    expert = DoorExpert()
    successes = []
    try:
        for seed in SEEDS:
            seed_robosuite(env, seed)
            env.reset()
            expert.reset(env)
            ok = False
            for _ in range(300):
                env.step(expert.act(env))
                if env._check_success():
                    ok = True
                    break
            successes.append(ok)
    finally:
        env.close()
    assert sum(successes) >= 2, successes
