"""Tests of fourierpc.sim.evaluate and fourierpc.sim.results with a tiny real point-reaching env."""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import time
from collections.abc import Sequence

import numpy as np
import pytest
import torch

from fourierpc.sim.evaluate import EnvBuildError, evaluate, resolve_env_spec
from fourierpc.sim.results import (
    SCHEMA,
    EpisodeRecord,
    EvalResult,
    format_summary_table,
    read_results,
    summarize,
    write_results,
)
from fourierpc.types import Observation

STEP = 0.1
TOL = 0.05


class PointReachEnv:
    """2-D point reaching: move the agent to the target; the cloud is a ring around each of them.

    Failure injection by episode seed: ``reset_error_seeds`` raise in ``reset``, ``step_error_seeds`` raise at
    step 2, ``slow_seeds`` sleep ``slow_s`` per step, ``kill_seeds`` SIGKILL their own process at step 2 and
    ``hang_seeds`` sleep forever at step 2 (the last two only make sense inside worker processes).
    """

    builds = 0

    def __init__(
        self,
        max_episode_steps: int = 40,
        task: str = "reach",
        reset_error_seeds: Sequence[int] = (),
        step_error_seeds: Sequence[int] = (),
        slow_seeds: Sequence[int] = (),
        slow_s: float = 0.0,
        kill_seeds: Sequence[int] = (),
        hang_seeds: Sequence[int] = (),
        ring: int = 8,
        env_id: str | None = None,
    ) -> None:
        PointReachEnv.builds += 1
        self.name = "point_reach"
        self.task = env_id or task  # env_id: how a multi-task checkpoint's spec names its task
        self.goal = ""
        self.action_dim = 2
        self.proprio_dim = 2
        self.max_episode_steps = max_episode_steps
        self.reset_error_seeds = set(reset_error_seeds)
        self.step_error_seeds = set(step_error_seeds)
        self.slow_seeds = set(slow_seeds)
        self.slow_s = slow_s
        self.kill_seeds = set(kill_seeds)
        self.hang_seeds = set(hang_seeds)
        angles = np.linspace(0, 2 * np.pi, ring, endpoint=False)
        self.ring = 0.02 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        self.seed: int | None = None
        self.t = 0

    def _obs(self) -> Observation:
        pts2 = np.concatenate([self.pos + self.ring, self.target + self.ring])
        pts = np.concatenate([pts2, np.zeros((len(pts2), 1))], axis=1).astype(np.float32)
        # clouds of different sizes per episode exercise the padding in Observation.collate
        n = len(pts) - (self.seed or 0) % 3
        return Observation(
            points=torch.from_numpy(pts[None, :n].copy()),
            proprio=torch.tensor(self.pos[None], dtype=torch.float32),
            target=torch.tensor(self.target[None], dtype=torch.float32),
        )

    def reset(self, seed: int | None = None) -> Observation:
        if seed in self.reset_error_seeds:
            raise RuntimeError(f"reset exploded for seed {seed}")
        rng = np.random.default_rng(seed)
        self.pos = rng.uniform(-1, 1, 2)
        self.target = rng.uniform(-1, 1, 2)
        self.seed = seed
        self.t = 0
        self.goal = f"reach target {seed}"
        return self._obs()

    def step(self, action: np.ndarray):
        if action.shape != (2,):
            raise ValueError(f"bad action shape {action.shape}")
        self.t += 1
        if self.t == 2 and self.seed in self.step_error_seeds:
            raise ValueError(f"step exploded for seed {self.seed}")
        if self.t == 2 and self.seed in self.kill_seeds:
            os.kill(os.getpid(), signal.SIGKILL)
        if self.t == 2 and self.seed in self.hang_seeds:
            time.sleep(1e6)
        if self.seed in self.slow_seeds:
            time.sleep(self.slow_s)
        norm = np.linalg.norm(action)
        if norm > STEP:
            action = action * (STEP / norm)
        self.pos = self.pos + action
        dist = float(np.linalg.norm(self.pos - self.target))
        success = dist < TOL
        return self._obs(), -dist, success, False, {"success": success}

    def close(self) -> None:
        pass


