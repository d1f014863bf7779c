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
import math
import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fourierpc.sim.results import EpisodeRecord, EvalResult
from fourierpc.types import Observation

__all__ = ["EnvBuildError", "EnvSpec", "evaluate", "resolve_env_spec"]

EnvSpec = str | Mapping[str, Any] | Callable[[], Any]
"""An environment specification: a name (``"precision"``), a name plus keyword arguments
(``{"name": "precision", "clearance": 0.003}``) or a zero-argument factory returning an env."""

_OBS_FIELDS = ("points", "lengths", "rgb", "point_maps", "proprio", "target")


class EnvBuildError(RuntimeError):
    """No environment could be built at the start of an evaluation (a configuration error)."""


class _RebuildError(Exception):
    """An env that was closed after a failure could not be built again."""


class _EnvFactory:
    """Picklable ``make_env(name, **kwargs)`` factory (worker processes receive it)."""

    def __init__(self, name: str, kwargs: Mapping[str, Any]) -> None:
        self.name = name
        self.kwargs = dict(kwargs)

    def __call__(self) -> Any:
        from fourierpc.sim.base import make_env

        return make_env(self.name, **self.kwargs)

    def __repr__(self) -> str:
        return f"make_env({self.name!r}, **{self.kwargs!r})"


def resolve_env_spec(spec: EnvSpec) -> tuple[str | None, dict[str, Any], Callable[[], Any]]:
    """Turn an environment specification into ``(name, kwargs, factory)``.

    Args:
        spec: ``"name"``, ``{"name": ..., **kwargs}`` or a zero-argument factory.

    Returns:
        The name (``None`` for a factory; the built env's ``name`` is used then), the keyword arguments and a
        picklable zero-argument factory (for a factory spec, the spec itself).

    Raises:
        ValueError: If a dict spec has no string ``"name"``.
        TypeError: If the spec is none of the accepted kinds.
    """
    if isinstance(spec, str):
        return spec, {}, _EnvFactory(spec, {})
    if isinstance(spec, Mapping):
        name = spec.get("name")
        if not isinstance(name, str) or not name:
            raise ValueError(f"env spec {dict(spec)!r}: needs a string 'name' key (e.g. {{'name': 'precision'}})")
        kwargs = {k: v for k, v in spec.items() if k != "name"}
        return name, kwargs, _EnvFactory(name, kwargs)
    if callable(spec):
        return None, {}, spec
    raise TypeError(f"env spec must be a name, a dict with 'name' or a factory, got {type(spec).__name__}")


def _format_error(err: BaseException) -> str:
    """One-line error message with the innermost source location."""
    msg = f"{type(err).__name__}: {err}"
    tb = traceback.extract_tb(err.__traceback__)
    if tb:
        frame = tb[-1]
        msg += f" (at {os.path.basename(frame.filename)}:{frame.lineno} in {frame.name})"
    return msg


def _detail(err: BaseException) -> str:
    text = str(err)
    return f", {type(err).__name__}: {text}" if text else ""


def _obs_to_numpy(obs: Observation) -> dict[str, np.ndarray]:
    return {k: getattr(obs, k).detach().cpu().numpy() for k in _OBS_FIELDS if getattr(obs, k) is not None}


def _obs_from_numpy(data: Mapping[str, np.ndarray]) -> Observation:
    return Observation(**{k: torch.from_numpy(np.asarray(v)) for k, v in data.items()})


def _env_info(env: Any) -> dict[str, Any]:
    return {
        "name": str(getattr(env, "name", type(env).__name__)),
        "task": str(getattr(env, "task", getattr(env, "name", type(env).__name__))),
        "action_dim": int(env.action_dim),
        "max_episode_steps": getattr(env, "max_episode_steps", None),
        "num_envs": int(getattr(env, "num_envs", 1) or 1),
    }


def _check_obs(obs: Any, where: str) -> Observation:
    if not isinstance(obs, Observation):
        raise TypeError(f"{where} returned {type(obs).__name__}, expected a fourierpc.Observation")
    if obs.batch_size != 1:
        raise ValueError(f"{where} returned an observation of batch size {obs.batch_size}, expected 1")
    return obs


