"""`BaseDataModule`: the Lightning datamodule every source builds on, plus its dataset and collate.

A subclass says how to build the episode cache (``cache_params`` and ``build_cache``); the base class
does the rest: (re)builds the cache when it is missing, torn or stamped with other parameters, splits
episodes into train and validation sets (seeded), computes normalisation statistics on the training
split, samples observation-history/action-chunk windows and collates them into the batch dict of
``docs/architecture.md``.
"""

from __future__ import annotations

import os
import warnings
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Sampler

from fourierpc.data.store import CorruptCacheError, EpisodeCache, EpisodeWriter
from fourierpc.types import Observation

__all__ = [
    "BaseDataModule",
    "EpisodeDataset",
    "EpochSampler",
    "collate_samples",
    "resolve_sources",
    "split_episodes",
]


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
    actions ``t .. t+horizon-1`` (the last action repeats past the episode's end).

    Args:
        cache: The cache (or its path; opened lazily per process).
        episodes: Episode indices this dataset covers.
        horizon: Action chunk length ``H``.
        history: Observation frames ``T`` per sample.
        max_points: Random subsample size for larger clouds (``None`` keeps all points).
        seed: Seed of the subsampling (each sample draws from a generator seeded by ``seed``, episode and
            frame, so a sample is the same in every worker and epoch).
    """

    def __init__(
        self,
        cache: EpisodeCache | str | os.PathLike[str],
        episodes: Sequence[int],
        horizon: int = 10,
        history: int = 1,
        max_points: int | None = None,
        seed: int = 0,
    ) -> None:
        if horizon < 1 or history < 1:
            raise ValueError(f"horizon and history must be >= 1, got horizon={horizon}, history={history}")
        if max_points is not None and max_points < 1:
            raise ValueError(f"max_points must be >= 1 or None, got {max_points}")
        self.cache = cache if isinstance(cache, EpisodeCache) else EpisodeCache(cache)
        self.episodes = [int(e) for e in episodes]
        self.horizon = horizon
        self.history = history
        self.max_points = max_points
        self.seed = seed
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
        frames = [self.cache.frame(ep, max(t - k, 0)) for k in range(self.history - 1, -1, -1)]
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
        for name in ("proprio", "target"):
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
        samples: Outputs of [`EpisodeDataset`][fourierpc.data.base.EpisodeDataset].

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
    for name in ("rgb", "point_maps", "proprio", "target"):
        values = [s[name] for s in samples]
        extra[name] = torch.cat(values) if values[0] is not None else None
    return {
        "obs": Observation(points=points, lengths=lengths, **extra),
        "actions": torch.stack([s["actions"] for s in samples]),
        "goal": [s["goal"] for s in samples],
        "task": [s["task"] for s in samples],
    }


class BaseDataModule(pl.LightningDataModule):
    """Datamodule over an episode cache; sources subclass it.

    Subclasses implement [`cache_params`][fourierpc.data.base.BaseDataModule.cache_params] (the stamp) and
    [`build_cache`][fourierpc.data.base.BaseDataModule.build_cache] (write episodes to the writer), and set
    ``action_dim``/``proprio_dim``/``target_dim`` in ``__init__`` when they know them before the cache
    exists (the CLI reads them right after instantiation). Used directly, the base class trains on an
    existing cache.

    Args:
        cache_dir: Folder of the episode cache.
        horizon: Action chunk length ``H``.
        history: Observation frames ``T`` per sample.
        batch_size: Samples per batch (per device under DDP).
        num_workers: ``DataLoader`` worker processes.
        val_fraction: Fraction of episodes held out for validation.
        split_seed: Seed of the train/val split and of the point subsampling.
        train_transform: Batched augmentation (``Observation -> Observation``, e.g. ``VariableJitter``),
            applied on the device after transfer, during training only.
        max_points: Random subsample size for larger clouds.
        pin_memory: ``DataLoader`` pinned memory.
        persistent_workers: Keep workers alive between epochs (ignored with ``num_workers=0``).

    Attributes:
        cache_memory_mb: Per-process budget (MB) of decoded episodes the cache reader keeps after first
            reading them (see [`EpisodeCache`][fourierpc.data.store.EpisodeCache]); 512 by default, which
            holds the whole built-in precision task (about 220 MB), so only the first epoch decompresses.
            Set it on the instance (or subclass) before ``setup``; 0 reads every frame from disk.
    """

    cache_memory_mb: float = 512.0

    def __init__(
        self,
        cache_dir: str,
        horizon: int = 10,
        history: int = 1,
        batch_size: int = 64,
        num_workers: int = 2,
        val_fraction: float = 0.1,
        split_seed: int = 0,
        train_transform: nn.Module | None = None,
        max_points: int | None = None,
        pin_memory: bool = False,
        persistent_workers: bool = True,
    ) -> None:
        super().__init__()
        if horizon < 1 or history < 1:
            raise ValueError(f"horizon and history must be >= 1, got horizon={horizon}, history={history}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        self.cache_dir = str(cache_dir)
        self.horizon = horizon
        self.history = history
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.val_fraction = val_fraction
        self.split_seed = split_seed
        self.train_transform = train_transform
        self.max_points = max_points
        self.pin_memory = pin_memory
        self.persistent_workers = persistent_workers
        self.cache: EpisodeCache | None = None
        self.train_episodes: list[int] = []
        self.val_episodes: list[int] = []
        self.train_dataset: EpisodeDataset | None = None
        self.val_dataset: EpisodeDataset | None = None
        self._stats: dict[str, Tensor] | None = None
        self._dims: dict[str, int] = {}
        self._progress = {"epoch": -1, "batches": 0}  # training batches consumed in the current epoch
        self._resume: dict[str, int] | None = None

    # ----- what subclasses provide -----
    def cache_params(self) -> dict[str, Any]:
        """The stamp of the cache this datamodule wants (preprocessing parameters and source id).

        The base class accepts whatever cache exists at ``cache_dir`` and returns its stamp.

        Returns:
            A JSON-able dict; a cache with another stamp is rebuilt.
        """
        return EpisodeCache(self.cache_dir).params

    def build_cache(self, writer: EpisodeWriter) -> None:
        """Write every episode of the source to ``writer`` (with a progress bar).

        Args:
            writer: The open writer.

        Raises:
            FileNotFoundError: In the base class, which has no source to build from.
        """
        raise self._no_source_error()

    def _no_source_error(self) -> FileNotFoundError:
        return FileNotFoundError(
            f"{type(self).__name__}: no valid episode cache at {self.cache_dir} and no source to build one "
            "(use a source datamodule such as RealRobotDataModule, or point cache_dir at a built cache)"
        )

    # ----- sizes the CLI links into the model -----
    def _dim(self, name: str) -> int:
        if name in self._dims:
            return self._dims[name]
        if self.cache is not None:
            return int(getattr(self.cache, name))
        if EpisodeCache.is_valid(self.cache_dir):
            return int(getattr(EpisodeCache(self.cache_dir), name))
        raise RuntimeError(
            f"{type(self).__name__}.{name} is unknown: there is no cache at {self.cache_dir} yet, so the subclass "
            f"must define {name} in its __init__ (it is read before prepare_data)"
        )

    @property
    def action_dim(self) -> int:
        """Action size ``A``."""
        return self._dim("action_dim")

    @action_dim.setter
    def action_dim(self, value: int) -> None:
        self._dims["action_dim"] = int(value)

    @property
    def proprio_dim(self) -> int:
        """Proprioception size ``P`` (0 when the source has none)."""
        return self._dim("proprio_dim")

    @proprio_dim.setter
    def proprio_dim(self, value: int) -> None:
        self._dims["proprio_dim"] = int(value)

    @property
    def target_dim(self) -> int:
        """Goal-vector size ``G`` (0 when the source has none)."""
        return self._dim("target_dim")

    @target_dim.setter
    def target_dim(self, value: int) -> None:
        self._dims["target_dim"] = int(value)

    # ----- Lightning hooks -----
    def prepare_data(self) -> None:
        """Build the cache when it is missing, torn or stamped with other parameters (never reused stale)."""
        if type(self).cache_params is BaseDataModule.cache_params:
            if not EpisodeCache.is_valid(self.cache_dir):
                raise self._no_source_error()
            return
        params = self.cache_params()
        reason = EpisodeCache.invalid_reason(self.cache_dir, params)
        if reason is None:
            return
        if Path(self.cache_dir).exists():
            from lightning.pytorch.utilities import rank_zero_info

            rank_zero_info(f"Rebuilding the episode cache: {reason}")
        with EpisodeWriter(self.cache_dir, params) as writer:
            self.build_cache(writer)

    def setup(self, stage: str | None = None) -> None:
        """Open the cache, split it by episode and compute normalisation statistics on the train split.

        Args:
            stage: Lightning stage (unused: every stage gets both splits).

        Raises:
            CorruptCacheError: If the cache is missing or torn (run ``prepare_data`` first).
        """
        if self.cache is not None:
            return
        try:
            cache = EpisodeCache(self.cache_dir, memory_mb=self.cache_memory_mb)
        except CorruptCacheError as err:
            raise CorruptCacheError(f"{err} (call prepare_data() to build it)") from err
        for name, value in self._dims.items():
            stored = int(getattr(cache, name))
            if value == 0 and name in ("proprio_dim", "target_dim"):
                continue  # the cache holds a vector the model is told not to read
            if stored != value:
                raise ValueError(
                    f"{type(self).__name__}: {name}={value} but the cache at {self.cache_dir} has {stored}"
                )
        self.cache = cache
        self.train_episodes, self.val_episodes = split_episodes(cache.num_episodes, self.val_fraction, self.split_seed)
        kwargs = dict(horizon=self.horizon, history=self.history, max_points=self.max_points, seed=self.split_seed)
        self.train_dataset = EpisodeDataset(cache, self.train_episodes, **kwargs)
        self.val_dataset = EpisodeDataset(cache, self.val_episodes, **kwargs) if self.val_episodes else None
        self._stats = None

    def _require_setup(self) -> EpisodeCache:
        if self.cache is None:
            raise RuntimeError(f"{type(self).__name__}: call prepare_data() and setup() first")
        return self.cache

    @property
    def goals(self) -> list[str]:
        """Distinct goal texts of the whole set (training and validation episodes), sorted.

        A learned goal table is built over these, so validation episodes whose goal text only occurs in the
        validation split still have an (untrained) entry instead of failing.
        """
        cache = self._require_setup()
        return sorted(set(cache.goals))

    @property
    def tasks(self) -> list[str]:
        """Distinct task names of the training split, sorted."""
        cache = self._require_setup()
        return sorted({cache.tasks[i] for i in self.train_episodes})

    def normalization_stats(self) -> dict[str, Tensor]:
        """Statistics of the training split.

        Returns:
            ``{"action_min": [A], "action_max": [A], "proprio_mean": [P], "proprio_std": [P]}`` float32
            tensors (``P`` may be 0; ``proprio_std`` is floored at 1e-6).
        """
        cache = self._require_setup()
        if self._stats is None:
            a_min = np.full(cache.action_dim, np.inf)
            a_max = np.full(cache.action_dim, -np.inf)
            p = cache.proprio_dim
            count, s1, s2 = 0, np.zeros(p), np.zeros(p)
            for ep in self.train_episodes:
                acts = cache.actions(ep).astype(np.float64)
                a_min = np.minimum(a_min, acts.min(0))
                a_max = np.maximum(a_max, acts.max(0))
                if p:
                    prop = cache.proprio(ep).astype(np.float64)  # type: ignore[union-attr]
                    count += prop.shape[0]
                    s1 += prop.sum(0)
                    s2 += (prop**2).sum(0)
            mean = s1 / max(count, 1)
            std = np.sqrt(np.maximum(s2 / max(count, 1) - mean**2, 0.0))
            self._stats = {
                "action_min": torch.as_tensor(a_min, dtype=torch.float32),
                "action_max": torch.as_tensor(a_max, dtype=torch.float32),
                "proprio_mean": torch.as_tensor(mean, dtype=torch.float32),
                "proprio_std": torch.as_tensor(np.maximum(std, 1e-6), dtype=torch.float32),
            }
        return {k: v.clone() for k, v in self._stats.items()}

    def _loader(self, dataset: EpisodeDataset, shuffle: bool) -> DataLoader:
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=collate_samples,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers and self.num_workers > 0,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        """Shuffled loader over the training split.

        In a single process the order comes from an [`EpochSampler`][fourierpc.data.base.EpochSampler]
        (a function of ``split_seed`` and the epoch) and a run resumed mid-epoch skips the batches it had
        already trained on; under DDP Lightning's ``DistributedSampler`` (seeded per epoch) is used.
        """
        self._require_setup()
        assert self.train_dataset is not None
        trainer = self.trainer
        if trainer is not None and trainer.world_size > 1:
            return self._loader(self.train_dataset, shuffle=True)
        sampler = EpochSampler(len(self.train_dataset), seed=self.split_seed)
        if trainer is not None and isinstance(getattr(trainer, "current_epoch", None), int):
            # Worker processes make the loader draw its first indices as soon as Lightning calls iter() on it,
            # which on a resume happens before Lightning's set_epoch: start from the trainer's epoch already.
            sampler.set_epoch(trainer.current_epoch)
        resume, self._resume = self._resume, None
        num_batches = -(-len(self.train_dataset) // self.batch_size)
        if resume is not None and trainer is not None and resume["epoch"] == trainer.current_epoch:
            if 0 < resume["batches"] < num_batches:
                sampler.skip_once(resume["batches"] * self.batch_size)
        # The skip above makes a mid-epoch resume exact (with or without worker processes); Lightning cannot
        # see that and would warn on every resume that the loader "is not resumable".
        warnings.filterwarnings("ignore", message=r".*checkpoint that ended before the epoch ended.*")
        return DataLoader(
            self.train_dataset,
            batch_size=self.batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            collate_fn=collate_samples,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers and self.num_workers > 0,
            drop_last=False,
        )

    def state_dict(self) -> dict[str, Any]:
        """Training progress within the current epoch (stored in checkpoints for an exact mid-epoch resume)."""
        return {"train_progress": dict(self._progress)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Take the training progress of a checkpoint; the next ``train_dataloader`` resumes from it."""
        progress = state_dict.get("train_progress")
        if progress is not None:
            self._resume = {"epoch": int(progress["epoch"]), "batches": int(progress["batches"])}
            self._progress = dict(self._resume)

    def val_dataloader(self) -> DataLoader | list:
        """Ordered loader over the validation split (an empty list when there is none)."""
        self._require_setup()
        if self.val_dataset is None:
            return []
        return self._loader(self.val_dataset, shuffle=False)

    def augmentation_seed(self, epoch: int, batch: int) -> int:
        """Seed of the training augmentation's random draws for one batch.

        A function of the run's seed (``seed_everything``, else ``split_seed``), the epoch, the batch's index
        within the epoch and the DDP rank only, so a run resumed from any checkpoint draws exactly the
        augmentation noise an uninterrupted run draws, and the augmentation never consumes (or depends on)
        the global RNG that the training step's diffusion noise comes from.

        Args:
            epoch: Training epoch.
            batch: Index of the batch within the epoch (counting from 1).

        Returns:
            A 63-bit seed.
        """
        base = int(os.environ.get("PL_GLOBAL_SEED", self.split_seed))
        rank = int(getattr(self.trainer, "global_rank", 0) or 0) if self.trainer is not None else 0
        text = f"fourierpc-augment:{base}:{epoch}:{batch}:{rank}".encode()
        return (zlib.crc32(text) << 31) ^ zlib.adler32(text)

    def on_after_batch_transfer(self, batch: Any, dataloader_idx: int) -> Any:
        """Apply ``train_transform`` to the batch's observation on the device, while training only.

        The transform runs under a forked RNG seeded with
        [`augmentation_seed`][fourierpc.data.base.BaseDataModule.augmentation_seed] (the global RNG state is
        restored afterwards), so augmented runs resume exactly.
        """
        trainer = self.trainer
        epoch = getattr(trainer, "current_epoch", None)
        if trainer is not None and trainer.training and isinstance(epoch, int):
            if self._progress["epoch"] != epoch:
                self._progress = {"epoch": epoch, "batches": 0}
            self._progress["batches"] += 1
        if (
            self.train_transform is not None
            and trainer is not None
            and trainer.training
            and isinstance(batch, dict)
            and isinstance(batch.get("obs"), Observation)
        ):
            # manual_seed seeds every CUDA device: fork them all so that none keeps the augmentation's state.
            cuda = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
            with torch.random.fork_rng(devices=cuda):
                torch.manual_seed(self.augmentation_seed(self._progress["epoch"], self._progress["batches"]))
                batch = {**batch, "obs": self.train_transform(batch["obs"])}
        return batch

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(cache_dir={Path(self.cache_dir)!s}, horizon={self.horizon}, history={self.history})"
        )