class GreedyPolicy:
    """Moves straight to the target at full speed; records every batch it sees."""

    def __init__(self) -> None:
        self.calls: list[int] = []
        self.resets = 0
        self.first_obs: list[Observation] = []
        self.goals: list[list[str]] = []
        self._fresh = False

    def reset(self) -> None:
        self.resets += 1
        self._fresh = True

    def select_action(self, obs: Observation, goal: Sequence[str]) -> torch.Tensor:
        assert obs.batch_size == len(goal)
        if self._fresh:
            self.first_obs.append(obs)
            self.goals.append(list(goal))
            self._fresh = False
        self.calls.append(obs.batch_size)
        return self.direction(obs)

    @staticmethod
    def direction(obs: Observation) -> torch.Tensor:
        delta = obs.target - obs.proprio
        norm = delta.norm(dim=1, keepdim=True).clamp_min(1e-9)
        return delta / norm * torch.clamp(norm, max=STEP)


class ZeroPolicy(GreedyPolicy):
    """Never moves."""

    def select_action(self, obs: Observation, goal: Sequence[str]) -> torch.Tensor:
        super().select_action(obs, goal)
        return torch.zeros(obs.batch_size, 2)


class NoisyPolicy(GreedyPolicy):
    """Greedy plus torch-random noise (a stand-in for a diffusion policy's sampling noise)."""

    def select_action(self, obs: Observation, goal: Sequence[str]) -> torch.Tensor:
        return super().select_action(obs, goal) + 0.08 * torch.randn(obs.batch_size, 2)


def steps_to_reach(seed: int) -> int:
    """Independent reference: steps the greedy policy needs from the env's initial state for ``seed``."""
    rng = np.random.default_rng(seed)
    pos, target = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    d = float(np.linalg.norm(pos - target))
    return 0 if d < TOL else math.floor((d - TOL) / STEP) + 1


def test_greedy_policy_lengths_match_reference() -> None:
    policy = GreedyPolicy()
    res = evaluate(policy, PointReachEnv, episodes=7, seed=100, num_envs=3, progress=False)
    assert [r.episode for r in res.episodes] == list(range(7))
    assert [r.seed for r in res.episodes] == list(range(100, 107))
    expected = [steps_to_reach(s) for s in range(100, 107)]
    assert all(0 < e <= 40 for e in expected)
    assert [r.length for r in res.episodes] == expected
    assert all(r.success and r.error is None for r in res.episodes)
    assert [r.goal for r in res.episodes] == [f"reach target {s}" for s in range(100, 107)]
    assert res.env == "point_reach" and res.summary["success_rate"] == 1.0
    # waves of 3, 3, 1 envs: one batched call per step, as many steps as the wave's longest episode
    assert policy.resets == 3
    waves = [expected[0:3], expected[3:6], expected[6:7]]
    assert policy.calls == [b for w in waves for b in [len(w)] * max(w)]
    assert res.extra["env_steps"] == sum(expected)


def test_failing_policy_runs_to_step_limit() -> None:
    res = evaluate(ZeroPolicy(), PointReachEnv, episodes=4, num_envs=4, max_steps=12, progress=False)
    assert all(not r.success and r.length == 12 and r.error is None for r in res.episodes)
    summary = res.summary
    assert summary["success_rate"] == 0.0 and summary["mean_length"] == 12.0 and summary["errors"] == 0


class LeavingPolicy(GreedyPolicy):
    """Greedy until it has reached the target once, then moves off along +x at full speed for good."""

    def reset(self) -> None:
        super().reset()
        self.reached: torch.Tensor | None = None

    def select_action(self, obs: Observation, goal: Sequence[str]) -> torch.Tensor:
        greedy = super().select_action(obs, goal)
        if self.reached is None:
            self.reached = torch.zeros(obs.batch_size, dtype=torch.bool)
        self.reached |= (obs.target - obs.proprio).norm(dim=1) < TOL
        away = torch.tensor([STEP, 0.0]).expand_as(greedy)
        return torch.where(self.reached[:, None], away, greedy)


