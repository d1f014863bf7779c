"""Episode windows for training: the train/validation split, the epoch sampler, the dataset and its collate."""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset, Sampler

from fourierpc.data.store import EpisodeCache
from fourierpc.types import VECTOR_FIELDS, Observation

__all__ = ["EpisodeDataset", "EpochSampler", "collate_samples", "resolve_sources", "split_episodes"]


def split_episodes(num_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Split episode indices into train and validation sets, deterministically.

    Args:
        num_episodes: Number of episodes.
        val_fraction: Fraction for validation in ``[0, 1)``; at least one validation episode when it is
            positive and there are two or more episodes; training always keeps at least one.
        seed: Seed of the permutation.

    Returns:
        ``(train, val)`` sorted index lists.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if num_episodes < 1:
        raise ValueError("split_episodes: no episodes to split")
    n_val = int(round(val_fraction * num_episodes))
    if val_fraction > 0 and num_episodes >= 2:
        n_val = max(n_val, 1)
    n_val = min(n_val, num_episodes - 1)
    perm = np.random.default_rng(seed).permutation(num_episodes)
    return sorted(perm[n_val:].tolist()), sorted(perm[:n_val].tolist())


def resolve_sources(
    owner: str,
    paths: str | os.PathLike[str] | Sequence[str] | None,
    tasks: Sequence[str] | None,
    path_of: Callable[[str], str | os.PathLike[str]],
) -> tuple[list[str] | None, list[str]]:
    """The source files of a datamodule given either its files or its task names (exactly one of the two).

    Args:
        owner: Class name for the error messages.
        paths: Source files (one path or a list), or ``None``.
        tasks: Task names, or ``None``; each task's file is ``path_of(task)``.
        path_of: Where a task's file lies.

    Returns:
        ``(tasks or None, paths)``, both as lists of strings.

    Raises:
        ValueError: If both or neither are given, ``tasks`` is empty or repeats a name, or ``paths`` is empty.
    """
    if (paths is None) == (tasks is None):
        raise ValueError(
            f"{owner}: give either paths (source files) or tasks (task names), not both or neither "
            f"(got paths={paths!r}, tasks={tasks!r}); the shipped configs set tasks: train on your own files "
            "with --data.init_args.tasks=null --data.init_args.paths='[...]'"
        )
    if tasks is not None:
        if isinstance(tasks, str) or not tasks:
            raise ValueError(f"{owner}: tasks must be a non-empty list of task names, got {tasks!r}")
        names = [str(t) for t in tasks]
        if len(set(names)) != len(names):
            raise ValueError(f"{owner}: tasks lists a task twice: {names}")
        return names, [str(path_of(t)) for t in names]
    files = [str(paths)] if isinstance(paths, (str, os.PathLike)) else [str(p) for p in paths or []]
    if not files:
        raise ValueError(f"{owner}: paths is empty")
    return None, files


class EpochSampler(Sampler[int]):
    """Shuffled sample order that depends only on ``(seed, epoch)``, resumable in the middle of an epoch.

    Lightning calls ``set_epoch`` at every epoch start. Unlike ``RandomSampler`` it never draws from the
    global RNG, so a run resumed from a checkpoint sees the same order as an uninterrupted one.

    Args:
        num_samples: Dataset size.
        seed: Seed of the permutations.
    """

    def __init__(self, num_samples: int, seed: int = 0) -> None:
        self.num_samples = int(num_samples)
        self.seed = int(seed)
        self.epoch = 0
        self._skip = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the permutation of ``epoch``."""
        self.epoch = int(epoch)

    def skip_once(self, num: int) -> None:
        """Leave out the first ``num`` indices of the next iteration only (resuming mid-epoch)."""
        self._skip = int(num)

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self):  # noqa: ANN204
        order = np.random.default_rng([self.seed, self.epoch]).permutation(self.num_samples)
        skip, self._skip = self._skip, 0
        return iter(order[skip:].tolist())


class EpisodeDataset(Dataset):
    """Samples of an episode cache: one per frame of the chosen episodes.

    Sample ``k`` is frame ``t`` of an episode: observation frames ``t-history+1 .. t`` (clamped at 0) and
    actions ``t .. t+horizon-1`` (the last action repeats past the episode's end). With ``memory_frame``
    the first of the ``history`` frames is the episode's first frame instead (frames ``0, t-history+2 .. t``).

    Args:
        cache: The cache (or its path; opened lazily per process).
        episodes: Episode indices this dataset covers.
        horizon: Action chunk length ``H``.
        history: Observation frames ``T`` per sample.
        max_points: Random subsample size for larger clouds (``None`` keeps all points).
        seed: Seed of the subsampling (each sample draws from a generator seeded by ``seed``, episode and
            frame, so a sample is the same in every worker and epoch).
        memory_frame: Make the first observation frame the episode's first (a memory of the scene as it
            was before the robot moved into it); needs ``history >= 2``.
    """

    def __init__(
        self,
        cache: EpisodeCache | str | os.PathLike[str],
        episodes: Sequence[int],
        horizon: int = 10,
        history: int = 1,
        max_points: int | None = None,
        seed: int = 0,
        memory_frame: bool = False,
    ) -> None:
        if horizon < 1 or history < 1:
            raise ValueError(f"horizon and history must be >= 1, got horizon={horizon}, history={history}")
        if memory_frame and history < 2:
            raise ValueError(f"memory_frame needs history >= 2 (the memory plus the current frame), got {history}")
        if max_points is not None and max_points < 1:
            raise ValueError(f"max_points must be >= 1 or None, got {max_points}")
        self.cache = cache if isinstance(cache, EpisodeCache) else EpisodeCache(cache)
        self.episodes = [int(e) for e in episodes]
        self.horizon = horizon
        self.history = history
        self.max_points = max_points
        self.seed = seed
        self.memory_frame = bool(memory_frame)
        lengths = np.asarray(self.cache.episode_lengths, dtype=np.int64)[self.episodes]
        self._starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self._actions: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """Map a sample index to ``(episode, frame)``."""
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range [0, {len(self)})")
        j = int(np.searchsorted(self._starts, index, side="right") - 1)
        return self.episodes[j], int(index - self._starts[j])

    def _episode_actions(self, ep: int) -> np.ndarray:
        acts = self._actions.get(ep)
        if acts is None:
            acts = self.cache.actions(ep)
            if len(self._actions) > 64:
                self._actions.clear()
            self._actions[ep] = acts
        return acts

    def __getitem__(self, index: int) -> dict[str, Any]:
        ep, t = self.locate(index)
        indices = [max(t - k, 0) for k in range(self.history - 1, -1, -1)]
        if self.memory_frame:
            indices[0] = 0
        frames = [self.cache.frame(ep, i) for i in indices]
        points = []
        for k, f in enumerate(frames):
            p = f["points"]
            if self.max_points is not None and p.shape[0] > self.max_points:
                key = zlib.crc32(f"{self.seed}:{ep}:{t}:{k}".encode())
                rng = np.random.default_rng(key)
                p = p[np.sort(rng.choice(p.shape[0], self.max_points, replace=False))]
            points.append(torch.from_numpy(np.ascontiguousarray(p)))
        acts = self._episode_actions(ep)
        idx = np.minimum(np.arange(t, t + self.horizon), len(acts) - 1)
        info = self.cache.episode(ep)
        sample: dict[str, Any] = {
            "points": points,
            "actions": torch.from_numpy(acts[idx]),
            "goal": info["goal"],
            "task": info["task"],
        }
        for name in VECTOR_FIELDS:
            sample[name] = (
                torch.from_numpy(np.stack([f[name] for f in frames])) if frames[0][name] is not None else None
            )
        if frames[0]["rgb"] is not None:
            sample["rgb"] = torch.from_numpy(np.stack([f["rgb"] for f in frames])).permute(0, 1, 4, 2, 3)
        else:
            sample["rgb"] = None
        if frames[0]["point_maps"] is not None:
            sample["point_maps"] = torch.from_numpy(np.stack([f["point_maps"] for f in frames])).permute(0, 1, 4, 2, 3)
        else:
            sample["point_maps"] = None
        return sample


def collate_samples(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Collate dataset samples into the training batch dict.

    Args:
        samples: Outputs of [`EpisodeDataset`][fourierpc.data.dataset.EpisodeDataset].

    Returns:
        ``{"obs": Observation (leading dim B*T, clouds zero-padded with lengths), "actions": [B, H, A],
        "goal": list[str], "task": list[str]}``.
    """
    if not samples:
        raise ValueError("collate_samples: empty batch")
    clouds = [p for s in samples for p in s["points"]]
    n_max = max(c.shape[0] for c in clouds)
    points = torch.zeros(len(clouds), n_max, 3, dtype=torch.float32)
    for i, c in enumerate(clouds):
        points[i, : c.shape[0]] = c
    lengths = torch.tensor([c.shape[0] for c in clouds], dtype=torch.long)
    extra: dict[str, Tensor | None] = {}
    for name in ("rgb", "point_maps", *VECTOR_FIELDS):
        values = [s[name] for s in samples]
        extra[name] = torch.cat(values) if values[0] is not None else None
    return {
        "obs": Observation(points=points, lengths=lengths, **extra),
        "actions": torch.stack([s["actions"] for s in samples]),
        "goal": [s["goal"] for s in samples],
        "task": [s["task"] for s in samples],
    }