def _do_reset(env: Any, seed: int) -> tuple[Observation, str, str]:
    obs = _check_obs(env.reset(seed=seed), "env.reset")
    task = str(getattr(env, "task", getattr(env, "name", "")))
    return obs, task, str(getattr(env, "goal", ""))


def _step_output(out: Any) -> tuple[Any, Any, Any, Any, Mapping[str, Any]]:
    """Check the shape of an ``env.step`` result: a 5-tuple whose info has ``success``."""
    if not isinstance(out, tuple) or len(out) != 5:
        raise TypeError("env.step must return (observation, reward, terminated, truncated, info)")
    obs, reward, terminated, truncated, info = out
    if not isinstance(info, Mapping) or "success" not in info:
        raise KeyError("env.step info has no 'success' key")
    return obs, reward, terminated, truncated, info


def _metrics(info: Mapping[str, Any], n: int | None = None) -> list[dict[str, float]]:
    """The continuous per-episode metrics of an ``env.step`` info (``info["metrics"]``), one dict per env.

    ``info["metrics"]`` is optional: a mapping of names to numbers (one env) or to ``n`` values (a
    vectorised env). Values that are not finite numbers are dropped.
    """
    raw = info.get("metrics")
    count = 1 if n is None else n
    out: list[dict[str, float]] = [{} for _ in range(count)]
    if not isinstance(raw, Mapping):
        return out
    for key, value in raw.items():
        try:
            vals = _flags(value, count, np.float64)
        except (TypeError, ValueError):
            continue
        for i, v in enumerate(vals):
            if math.isfinite(float(v)):
                out[i][str(key)] = float(v)
    return out


def _do_step(env: Any, action: np.ndarray) -> tuple[Observation, float, bool, bool, bool, dict[str, float]]:
    obs, reward, terminated, truncated, info = _step_output(env.step(action))
    obs = _check_obs(obs, "env.step")
    return obs, float(reward), bool(terminated), bool(truncated), bool(info["success"]), _metrics(info)[0]


def _close_quietly(env: Any) -> None:
    try:
        env.close()
    except Exception:  # noqa: BLE001 - a broken env must not stop the evaluation
        pass


# ----------------------------------------------------------------------------------------------- pools
# A pool runs commands ``{slot: (op, arg)}`` with ``op`` "reset" (arg: seed) or "step" (arg: action) and
# returns ``{slot: (ok, payload, seconds)}``: payload is the op's result or the error message, seconds the
# time the simulator spent on the command. ``budgets`` gives each slot's remaining simulator time (``None``:
# unlimited); worker processes that do not answer within their slots' budgets are killed.

_Result = tuple[bool, Any, float]
_TIME_LIMIT = "episode time limit exceeded"


class _LocalPool:
    """Environments in this process."""

    def __init__(self, factory: Callable[[], Any], num_slots: int) -> None:
        self.factory = factory
        self.envs: list[Any] = [None] * num_slots
        try:
            self.envs[0] = factory()
        except Exception as err:
            raise EnvBuildError(f"could not build env {factory!r}: {_format_error(err)}") from err
        self.info = _env_info(self.envs[0])

    def run(self, cmds: Mapping[int, tuple[str, Any]], budgets: Mapping[int, float | None]) -> dict[int, _Result]:
        out: dict[int, _Result] = {}
        for slot, (op, arg) in cmds.items():
            t0 = time.perf_counter()
            try:
                if self.envs[slot] is None:
                    try:
                        self.envs[slot] = self.factory()
                    except Exception as err:
                        raise _RebuildError(f"could not rebuild env: {_format_error(err)}") from err
                env = self.envs[slot]
                result = _do_reset(env, arg) if op == "reset" else _do_step(env, arg)
                out[slot] = (True, result, time.perf_counter() - t0)
            except Exception as err:  # noqa: BLE001 - recorded as a failed episode
                message = str(err) if isinstance(err, _RebuildError) else _format_error(err)
                out[slot] = (False, message, time.perf_counter() - t0)
                if self.envs[slot] is not None:
                    _close_quietly(self.envs[slot])
                    self.envs[slot] = None
        return out

    def close(self) -> None:
        for env in self.envs:
            if env is not None:
                _close_quietly(env)
        self.envs = [None] * len(self.envs)