def test_success_once_and_at_end() -> None:
    """ManiSkill's two rates: reached once (``success``) against still solved at the last step."""
    env = PointReachEnv  # terminates at a success, as ManiSkill's tasks do: without stop_on_success it goes on
    kw = {"episodes": 4, "seed": 100, "num_envs": 4, "max_steps": 40, "progress": False}
    stay = evaluate(GreedyPolicy(), env, stop_on_success=False, **kw)
    leave = evaluate(LeavingPolicy(), env, stop_on_success=False, **kw)
    stopped = evaluate(LeavingPolicy(), env, **kw)
    assert all(r.success and r.success_at_end and r.length == 40 for r in stay.episodes)
    assert all(r.success and not r.success_at_end and r.length == 40 for r in leave.episodes)
    assert [r.length for r in stopped.episodes] == [steps_to_reach(s) for s in range(100, 104)]
    assert all(r.success and r.success_at_end is None for r in stopped.episodes)  # ended at it: not recorded
    assert "at end" not in format_summary_table([stopped]) and "at end" in format_summary_table([leave])
    s = leave.summary
    assert s["success_rate"] == 1.0 and s["success_at_end_rate"] == 0.0 and s["success_at_end_mean"] == 0.0
    assert EvalResult.from_dict(leave.to_dict()).episodes == leave.episodes


def test_two_policies_face_the_same_initial_states() -> None:
    a, b = GreedyPolicy(), ZeroPolicy()
    evaluate(a, PointReachEnv, episodes=5, seed=7, num_envs=5, max_steps=3, progress=False)
    evaluate(b, PointReachEnv, episodes=5, seed=7, num_envs=5, max_steps=3, progress=False)
    (oa,), (ob,) = a.first_obs, b.first_obs
    assert torch.equal(oa.points, ob.points) and torch.equal(oa.lengths, ob.lengths)
    assert torch.equal(oa.proprio, ob.proprio)
    assert a.goals == b.goals
    # collate padded the smaller clouds: lengths follow the env's per-seed cloud size
    assert oa.lengths.tolist() == [16 - s % 3 for s in range(7, 12)]


def test_same_seed_same_results_and_rng_untouched() -> None:
    torch.manual_seed(123)
    state = torch.get_rng_state()
    runs = [evaluate(NoisyPolicy(), PointReachEnv, episodes=6, seed=s, num_envs=3, progress=False) for s in (5, 5, 6)]
    assert torch.equal(torch.get_rng_state(), state)
    recs = [[r.to_dict() for r in run.episodes] for run in runs]
    assert recs[0] == recs[1]
    rewards = [[r["total_reward"] for r in rec] for rec in recs]
    assert rewards[0] != rewards[2]


def test_env_exceptions_become_failed_episodes_and_env_is_rebuilt() -> None:
    factory = functools.partial(PointReachEnv, reset_error_seeds=(1,), step_error_seeds=(3,))
    PointReachEnv.builds = 0
    res = evaluate(GreedyPolicy(), factory, episodes=6, num_envs=2, progress=False)
    by_seed = {r.seed: r for r in res.episodes}
    assert not by_seed[1].success and "env.reset failed: RuntimeError: reset exploded for seed 1" in by_seed[1].error
    assert by_seed[1].length == 0 and by_seed[1].task == "reach"
    assert not by_seed[3].success and "ValueError: step exploded for seed 3" in by_seed[3].error
    assert by_seed[3].length == 1
    assert "test_evaluate.py" in by_seed[3].error  # location of the failure
    for s in (0, 2, 4, 5):
        assert by_seed[s].success and by_seed[s].error is None and by_seed[s].length == steps_to_reach(s)
    # 2 slots built lazily + one rebuild after each failure
    assert PointReachEnv.builds == 4
    assert res.summary["errors"] == 2 and res.summary["successes"] == 4


def test_in_process_time_limit() -> None:
    factory = functools.partial(PointReachEnv, slow_seeds=(2,), slow_s=0.05)
    res = evaluate(GreedyPolicy(), factory, episodes=4, num_envs=4, episode_timeout=0.2, progress=False)
    by_seed = {r.seed: r for r in res.episodes}
    assert "episode time limit of 0.2 s exceeded" in by_seed[2].error and not by_seed[2].success
    assert by_seed[2].length < steps_to_reach(2)
    assert all(by_seed[s].success for s in (0, 1, 3))


