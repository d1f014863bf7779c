"""Env pools of [`evaluate`][fourierpc.sim.evaluate.evaluate]: slots that reset and step side by side.

* ``_LocalPool``: the envs in this process.
* ``_BatchedPool``: one vectorised env whose sub-envs are the slots.
* ``_ProcessPool``: the envs in ``spawn`` worker processes, rebuilt when one dies or hangs.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np
import torch

from fourierpc._notices import inherit_quiet_notices
from fourierpc.sim.evaluate.envs import (
    EnvBuildError,
    _close_quietly,
    _detail,
    _do_reset,
    _do_step,
    _env_info,
    _flags,
    _format_error,
    _metrics,
    _obs_to_numpy,
    _RebuildError,
    _step_output,
)
from fourierpc.sim.results import EpisodeRecord
from fourierpc.types import Observation

__all__ = []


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
    inherit_quiet_notices()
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
    success_now: bool = False
    total_reward: float = 0.0
    error: str | None = None
    done: bool = False
    env_time: float = 0.0
    metrics: dict[str, float] = field(default_factory=dict)

    def record(self, at_end: bool = True) -> EpisodeRecord:
        """The episode's record; ``at_end=False`` leaves ``success_at_end`` unset (episodes stopped at success)."""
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
            success_at_end=(self.success_now and self.error is None) if at_end else None,
        )
