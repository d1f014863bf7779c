"""`PrecisionDataModule`: demonstrations of the built-in precision task, generated on first use.

The first ``prepare_data()`` runs the scripted expert in [`PrecisionEnv`][fourierpc.integrations.precision.PrecisionEnv]
(in worker processes, one per core by default, with one progress bar) and writes the episodes into an episode cache
stamped with the task configuration, the preprocessing parameters, the number of demonstrations, the seed and the
expert's noise; later runs reuse the cache, and any change of those parameters builds a new one. The episodes and
their order do not depend on the number of workers.

The default cache folder is ``$FOURIERPC_CACHE_DIR/precision-<hash>`` where ``FOURIERPC_CACHE_DIR``
defaults to ``$XDG_CACHE_HOME/fourierpc`` (``~/.cache/fourierpc``) and ``<hash>`` is a digest of the
stamp, so caches of different settings live side by side and the CLI can run from any folder.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import sys
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from fourierpc.data.base import BaseDataModule
from fourierpc.data.episode import Episode, EpisodeWriter, normalize_params
from fourierpc.integrations.precision.env import PrecisionEnv, make_preprocessor
from fourierpc.integrations.precision.expert import PrecisionExpert, run_expert
from fourierpc.integrations.precision.scene import PrecisionConfig, goal_texts

__all__ = ["PrecisionDataModule", "default_cache_root", "default_demo_workers", "demo_seeds", "expert_demo"]

CACHE_VERSION = 3
"""Bumped when the way demonstrations are generated changes (invalidates old caches).

Version 2 stores the goal slot's pose as each frame's ``target`` (read only by ``observe_target`` runs); version 3 the
peg tip's pose as ``ee_pose`` (placing the policy's [`EndEffectorFrame`][fourierpc.frames.EndEffectorFrame])."""

EVAL_SEED_LIMIT = 100_000
"""Demonstration seeds start at this value, so evaluation seeds below it never replay a demonstration."""

DEMOS_PER_WORKER = 8
"""The default number of workers starts one per this many demonstrations at most (a worker costs a process)."""


def default_cache_root() -> Path:
    """Folder that holds fourierpc's generated caches.

    Returns:
        ``$FOURIERPC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/fourierpc``, else ``~/.cache/fourierpc``.
    """
    env = os.environ.get("FOURIERPC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "fourierpc"


def default_demo_workers(num_demos: int) -> int:
    """Worker processes that generate ``num_demos`` demonstrations when ``demo_workers`` is not given.

    Args:
        num_demos: Number of demonstrations.

    Returns:
        The cores this process may use (``os.sched_getaffinity`` where it exists, else ``os.cpu_count()``),
        at most one per ``DEMOS_PER_WORKER`` (8) demonstrations, at least 1.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, num_demos // DEMOS_PER_WORKER))


def expert_demo(env: PrecisionEnv, expert: PrecisionExpert, episode_seed: int, goal_index: int) -> Episode | None:
    """One demonstration of the cache: the expert's episode of ``episode_seed`` aimed at slot ``goal_index``.

    A pure function of its arguments (the env's layout and the expert's noise derive from the seed), so any
    process computes the same episode.

    Args:
        env: A [`PrecisionEnv`][fourierpc.integrations.precision.PrecisionEnv] of the cache's configuration.
        expert: The expert.
        episode_seed: Episode seed.
        goal_index: Goal slot.

    Returns:
        The episode as it is written into the cache, or ``None`` if the expert failed.
    """
    ep = run_expert(env, episode_seed, expert, goal_index=goal_index)
    if not ep.success:
        return None
    assert env.scene is not None
    target = np.repeat(env.scene.goal_target()[None], len(ep.actions), axis=0)
    return Episode(
        points=ep.points,
        actions=ep.actions,
        proprio=ep.proprio,
        ee_pose=ep.ee_pose,
        target=target,
        goal=ep.goal,
        task=PrecisionEnv.task,
        meta={**ep.meta, "goal_index": goal_index},
    )