def test_env_spec_by_name_and_kwargs() -> None:
    spec = {"name": "test_evaluate:PointReachEnv", "task": "reach_far", "max_episode_steps": 5}
    name, kwargs, _ = resolve_env_spec(spec)
    assert name == "test_evaluate:PointReachEnv" and kwargs == {"task": "reach_far", "max_episode_steps": 5}
    res = evaluate(ZeroPolicy(), spec, episodes=2, progress=False)
    assert res.env == "test_evaluate:PointReachEnv" and res.env_kwargs == kwargs
    assert [r.task for r in res.episodes] == ["reach_far"] * 2 and [r.length for r in res.episodes] == [5, 5]
    with pytest.raises(EnvBuildError, match="unknown env 'no_such_env'"):
        evaluate(ZeroPolicy(), "no_such_env", episodes=1, progress=False)
    with pytest.raises(ValueError, match="'name'"):
        resolve_env_spec({"clearance": 0.1})


def test_episode_ids_subset() -> None:
    res = evaluate(GreedyPolicy(), PointReachEnv, seed=10, episode_ids=range(1, 9, 3), progress=False)
    assert [(r.episode, r.seed) for r in res.episodes] == [(1, 11), (4, 14), (7, 17)]
    assert [r.length for r in res.episodes] == [steps_to_reach(s) for s in (11, 14, 17)]


def test_bad_policy_output_is_a_clear_error() -> None:
    class Bad(GreedyPolicy):
        def select_action(self, obs, goal):
            return torch.zeros(obs.batch_size, 3)

    with pytest.raises(ValueError, match=r"shape \(2, 3\), expected \(2, 2\)"):
        evaluate(Bad(), PointReachEnv, episodes=2, progress=False)


def test_recorded_frames() -> None:
    res = evaluate(GreedyPolicy(), PointReachEnv, episodes=3, record_episode=1, record_points=10, progress=False)
    assert len(res.frames) == res.episodes[1].length + 1
    assert res.frames[0].shape == (10, 3)


@pytest.mark.slow
def test_workers_match_in_process() -> None:
    local = evaluate(NoisyPolicy(), PointReachEnv, episodes=6, seed=3, num_envs=4, progress=False)
    procs = evaluate(NoisyPolicy(), PointReachEnv, episodes=6, seed=3, num_envs=4, num_workers=2, progress=False)
    assert procs.extra["num_workers"] == 2
    assert [r.to_dict() for r in local.episodes] == [r.to_dict() for r in procs.episodes]


@pytest.mark.slow
def test_crashing_and_hanging_workers_are_replaced() -> None:
    spec = {
        "name": "test_evaluate:PointReachEnv",
        "kill_seeds": [2],
        "hang_seeds": [4],
        "step_error_seeds": [1],
    }
    t0 = time.monotonic()
    res = evaluate(GreedyPolicy(), spec, episodes=6, num_envs=2, num_workers=2, episode_timeout=4.0, progress=False)
    assert time.monotonic() - t0 < 120
    by_seed = {r.seed: r for r in res.episodes}
    assert "worker process died (exit code -9" in by_seed[2].error
    assert "episode time limit of 4 s exceeded" in by_seed[4].error
    assert "ValueError: step exploded for seed 1" in by_seed[1].error
    for s in (0, 3, 5):
        assert by_seed[s].success and by_seed[s].error is None and by_seed[s].length == steps_to_reach(s)
    assert res.summary["errors"] == 3


# ------------------------------------------------------------------------------------------- results


def _records() -> list[EpisodeRecord]:
    return [
        EpisodeRecord(0, 0, True, 10, "a", "g0"),
        EpisodeRecord(1, 1, False, 20, "a", "g1", error="boom"),
        EpisodeRecord(2, 2, True, 30, "b", "g2", total_reward=1.5),
        EpisodeRecord(3, 3, True, 40, "a", "g3"),
    ]


def test_summary_against_hand_count() -> None:
    s = summarize(_records())
    assert s["episodes"] == 4 and s["successes"] == 3 and s["success_rate"] == 0.75 and s["errors"] == 1
    assert s["tasks"]["a"] == {
        "episodes": 3,
        "successes": 2,
        "success_rate": 2 / 3,
        "mean_length": 70 / 3,
        "errors": 1,
        "median_metrics": {},
    }
    assert s["tasks"]["b"]["success_rate"] == 1.0
    assert s["success_mean"] == pytest.approx((2 / 3 + 1.0) / 2)
    table = format_summary_table([EvalResult("e", {}, 0, _records())])
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["task", "episodes", "success"]
    assert lines[1].split() == ["a", "3", "2", "0.667", "23.3", "1"]
    assert lines[-1].split() == ["mean", "(tasks)", "4", "3", "0.833", "26.7", "1"]


