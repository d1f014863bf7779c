"""Parallel evaluation of a policy in simulated environments.

[`evaluate`][fourierpc.sim.evaluate.evaluate] runs ``episodes`` episodes of one environment specification
with a fixed seed per episode (episode ``i`` resets with seed ``seed + i``), so two policies evaluated with
the same ``seed`` face the same initial states.

How it runs:

* ``num_envs`` environments ("slots") run side by side. At every step all running slots step and the
  policy is called **once** with the collated batch of their observations
  ([`Observation.collate`][fourierpc.Observation.collate]) and their goal texts.
* ``num_workers=0`` keeps the environments in this process; ``num_workers > 0`` puts them in worker
  processes (``spawn`` start method, one torch thread each) that step in parallel while the policy stays in
  the main process.
* A vectorised environment (one whose ``num_envs`` attribute is above 1, such as
  ``ManiSkillEnv(num_envs=64)`` on ManiSkill3's GPU simulation) is one env whose sub-envs are the slots:
  ``reset(seed=[s_0, ..., s_{B-1}])`` starts one episode per sub-env with its own seed, ``step`` takes
  ``[B, A]`` actions and returns per-env rewards, flags and ``info["success"]``. It runs in-process
  (``num_workers=0``) and sets the wave size to its ``num_envs``.
* Episodes run in **waves** of ``num_envs``: all slots of a wave reset together and the policy's action
  queue is cleared once with ``policy.reset()``. A slot whose episode ended early keeps feeding its last
  observation (its actions are discarded) until the wave ends, so the policy always sees the same batch
  size within a chunk and a per-slot reset of the action queue is never needed.
* Simulator failures never stop the run: an exception in ``reset``/``step``, a worker process that dies,
  or an episode whose simulator time (its own ``reset``/``step`` calls, not the policy's time nor waiting
  for other slots) exceeds ``episode_timeout`` seconds is recorded as a failed episode with its error; the
  environment (or the worker) is rebuilt for the next episode. In worker mode a hanging simulator is
  killed when its time is up; in-process the limit is checked after each call.
* The policy's randomness is seeded from ``seed`` inside a forked RNG state (and, when ``policy.reset``
  takes a ``seed``, every wave calls ``policy.reset(seed=<seed of its first episode>)``), so the same seed
  gives the same results on CPU (in-process or with workers alike) and the caller's RNG state is left
  untouched.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fourierpc.sim.evaluate.envs import EnvSpec, _obs_from_numpy, resolve_env_spec
from fourierpc.sim.evaluate.pools import _TIME_LIMIT, _BatchedPool, _LocalPool, _ProcessPool, _Slot
from fourierpc.sim.results import EpisodeRecord, EvalResult
from fourierpc.types import Observation

__all__ = ["evaluate"]


def _accepts_seed(fn: Callable[..., Any]) -> bool:
    try:
        return "seed" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def _policy_device(policy: Any) -> torch.device | None:
    params = getattr(policy, "parameters", None)
    if callable(params):
        try:
            return next(iter(params())).device
        except (StopIteration, TypeError):
            return None
    return None


def _cuda_devices() -> list[int]:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        return list(range(torch.cuda.device_count()))
    return []


def _frame_points(obs: Observation, max_points: int) -> np.ndarray:
    n = int(obs.lengths[0]) if obs.lengths is not None else obs.points.shape[1]
    pts = obs.points[0, :n].detach().cpu().float().numpy()
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    return pts


def evaluate(
    policy: Any,
    env: EnvSpec,
    episodes: int = 10,
    seed: int = 0,
    num_workers: int = 0,
    num_envs: int | None = None,
    max_steps: int | None = None,
    episode_timeout: float | None = 1200.0,
    progress: bool = True,
    episode_ids: Sequence[int] | None = None,
    stop_on_success: bool = True,
    record_episode: int | None = None,
    record_points: int = 1024,
    device: torch.device | str | None = None,
    start_method: str = "spawn",
    obs_transform: Callable[[Observation], Observation] | None = None,
) -> EvalResult:
    """Evaluate a policy on one environment specification.

    Args:
        policy: An object with ``reset()`` and ``select_action(obs: Observation, goal: Sequence[str]) ->
            Tensor[B, A]`` (a [`Policy`][fourierpc.policy.Policy] or anything alike).
        env: ``"name"``, ``{"name": ..., **kwargs}`` (built with [`make_env`][fourierpc.sim.make_env]) or
            a zero-argument factory (it must be picklable when ``num_workers > 0``).
        episodes: Number of episodes (ignored when ``episode_ids`` is given).
        seed: Base seed: episode ``i`` resets with seed ``seed + i``; also seeds the policy's sampling.
        num_workers: ``0`` runs the environments in this process; ``W > 0`` in ``W`` worker processes.
        num_envs: Environments stepped side by side (the policy's batch size); default
            ``min(episodes, max(num_workers, 10))``.
        max_steps: Step limit per episode; default the env's ``max_episode_steps``.
        episode_timeout: Limit on the seconds an episode's simulator spends in ``reset``/``step`` (``None``:
            none); an episode over it fails (a hung worker is killed and replaced).
        progress: Show a tqdm progress bar (plain lines every 30 s when stderr is no terminal).
        episode_ids: Run exactly these episode indices (e.g. ``range(rank, n, world)`` under DDP).
        stop_on_success: End an episode at its first success. ``False``: run it to its step limit, also past
            a termination at a success (ManiSkill terminates an episode when it is solved), so that
            ``EpisodeRecord.success_at_end`` says whether it was still solved at the end.
        record_episode: Keep the point clouds of this episode index in ``result.frames`` (for visuals).
        record_points: Points kept per recorded frame.
        device: Device the observations are moved to; default the policy's parameter device.
        start_method: ``"spawn"`` or ``"forkserver"`` for worker processes.
        obs_transform: Applied to every collated observation batch before the policy sees it (e.g.
            ``GaussianJitter(0.05, train_only=False)`` for the paper's rollout-time noise ablation); its
            randomness follows ``seed``.

    Returns:
        The per-episode records (sorted by episode) with name, kwargs and seed of the env.

    Raises:
        EnvBuildError: If the environment cannot be built at all (unknown name, bad kwargs).
        ValueError: If arguments are invalid or the policy returns actions of the wrong shape.
    """
    ids = list(range(episodes)) if episode_ids is None else [int(i) for i in episode_ids]
    if episode_ids is None and episodes < 0:
        raise ValueError(f"evaluate: episodes must be >= 0, got {episodes}")
    if num_workers < 0:
        raise ValueError(f"evaluate: num_workers must be >= 0, got {num_workers}")
    if num_envs is not None and num_envs < 1:
        raise ValueError(f"evaluate: num_envs must be >= 1, got {num_envs}")
    if episode_timeout is not None and episode_timeout <= 0:
        raise ValueError(f"evaluate: episode_timeout must be positive or None, got {episode_timeout}")
    name, kwargs, factory = resolve_env_spec(env)
    if not ids:
        return EvalResult(env=name or getattr(factory, "__name__", "env"), env_kwargs=kwargs, seed=seed, episodes=[])
    slots_n = min(len(ids), num_envs if num_envs is not None else max(num_workers, 10))
    workers_n = min(num_workers, slots_n)
    pool: _LocalPool | _ProcessPool | _BatchedPool
    t_start = time.monotonic()
    if workers_n == 0:
        pool = _LocalPool(factory, slots_n)
        if pool.info["num_envs"] > 1:  # a vectorised env: its sub-envs are the slots
            env_batch = pool.info["num_envs"]
            if num_envs is not None and num_envs != env_batch:
                pool.close()
                raise ValueError(
                    f"evaluate: env {pool.info['name']!r} is vectorised with num_envs={env_batch}; pass "
                    f"num_envs={env_batch} or leave it unset (got {num_envs})"
                )
            first = pool.envs[0]
            pool.envs[0] = None
            pool.close()
            pool = _BatchedPool(factory, first)
            slots_n = env_batch
    else:
        pool = _ProcessPool(factory, slots_n, workers_n, start_method=start_method)
        if pool.info["num_envs"] > 1:
            pool.close()
            raise ValueError(
                f"evaluate: env {pool.info['name']!r} is vectorised (num_envs={pool.info['num_envs']}) and steps "
                "its sub-envs itself; run it in-process with num_workers=0"
            )
    startup = time.monotonic() - t_start
    info = pool.info
    limit = max_steps if max_steps is not None else info.get("max_episode_steps")
    if limit is None or int(limit) < 1:
        pool.close()
        raise ValueError(f"evaluate: env {info['name']!r} has no max_episode_steps; pass max_steps")
    limit = int(limit)
    policy_dim = getattr(policy, "action_dim", None)
    if isinstance(policy_dim, int) and policy_dim != int(info["action_dim"]):
        pool.close()
        raise ValueError(
            f"evaluate: the policy has action_dim {policy_dim} but env {info['name']!r} has action_dim "
            f"{info['action_dim']} (a checkpoint trained for another environment?)"
        )
    if device is None:
        device = _policy_device(policy)
    from fourierpc._bars import progress_bar

    bar = progress_bar(total=len(ids), desc=f"rollout {name or info['name']}", unit="ep", disable=not progress)
    records: list[EpisodeRecord] = []
    frames: list[np.ndarray] = []
    wave_steps: list[int] = []
    wave_seconds: list[float] = []
    counts = {"done": 0, "success": 0}
    try:
        with torch.random.fork_rng(devices=_cuda_devices()):
            torch.manual_seed(seed)
            for start in range(0, len(ids), slots_n):
                wave = [_Slot(episode=i, seed=seed + i) for i in ids[start : start + slots_n]]
                t_wave = time.monotonic()
                wave_steps.append(
                    _run_wave(
                        policy, pool, wave, limit, episode_timeout, stop_on_success, device, info, bar, counts,
                        record_episode, record_points, frames, obs_transform,
                    )
                )  # fmt: skip
                wave_seconds.append(round(time.monotonic() - t_wave, 4))
                records += [s.record(at_end=not stop_on_success) for s in wave]
    finally:
        bar.close()
        pool.close()
    result = EvalResult(
        env=name or info["name"],
        env_kwargs=kwargs,
        seed=seed,
        episodes=sorted(records, key=lambda r: r.episode),
        frames=frames,
    )
    result.extra = {
        "num_envs": slots_n,
        "num_workers": workers_n,
        "env_steps": sum(wave_steps),
        "startup_s": round(startup, 3),
        "wave_steps": wave_steps,
        "wave_seconds": wave_seconds,
        "wall_time_s": round(time.monotonic() - t_start, 3),
    }
    return result


def _run_wave(
    policy: Any,
    pool: _LocalPool | _ProcessPool | _BatchedPool,
    wave: list[_Slot],
    limit: int,
    episode_timeout: float | None,
    stop_on_success: bool,
    device: torch.device | str | None,
    info: Mapping[str, Any],
    bar: Any,
    counts: dict[str, int],
    record_episode: int | None,
    record_points: int,
    frames: list[np.ndarray],
    obs_transform: Callable[[Observation], Observation] | None = None,
) -> int:
    """Run one wave of episodes to completion; returns the number of env steps taken."""
    if _accepts_seed(policy.reset):
        policy.reset(seed=wave[0].seed)  # a private noise generator: results do not depend on earlier calls
    else:
        policy.reset()
    steps = 0

    def budgets() -> dict[int, float | None]:
        if episode_timeout is None:
            return dict.fromkeys(range(len(wave)))
        return {s: max(0.0, episode_timeout - slot.env_time) for s, slot in enumerate(wave)}

    def finish(slot: _Slot, error: str | None = None) -> None:
        slot.done = True
        slot.error = error
        counts["done"] += 1
        counts["success"] += int(slot.success and error is None)
        bar.update(1)
        bar.set_postfix(success=f"{counts['success']}/{counts['done']}", refresh=False)

    def absorb(s: int, ok: bool, payload: Any, seconds: float, op: str) -> None:
        slot = wave[s]
        slot.env_time += seconds
        if ok and episode_timeout is not None and slot.env_time > episode_timeout:
            ok, payload = False, _TIME_LIMIT
        if not ok:
            slot.task = slot.task or str(info.get("task") or info.get("name", ""))
            message = str(payload)
            if message.startswith(_TIME_LIMIT):
                message = message.replace("exceeded", f"of {episode_timeout:g} s exceeded", 1)
            else:
                message = f"env.{op} failed: {message}"
            finish(slot, message)
            return
        ended = False
        if op == "reset":
            obs, slot.task, slot.goal = payload
        else:
            obs, reward, terminated, truncated, success, metrics = payload
            if metrics:
                slot.metrics = metrics
            slot.length += 1
            slot.total_reward += reward
            slot.success = slot.success or success
            slot.success_now = bool(success)
            # without stop_on_success a termination at a success goes on (ManiSkill terminates solved
            # episodes; its success_at_end is whether they are still solved at the step limit)
            stop = terminated and (stop_on_success or not success)
            ended = stop or truncated or slot.length >= limit or (stop_on_success and slot.success)
        slot.obs = _obs_from_numpy(obs) if isinstance(obs, dict) else obs
        if record_episode == slot.episode:
            frames.append(_frame_points(slot.obs, record_points))
        if ended:
            finish(slot)

    for s, (ok, payload, seconds) in pool.run({s: ("reset", sl.seed) for s, sl in enumerate(wave)}, budgets()).items():
        absorb(s, ok, payload, seconds, "reset")
    while any(not slot.done for slot in wave):
        placeholder = next(slot.obs for slot in wave if slot.obs is not None)
        batch = Observation.collate([slot.obs if slot.obs is not None else placeholder for slot in wave])
        if device is not None:
            batch = batch.to(device)
        if obs_transform is not None:
            batch = obs_transform(batch)
        goals = [slot.goal for slot in wave]
        with torch.inference_mode():
            actions = policy.select_action(batch, goals)
        if isinstance(actions, Tensor):
            actions_np = actions.detach().to("cpu", torch.float32).numpy()
        elif isinstance(actions, np.ndarray):
            actions_np = actions.astype(np.float32)
        else:
            raise TypeError(f"policy.select_action returned {type(actions).__name__}, expected a Tensor [B, A]")
        expected = (len(wave), int(info["action_dim"]))
        if actions_np.shape != expected:
            raise ValueError(
                f"policy.select_action returned actions of shape {tuple(actions_np.shape)}, expected {expected} "
                f"(batch of {len(wave)} envs, action_dim {info['action_dim']} of env {info['name']!r})"
            )
        cmds = {s: ("step", actions_np[s].copy()) for s, slot in enumerate(wave) if not slot.done}
        steps += len(cmds)
        for s, (ok, payload, seconds) in pool.run(cmds, budgets()).items():
            absorb(s, ok, payload, seconds, "step")
    return steps