_worker_state: dict[str, Any] = {}
"""The env and expert of a demonstration worker process (set by ``_init_demo_worker``)."""


def _init_demo_worker(config: PrecisionConfig, expert: PrecisionExpert) -> None:
    """Initializer of a demonstration worker: one thread, its own env, gone when its parent is."""
    import threading
    import time

    import torch

    parent = os.getppid()

    def exit_with_parent() -> None:  # a parent killed by a signal never shuts the pool down
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=exit_with_parent, name="exit-with-parent", daemon=True).start()
    torch.set_num_threads(1)
    _worker_state["env"] = PrecisionEnv(config)
    _worker_state["expert"] = expert


def _demo_in_worker(episode_seed: int, goal_index: int) -> Episode | None:
    """``expert_demo`` in a worker process."""
    return expert_demo(_worker_state["env"], _worker_state["expert"], episode_seed, goal_index)


def _worker_context() -> Any:
    """``fork`` on Linux (the parent's imports are reused, as by DataLoader workers), the default elsewhere."""
    if sys.platform.startswith("linux"):
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context()


def demo_seeds(num_demos: int, seed: int) -> list[int]:
    """Episode seeds of the demonstrations.

    Args:
        num_demos: Number of demonstrations.
        seed: Dataset seed.

    Returns:
        ``num_demos`` distinct seeds, all ``>= EVAL_SEED_LIMIT`` (evaluation uses seeds below it).
    """
    if num_demos < 1:
        raise ValueError(f"num_demos must be >= 1, got {num_demos}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    base = EVAL_SEED_LIMIT + seed * 10_000_000
    return [base + i for i in range(num_demos)]


class PrecisionDataModule(BaseDataModule):
    """Demonstrations of the precision task (generated if absent) behind the `BaseDataModule` interface.

    Args:
        num_demos: Number of expert demonstrations (goals cycle through the slots, so they are balanced).
        clearance: Slot clearance in metres (opening minus peg size).
        num_slots: Slots in the fixture (one goal text per slot).
        seed: Dataset seed (demonstration episode seeds derive from it).
        noise: Expert noise scale (0: noiseless, 1: default).
        miss_prob: Fraction of demonstrations in which the expert first sets the peg down a few millimetres
            off the slot and then recovers (labels always aim at the slot; see
            [`PrecisionExpert`][fourierpc.integrations.precision.PrecisionExpert]).
        miss_range: Range of the length of that deliberate offset in metres (its direction is uniform).
        voxel_size: Voxel size of the point-cloud preprocessing in metres.
        image_size: Depth camera resolution (square).
        max_episode_steps: Episode step limit (also used by evaluation).
        env_overrides: Other [`PrecisionConfig`][fourierpc.integrations.precision.PrecisionConfig] fields.
        observe_target: Give the policy the goal slot's true pose ``[x, y, yaw]`` as ``obs.target``
            (``target_dim = 3``) in training and evaluation: the privileged-state oracle of
            ``precision_oracle.yaml``. The cache is shared with ordinary runs.
        cache_dir: Cache folder; ``None`` picks ``<cache root>/precision-<hash of the stamp>`` (see
            ``default_cache_root``).
        progress: Show a progress bar while generating demonstrations.
        demo_workers: Worker processes that run the expert (each its own env, one thread); ``None``: one per
            core, at most one per eight demonstrations (see ``default_demo_workers``); 1 runs in this process.
            The cache's content does not depend on it (it is not part of the stamp).
        **kwargs: The other [`BaseDataModule`][fourierpc.data.base.BaseDataModule] arguments (``horizon``,
            ``history``, ``batch_size``, ``num_workers``, ``val_fraction``, ``split_seed``, ``train_transform``,
            ``max_points``, ``pin_memory``, ``persistent_workers``).

    Example:
        >>> dm = PrecisionDataModule(num_demos=2, cache_dir="/tmp/fourierpc-doc-precision", progress=False)
        >>> dm.action_dim, dm.proprio_dim, dm.target_dim
        (4, 5, 0)
    """

    env_name = "precision"
    """Registered name of the env that evaluates policies trained on this data."""

    def __init__(
        self,
        num_demos: int = 150,
        clearance: float = 0.004,
        num_slots: int = 3,
        seed: int = 0,
        noise: float = 1.0,
        miss_prob: float = 0.0,
        miss_range: tuple[float, float] = (0.004, 0.012),
        voxel_size: float = 0.005,
        image_size: int = 80,
        max_episode_steps: int = 80,
        env_overrides: dict[str, Any] | None = None,
        observe_target: bool = False,
        cache_dir: str | None = None,
        progress: bool = True,
        demo_workers: int | None = None,
        **kwargs: Any,
    ) -> None:
        if demo_workers is not None and int(demo_workers) < 1:
            raise ValueError(f"PrecisionDataModule: demo_workers must be >= 1 or None, got {demo_workers}")
        overrides = dict(env_overrides or {})
        unknown = sorted(set(overrides) - set(PrecisionConfig.__dataclass_fields__))
        if unknown:
            raise ValueError(f"PrecisionDataModule: env_overrides has unknown keys {unknown}")
        self.env_config = replace(
            PrecisionConfig(),
            **{
                **overrides,
                "clearance": clearance,
                "num_slots": num_slots,
                "voxel_size": voxel_size,
                "image_size": image_size,
                "max_episode_steps": max_episode_steps,
                "observe_target": bool(observe_target),
            },
        )
        self.expert = PrecisionExpert(
            noise=noise, miss_prob=miss_prob, miss_range=(float(miss_range[0]), float(miss_range[1]))
        )
        self.num_demos = int(num_demos)
        self.seed = int(seed)
        self.progress = progress
        self.demo_workers = None if demo_workers is None else int(demo_workers)
        demo_seeds(self.num_demos, self.seed)  # validates num_demos and seed
        self._explicit_cache_dir = cache_dir is not None
        if cache_dir is None:
            cache_dir = str(default_cache_root() / f"precision-{self.cache_hash()}")
        super().__init__(
            cache_dir=cache_dir,
            **kwargs,
        )
        self.action_dim = PrecisionEnv.action_dim
        self.proprio_dim = PrecisionEnv.proprio_dim
        self.target_dim = 3 if observe_target else 0

    def cache_params(self) -> dict[str, Any]:
        """The stamp: source, version, env config, preprocessing, expert, number of demos and seed."""
        env = self.env_config.to_dict()
        env.pop("observe_target", None)  # what the policy reads, not what the cache holds
        if not env.get("pixel_jitter"):
            env.pop("pixel_jitter", None)  # caches written before the field existed stay valid
        return normalize_params(
            {
                "source": "precision",
                "version": CACHE_VERSION,
                "env": env,
                "preprocessing": make_preprocessor(self.env_config).params(),
                "expert": asdict(self.expert),
                "num_demos": self.num_demos,
                "seed": self.seed,
            }
        )

    def cache_hash(self) -> str:
        """Short digest of ``cache_params()``."""
        text = json.dumps(self.cache_params(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def build_cache(self, writer: EpisodeWriter) -> None:
        """Run the expert for ``num_demos`` successful episodes and write them (with a progress bar).

        Demonstration ``i`` is the expert's episode of the ``i``-th seed of ``demo_seeds`` aimed at slot
        ``i % num_slots``. A failed expert episode (rare) is replaced by the next unused seed after the last
        demonstration seed, replacements taken in the order of the demonstrations, so the cache holds the same
        episodes in the same order whatever the number of workers (and the same as one process would write).
        Workers compute episodes ahead; this process writes them in order.

        Args:
            writer: The open cache writer.

        Raises:
            RuntimeError: If the expert fails far more often than expected (a broken configuration).
        """
        from fourierpc._bars import progress_bar

        seeds = demo_seeds(self.num_demos, self.seed)
        goals = [i % self.env_config.num_slots for i in range(self.num_demos)]
        extra = iter(range(seeds[-1] + 1, seeds[-1] + 1 + 10 * self.num_demos + 100))
        workers = self.demo_workers if self.demo_workers is not None else default_demo_workers(self.num_demos)
        workers = max(1, min(workers, self.num_demos))
        failures = 0
        bar = progress_bar(total=self.num_demos, desc="precision demos", unit="demo", disable=not self.progress)
        pool: ProcessPoolExecutor | None = None
        env: PrecisionEnv | None = None
        pending: dict[int, Future[Episode | None]] = {}
        try:
            if workers > 1:
                pool = ProcessPoolExecutor(
                    workers,
                    mp_context=_worker_context(),
                    initializer=_init_demo_worker,
                    initargs=(self.env_config, self.expert),
                )
            else:
                env = PrecisionEnv(self.env_config)

            def submit(episode_seed: int, goal_index: int) -> Future[Episode | None]:
                if pool is not None:
                    return pool.submit(_demo_in_worker, episode_seed, goal_index)
                assert env is not None
                job: Future[Episode | None] = Future()
                job.set_result(expert_demo(env, self.expert, episode_seed, goal_index))
                return job

            window = 2 * workers if pool is not None else 1  # demonstrations computed ahead of the writer
            ahead = 0
            for i in range(self.num_demos):
                while ahead < min(self.num_demos, i + window):
                    pending[ahead] = submit(seeds[ahead], goals[ahead])
                    ahead += 1
                ep = pending.pop(i).result()
                while ep is None:
                    failures += 1
                    episode_seed = next(extra, None)
                    if episode_seed is None or failures > self.num_demos + 50:
                        raise RuntimeError(
                            f"PrecisionDataModule: the expert failed {failures} times for {i + 1} demos "
                            f"(clearance={self.env_config.clearance}); check the configuration"
                        )
                    ep = submit(episode_seed, goals[i]).result()
                writer.add(ep)
                bar.set_postfix(failed=failures, refresh=False)
                bar.update(1)
        finally:
            bar.close()
            if pool is not None:
                for job in pending.values():
                    job.cancel()
                pool.shutdown(wait=True, cancel_futures=True)
            if env is not None:
                env.close()

    def state_dict(self) -> dict[str, Any]:
        """Training progress (see ``BaseDataModule``) plus ``eval_env``: the env spec that matches the data.

        Checkpoints thereby say which env evaluates them (``{"name": "precision", **eval_env_kwargs()}``).
        """
        return {**super().state_dict(), "eval_env": self.eval_envs()[0]}

    def train_tasks(self) -> list[str]:
        """The tasks trained on: ``["precision"]``."""
        return [self.env_name]

    def eval_envs(self) -> list[dict[str, Any]]:
        """The env spec matching this data, for a ``RolloutCallback`` without ``envs``.

        Returns:
            ``[{"name": "precision", **eval_env_kwargs()}]``.
        """
        return [{"name": self.env_name, **self.eval_env_kwargs()}]

    def eval_env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``make_env(self.env_name, **kwargs)`` for the env matching this data.

        Returns:
            Every task parameter (same cameras, preprocessing, clearance and step limit as the demos).
        """
        return self.env_config.to_dict()

    def make_eval_env(self, seed: int | None = None) -> PrecisionEnv:
        """Build the env matching this data.

        Args:
            seed: Seed of the episode seeds drawn by ``reset(seed=None)``.

        Returns:
            A [`PrecisionEnv`][fourierpc.integrations.precision.PrecisionEnv].
        """
        return PrecisionEnv(self.env_config, seed=seed)

    @property
    def eval_goals(self) -> list[str]:
        """Every goal text of the task (evaluation covers all of them)."""
        return goal_texts(self.env_config.num_slots)