def test_multi_task_table_against_hand_computed_example() -> None:
    """Four ManiSkill-like tasks, success once and at the end, a distance median, one task without it."""
    d = "object_goal_distance_mm"

    def ep(i: int, task: str, once: bool, end: bool, mm: float | None, error: str | None = None) -> EpisodeRecord:
        return EpisodeRecord(i, i, once, 100, task, task, error=error, metrics={} if mm is None else {d: mm},
                             success_at_end=end)  # fmt: skip

    records = [
        ep(0, "PushCube-v1", True, True, 40.0), ep(1, "PushCube-v1", True, False, 130.0),
        ep(2, "PushCube-v1", False, False, 300.0), ep(3, "PushCube-v1", True, True, 60.0),
        ep(4, "RollBall-v1", False, False, 1400.0), ep(5, "RollBall-v1", True, True, 20.0),
        ep(6, "PokeCube-v1", False, False, 90.0, error="env.step failed: boom"), ep(7, "PokeCube-v1", True, True, 10.0),
        ep(8, "PullCube-v1", False, False, None), ep(9, "PullCube-v1", False, False, None),
    ]  # fmt: skip
    s = summarize(records)
    # PushCube: once 3/4, at end 2/4, median(40, 130, 300, 60) = 95; RollBall: 1/2, 1/2, median 710;
    # PokeCube: 1/2, 1/2, the errored episode left out of the median: 10; PullCube: 0/2, no distance
    assert s["tasks"]["PushCube-v1"]["successes_at_end"] == 2
    assert s["tasks"]["PushCube-v1"]["median_metrics"] == {d: 95.0}
    assert s["tasks"]["PokeCube-v1"]["median_metrics"] == {d: 10.0}
    assert s["tasks"]["PullCube-v1"]["median_metrics"] == {}
    assert s["success_mean"] == pytest.approx((0.75 + 0.5 + 0.5 + 0.0) / 4)
    assert s["success_at_end_mean"] == pytest.approx((0.5 + 0.5 + 0.5 + 0.0) / 4)
    assert s["success_rate"] == 0.5 and s["success_at_end_rate"] == 0.4
    rows = [line.split() for line in format_summary_table([EvalResult("maniskill", {}, 0, records)]).splitlines()]
    assert rows[0] == ["task", "episodes", "success", "rate", "at", "end", "rate", "at", "end", "mean", "len",
                       "errors", "median", d]  # fmt: skip
    assert rows[1:] == [
        ["PokeCube-v1", "2", "1", "0.500", "1", "0.500", "100.0", "1", "10.0"],
        ["PullCube-v1", "2", "0", "0.000", "0", "0.000", "100.0", "0", "-"],
        ["PushCube-v1", "4", "3", "0.750", "2", "0.500", "100.0", "0", "95.0"],
        ["RollBall-v1", "2", "1", "0.500", "1", "0.500", "100.0", "0", "710.0"],
        ["mean", "(tasks)", "10", "5", "0.438", "4", "0.375", "100.0", "1"],
    ]
    old = [EpisodeRecord(r.episode, r.seed, r.success, r.length, r.task, r.goal) for r in records]
    assert "at end" not in format_summary_table([EvalResult("maniskill", {}, 0, old)])  # files before the field


def test_json_roundtrip_atomic(tmp_path) -> None:
    res = EvalResult("precision", {"clearance": np.float32(0.5)}, 4, _records(), checkpoint="c.ckpt", method="M+FF")
    path = tmp_path / "sub" / "r.json"
    write_results(res, path)
    data = json.loads(path.read_text())
    assert data["schema"] == SCHEMA and data["env_kwargs"] == {"clearance": 0.5}
    assert data["episodes"][1] == {
        "episode": 1,
        "seed": 1,
        "success": False,
        "length": 20,
        "task": "a",
        "goal": "g1",
        "error": "boom",
        "total_reward": 0.0,
        "metrics": {},
        "success_at_end": None,
    }
    assert data["summary"]["successes"] == 3
    back = read_results(path)
    assert back.to_dict() == data
    # overwrite in place: no temporary files left behind
    write_results(EvalResult("precision", {}, 4, _records()[:1]), path)
    assert read_results(path).summary["episodes"] == 1
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]