def _flags(value: Any, n: int, dtype: type) -> np.ndarray:
    """A per-env array of ``n`` values from a scalar, array or tensor."""
    if isinstance(value, Tensor):
        value = value.detach().cpu().numpy()
    arr = np.asarray(value).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, n)
    if arr.size != n:
        raise ValueError(f"expected {n} values (one per sub-env), got {arr.size}")
    return arr.astype(dtype)


class _BatchedPool:
    """One vectorised environment (``env.num_envs > 1``, e.g. ManiSkill3's GPU simulation).

    Slot ``i`` is sub-env ``i``.
    ``reset`` takes one seed per sub-env (slots without an episode in a short last wave get filler seeds and
    their results are dropped), ``step`` takes ``[num_envs, A]`` actions (zeros for finished slots) and
    returns per-env arrays. A failure fails every slot of the command and the env is rebuilt for the next
    wave.
    """

    def __init__(self, factory: Callable[[], Any], env: Any) -> None:
        self.factory = factory
        self.env: Any = env
        self.info = _env_info(env)
        self.num_slots = self.info["num_envs"]
        self._filler_seed = 0

    def _split(self, obs: Any, where: str) -> list[Observation]:
        if not isinstance(obs, Observation):
            raise TypeError(f"{where} returned {type(obs).__name__}, expected a fourierpc.Observation")
        if obs.batch_size != self.num_slots:
            raise ValueError(f"{where} returned batch size {obs.batch_size}, expected num_envs={self.num_slots}")
        obs = obs.to("cpu")
        return [obs[i] for i in range(self.num_slots)]

    def run(self, cmds: Mapping[int, tuple[str, Any]], budgets: Mapping[int, float | None]) -> dict[int, _Result]:
        if not cmds:
            return {}
        ops = {op for op, _ in cmds.values()}
        if len(ops) != 1:
            raise RuntimeError(f"a vectorised env runs one kind of command at a time, got {sorted(ops)}")
        op = ops.pop()
        n = self.num_slots
        t0 = time.perf_counter()
        try:
            if self.env is None:
                try:
                    self.env = self.factory()
                except Exception as err:
                    raise _RebuildError(f"could not rebuild env: {_format_error(err)}") from err
            env = self.env
            if op == "reset":
                seeds = []
                for s in range(n):
                    if s in cmds:
                        seeds.append(int(cmds[s][1]))
                    else:  # no episode for this sub-env in this wave: any seed, result dropped
                        self._filler_seed += 1
                        seeds.append(2**31 - self._filler_seed)
                parts = self._split(env.reset(seed=seeds), "env.reset")
                task = str(getattr(env, "task", getattr(env, "name", "")))
                goal = getattr(env, "goal", "")
                goals = list(goal) if isinstance(goal, list | tuple) else [str(goal)] * n
                results: dict[int, Any] = {s: (parts[s], task, str(goals[s])) for s in cmds}
            else:
                actions = np.zeros((n, int(self.info["action_dim"])), dtype=np.float32)
                for s, (_, action) in cmds.items():
                    actions[s] = action
                obs, reward, terminated, truncated, info = _step_output(env.step(actions))
                parts = self._split(obs, "env.step")
                rew = _flags(reward, n, np.float64)
                term, trunc = _flags(terminated, n, bool), _flags(truncated, n, bool)
                success = _flags(info["success"], n, bool)
                metrics = _metrics(info, n)
                results = {
                    s: (parts[s], float(rew[s]), bool(term[s]), bool(trunc[s]), bool(success[s]), metrics[s])
                    for s in cmds
                }
        except Exception as err:  # noqa: BLE001 - recorded as failed episodes
            message = str(err) if isinstance(err, _RebuildError) else _format_error(err)
            seconds = time.perf_counter() - t0
            if self.env is not None:
                _close_quietly(self.env)
                self.env = None
            return {s: (False, message, seconds) for s in cmds}
        seconds = time.perf_counter() - t0
        return {s: (True, results[s], seconds) for s in cmds}

    def close(self) -> None:
        if self.env is not None:
            _close_quietly(self.env)
        self.env = None


