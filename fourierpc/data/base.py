"""`BaseDataModule`: the Lightning datamodule every source builds on.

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
from pathlib import Path
from typing import TYPE_CHECKING, Any

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader

from fourierpc.data.dataset import EpisodeDataset, EpochSampler, collate_samples, split_episodes
from fourierpc.data.episode import EpisodeWriter
from fourierpc.data.store import CorruptCacheError, EpisodeCache
from fourierpc.types import Observation

if TYPE_CHECKING:
    from fourierpc.frames import Frame

__all__ = ["BaseDataModule"]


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
        memory_frame: Make the first of the ``history`` frames the episode's first (frames ``0,
            t-history+2 .. t``): a memory of the scene before the robot occluded it. Needs ``history >= 2``;
            linked into the model's ``memory_frame`` by the CLI.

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
        memory_frame: bool = False,
    ) -> None:
        super().__init__()
        if horizon < 1 or history < 1:
            raise ValueError(f"horizon and history must be >= 1, got horizon={horizon}, history={history}")
        if memory_frame and history < 2:
            raise ValueError(f"memory_frame needs history >= 2 (the memory plus the current frame), got {history}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        self.cache_dir = str(cache_dir)
        self.horizon = horizon
        self.history = history
        self.memory_frame = bool(memory_frame)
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
        """Build the cache when it is missing, torn or stamped with other parameters (never reused stale).

        The build holds an inter-process lock (``.<cache name>.lock`` beside the cache folder): a second
        process (another fit started at the same time) says that it waits, waits, then uses the cache the
        first one built instead of building it again.
        """
        if type(self).cache_params is BaseDataModule.cache_params:
            if not EpisodeCache.is_valid(self.cache_dir):
                raise self._no_source_error()
            return
        params = self.cache_params()
        if EpisodeCache.invalid_reason(self.cache_dir, params) is None:
            return
        from lightning.pytorch.utilities import rank_zero_info

        from fourierpc._io import folder_lock

        def on_wait(lock: Path) -> None:
            rank_zero_info(f"Waiting for another process building the episode cache {self.cache_dir} (lock {lock})")

        with folder_lock(self.cache_dir, on_wait) as waited:
            reason = EpisodeCache.invalid_reason(self.cache_dir, params)  # again: it may have been built meanwhile
            if reason is None:
                if waited:
                    rank_zero_info(f"Using the episode cache {self.cache_dir} another process built")
                return
            if Path(self.cache_dir).exists():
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
        kwargs = dict(
            horizon=self.horizon,
            history=self.history,
            max_points=self.max_points,
            seed=self.split_seed,
            memory_frame=self.memory_frame,
        )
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

    def normalization_stats(self, frame: Frame | None = None) -> dict[str, Tensor]:
        """Statistics of the training split.

        Args:
            frame: The policy's coordinate frame. When it moves actions (an end-effector frame that turns
                with the pose), the action range is taken over every training label *as the network sees
                it*: each sample's chunk of ``horizon`` actions expressed in the frame of that sample's
                current pose, so normalised labels stay in ``[-1, 1]``. ``None``: world-frame actions.

        Returns:
            ``{"action_min": [A], "action_max": [A], "proprio_mean": [P], "proprio_std": [P]}`` float32
            tensors (``P`` may be 0; ``proprio_std`` is floored at 1e-6).

        Raises:
            ValueError: If ``frame`` needs a pose the cache does not hold.
        """
        cache = self._require_setup()
        if frame is not None and frame.moves_actions:
            stats = self.normalization_stats()
            low, high = self._framed_action_range(cache, frame)
            return {**stats, "action_min": low, "action_max": high}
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

    def _framed_action_range(self, cache: EpisodeCache, frame: Frame) -> tuple[Tensor, Tensor]:
        """Per-dimension min and max of every training label chunk expressed in ``frame``."""
        field = frame.pose_field or ""
        low = torch.full((cache.action_dim,), float("inf"))
        high = torch.full((cache.action_dim,), float("-inf"))
        steps = np.arange(self.horizon)
        for ep in self.train_episodes:
            pose = cache.vector(ep, field) if field else None
            if field and pose is None:
                raise ValueError(
                    f"{type(frame).__name__} needs the pose field {field!r}, but episode {ep} of the cache at "
                    f"{self.cache_dir} has none (this datamodule does not record it; see docs: Policy, coordinate frames)"
                )
            acts = cache.actions(ep)
            idx = np.minimum(np.arange(len(acts))[:, None] + steps[None, :], len(acts) - 1)
            chunks = frame.actions_to_frame(
                torch.from_numpy(acts[idx]).double(), None if pose is None else torch.from_numpy(pose).double()
            )
            low = torch.minimum(low, chunks.amin(dim=(0, 1)).float())
            high = torch.maximum(high, chunks.amax(dim=(0, 1)).float())
        return low, high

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

        In a single process the order comes from an [`EpochSampler`][fourierpc.data.dataset.EpochSampler]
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