def test_read_results_errors_name_file_and_key(tmp_path) -> None:
    path = tmp_path / "bad.json"
    with pytest.raises(FileNotFoundError, match="bad.json"):
        read_results(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        read_results(path)
    good = EvalResult("e", {}, 0, _records()).to_dict()
    path.write_text(json.dumps({**good, "schema": "other/9"}))
    with pytest.raises(ValueError, match="key 'schema'"):
        read_results(path)
    broken = {**good, "episodes": [dict(good["episodes"][0]), {"seed": 1}]}
    path.write_text(json.dumps(broken))
    with pytest.raises(ValueError, match=r"bad.json: episodes\[1\]: missing key"):
        read_results(path)


class VectorPointReach:
    """``num_envs`` point-reaching envs behind the vectorised protocol of ``ManiSkillEnv(num_envs=B)``.

    ``reset`` takes one seed per sub-env, ``step`` ``[B, 2]`` actions; rewards, flags and successes come back as
    arrays and the observation as one batch. Sub-envs keep stepping after their episode ended, as ManiSkill's
    GPU simulation does. ``fail_seed``: ``step`` raises at step 2 of a batch holding that seed.
    """

    builds = 0

    def __init__(self, num_envs: int = 3, fail_seed: int | None = None) -> None:
        VectorPointReach.builds += 1
        self.envs = [PointReachEnv() for _ in range(num_envs)]
        self.num_envs = num_envs
        self.name = "point_reach"
        self.task = "reach"
        self.action_dim = 2
        self.max_episode_steps = 40
        self.goal: list[str] = [""] * num_envs
        self.fail_seed = fail_seed
        self.seeds: list[int] = []

    def reset(self, seed: Sequence[int]) -> Observation:
        assert len(seed) == self.num_envs
        self.seeds = list(seed)
        obs = [env.reset(seed=s) for env, s in zip(self.envs, seed, strict=True)]
        self.goal = [env.goal for env in self.envs]
        return Observation.collate(obs)

    def step(self, actions: np.ndarray):
        assert actions.shape == (self.num_envs, 2)
        if self.fail_seed in self.seeds and self.envs[0].t == 1:
            raise RuntimeError("the vectorised simulator crashed")
        out = [env.step(a) for env, a in zip(self.envs, actions, strict=True)]
        obs = Observation.collate([o[0] for o in out])
        reward = np.array([o[1] for o in out])
        terminated = np.array([o[2] for o in out])
        return obs, reward, terminated, np.zeros(self.num_envs, bool), {"success": terminated.copy()}

    def close(self) -> None:
        pass


def test_vectorised_env_matches_separate_envs() -> None:
    """A vectorised env's sub-envs are the slots: same episodes, seeds, batches and results as separate envs."""
    separate_policy, vector_policy = GreedyPolicy(), GreedyPolicy()
    separate = evaluate(separate_policy, lambda: PointReachEnv(), episodes=7, seed=5, num_envs=3, progress=False)
    vector = evaluate(vector_policy, lambda: VectorPointReach(3), episodes=7, seed=5, progress=False)
    assert vector.extra["num_envs"] == 3
    assert [r.to_dict() for r in vector.episodes] == [r.to_dict() for r in separate.episodes]
    assert vector.success_rate == separate.success_rate > 0
    assert vector_policy.calls == separate_policy.calls  # one batched call per step, short last wave included
    assert (
        vector_policy.goals
        == separate_policy.goals
        == [[f"reach target {5 + i}" for i in w] for w in ([0, 1, 2], [3, 4, 5], [6])]
    )


def test_vectorised_env_failure_fails_its_wave_and_is_rebuilt() -> None:
    VectorPointReach.builds = 0
    res = evaluate(GreedyPolicy(), lambda: VectorPointReach(2, fail_seed=2), episodes=6, seed=0, progress=False)
    errors = [r.error for r in res.episodes]
    assert errors[2] and errors[3] and "the vectorised simulator crashed" in errors[2]
    assert errors[:2] == [None, None] and errors[4:] == [None, None]
    assert [r.success for r in res.episodes[4:]] == [True, True]
    assert VectorPointReach.builds == 2  # rebuilt once, for the wave after the crash


def test_vectorised_env_rejects_another_num_envs() -> None:
    with pytest.raises(ValueError, match="vectorised with num_envs=3"):
        evaluate(GreedyPolicy(), lambda: VectorPointReach(3), episodes=4, num_envs=2, progress=False)