def _worker_main(conn: Connection, factory: Callable[[], Any], num_envs: int) -> None:
    """Worker process: build ``num_envs`` envs, then execute command batches until told to close."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    envs: list[Any] = []
    try:
        try:
            for _ in range(num_envs):
                envs.append(factory())
        except Exception as err:  # noqa: BLE001 - reported to the main process
            conn.send(("error", _format_error(err)))
            return
        conn.send(("ready", _env_info(envs[0])))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError, KeyboardInterrupt):
                break
            if msg[0] == "close":
                break
            results = []
            for local, op, arg in msg[1]:
                t0 = time.perf_counter()
                try:
                    if envs[local] is None:
                        try:
                            envs[local] = factory()
                        except Exception as err:
                            raise _RebuildError(f"could not rebuild env: {_format_error(err)}") from err
                    if op == "reset":
                        obs, task, goal = _do_reset(envs[local], arg)
                        results.append((local, True, (_obs_to_numpy(obs), task, goal), time.perf_counter() - t0))
                    else:
                        obs, reward, term, trunc, success, metrics = _do_step(envs[local], arg)
                        payload = (_obs_to_numpy(obs), reward, term, trunc, success, metrics)
                        results.append((local, True, payload, time.perf_counter() - t0))
                except Exception as err:  # noqa: BLE001 - recorded as a failed episode
                    text = str(err) if isinstance(err, _RebuildError) else _format_error(err)
                    results.append((local, False, text, time.perf_counter() - t0))
                    if envs[local] is not None:
                        _close_quietly(envs[local])
                        envs[local] = None
            conn.send(("results", results))
    except KeyboardInterrupt:
        pass
    finally:
        for env in envs:
            if env is not None:
                _close_quietly(env)


@dataclass
class _Worker:
    slots: list[int]
    process: Any = None
    conn: Connection | None = None
    alive: bool = False
    restarts: int = 0
    error: str | None = None


class _ProcessPool:
    """Environments in worker processes; slot ``s`` lives in worker ``s % num_workers`` at index ``s // num_workers``."""

    def __init__(
        self,
        factory: Callable[[], Any],
        num_slots: int,
        num_workers: int,
        start_method: str = "spawn",
        start_timeout: float = 300.0,
    ) -> None:
        self.factory = factory
        self.num_slots = num_slots
        self.num_workers = num_workers
        self.start_timeout = start_timeout
        self.ctx = mp.get_context(start_method)
        self.info: dict[str, Any] = {}
        self.workers = [_Worker(slots=list(range(w, num_slots, num_workers))) for w in range(num_workers)]
        errors = self._start(list(range(num_workers)))
        if errors:
            self.close()
            raise EnvBuildError(f"could not build env {factory!r} in a worker: {next(iter(errors.values()))}")

    def _start(self, indices: Sequence[int]) -> dict[int, str]:
        """Start workers ``indices`` in parallel; return the error message of each that failed to start."""
        for w in indices:
            worker = self.workers[w]
            parent, child = self.ctx.Pipe()
            worker.process = self.ctx.Process(
                target=_worker_main, args=(child, self.factory, len(worker.slots)), daemon=True
            )
            worker.process.start()
            child.close()
            worker.conn = parent
        errors: dict[int, str] = {}
        deadline = time.monotonic() + self.start_timeout
        for w in indices:
            worker = self.workers[w]
            assert worker.conn is not None
            try:
                if not worker.conn.poll(max(0.0, deadline - time.monotonic())):
                    raise TimeoutError(f"worker did not start within {self.start_timeout:.0f} s")
                kind, payload = worker.conn.recv()
            except (EOFError, OSError) as err:
                worker.process.join(1.0)
                kind, payload = (
                    "error",
                    f"worker died while building envs (exit code {worker.process.exitcode}{_detail(err)})",
                )
            except TimeoutError as err:
                kind, payload = "error", str(err)
            if kind == "ready":
                worker.alive = True
                self.info = self.info or payload
            else:
                errors[w] = str(payload)
                self._kill(w)
        return errors

    def _kill(self, w: int) -> None:
        worker = self.workers[w]
        worker.alive = False
        if worker.conn is not None:
            worker.conn.close()
            worker.conn = None
        proc = worker.process
        if proc is not None and proc.is_alive():
            proc.kill()
        if proc is not None:
            proc.join(5.0)

    def run(self, cmds: Mapping[int, tuple[str, Any]], budgets: Mapping[int, float | None]) -> dict[int, _Result]:
        out: dict[int, _Result] = {}
        per_worker: dict[int, list[int]] = {}
        for slot in cmds:
            per_worker.setdefault(slot % self.num_workers, []).append(slot)
        dead = [w for w in per_worker if not self.workers[w].alive]
        if dead:
            for w, message in self._start(dead).items():
                for slot in per_worker.pop(w):
                    out[slot] = (False, f"could not restart simulator worker: {message}", 0.0)
        pending: dict[Connection, int] = {}
        limits: dict[int, float] = {}
        for w, slots in per_worker.items():
            worker = self.workers[w]
            batch = [(slot // self.num_workers, *cmds[slot]) for slot in slots]
            # a worker runs its commands one after another: it may take the sum of their budgets
            slot_budgets = [budgets.get(slot) for slot in slots]
            total = math.inf if any(b is None for b in slot_budgets) else sum(slot_budgets)  # type: ignore[misc]
            try:
                assert worker.conn is not None
                worker.conn.send(("run", batch))
                pending[worker.conn] = w
                limits[w] = time.monotonic() + total
            except (OSError, EOFError) as err:
                message = f"simulator worker process died (exit code {self._exitcode(w)}{_detail(err)})"
                self._fail_worker(w, message, out, slots)
        while pending:
            soonest = min(limits[w] for w in pending.values())
            timeout = None if math.isinf(soonest) else max(0.0, soonest - time.monotonic())
            for conn in wait(list(pending), timeout=timeout):
                w = pending.pop(conn)  # type: ignore[call-overload]
                try:
                    _, results = conn.recv()  # type: ignore[union-attr]
                except (EOFError, OSError) as err:
                    message = f"simulator worker process died (exit code {self._exitcode(w)}{_detail(err)})"
                    self._fail_worker(w, message, out, per_worker[w])
                    continue
                for local, ok, payload, seconds in results:
                    out[local * self.num_workers + w] = (ok, payload, seconds)
            now = time.monotonic()
            for conn, w in list(pending.items()):
                if now >= limits[w]:
                    del pending[conn]
                    slots = per_worker[w]
                    message = (
                        _TIME_LIMIT
                        + " (simulator worker killed"
                        + (")" if len(slots) == 1 else "; one of the episodes it hosts hung)")
                    )
                    self._fail_worker(w, message, out, slots, seconds=math.inf)
        return out

    def _exitcode(self, w: int) -> int | None:
        proc = self.workers[w].process
        if proc is None:
            return None
        proc.join(1.0)
        return proc.exitcode

    def _fail_worker(
        self, w: int, message: str, out: dict[int, _Result], slots: Sequence[int] = (), seconds: float = 0.0
    ) -> None:
        """Kill worker ``w`` (it is restarted on next use) and fail the commands ``slots`` it was running."""
        self._kill(w)
        self.workers[w].restarts += 1
        for slot in slots or self.workers[w].slots:
            out[slot] = (False, message, seconds)

    def close(self) -> None:
        for w, worker in enumerate(self.workers):
            if worker.alive and worker.conn is not None:
                try:
                    worker.conn.send(("close",))
                except (OSError, EOFError):
                    pass
                if worker.process is not None:
                    worker.process.join(5.0)
            self._kill(w)


# ------------------------------------------------------------------------------------------ evaluation


@dataclass
class _Slot:
    """One running episode."""

    episode: int
    seed: int
    obs: Observation | None = None
    task: str = ""
    goal: str = ""
    length: int = 0
    success: bool = False
    total_reward: float = 0.0
    error: str | None = None
    done: bool = False
    env_time: float = 0.0
    metrics: dict[str, float] = field(default_factory=dict)

    def record(self) -> EpisodeRecord:
        return EpisodeRecord(
            episode=self.episode,
            seed=self.seed,
            success=self.success and self.error is None,
            length=self.length,
            task=self.task,
            goal=self.goal,
            error=self.error,
            total_reward=self.total_reward,
            metrics=dict(self.metrics),
        )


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
        progress: Show a tqdm progress bar.
        episode_ids: Run exactly these episode indices (e.g. ``range(rank, n, world)`` under DDP).
        stop_on_success: End an episode at its first success.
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
    from tqdm.auto import tqdm

    bar = tqdm(total=len(ids), desc=f"rollout {name or info['name']}", unit="ep", disable=not progress)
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
                records += [s.record() for s in wave]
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
            ended = terminated or truncated or slot.length >= limit or (stop_on_success and slot.success)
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
