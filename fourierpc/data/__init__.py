"""The episode cache and the base datamodule every source builds on.

* [`EpisodeWriter`][fourierpc.data.episode.EpisodeWriter] / [`EpisodeCache`][fourierpc.data.store.EpisodeCache]:
  the preprocessed, compressed, atomically written on-disk cache every datamodule trains from.
* [`BaseDataModule`][fourierpc.data.base.BaseDataModule]: splits, normalisation, sampling and collate
  (the dataset, sampler and collate in [`fourierpc.data.dataset`][fourierpc.data.dataset]).

The source datamodules live with their integrations: `PrecisionDataModule`
([`fourierpc.integrations.precision`][fourierpc.integrations.precision]), `ManiSkillDataModule`
([`fourierpc.integrations.maniskill`][fourierpc.integrations.maniskill]), `RoboCasaDataModule`
([`fourierpc.integrations.robosuite`][fourierpc.integrations.robosuite]) and `RealRobotDataModule`
([`fourierpc.integrations.real`][fourierpc.integrations.real]).
"""

from fourierpc.data.base import BaseDataModule
from fourierpc.data.dataset import EpisodeDataset, collate_samples, split_episodes
from fourierpc.data.episode import Episode, EpisodeWriter, normalize_params
from fourierpc.data.store import CorruptCacheError, EpisodeCache

__all__ = [
    "BaseDataModule",
    "CorruptCacheError",
    "Episode",
    "EpisodeCache",
    "EpisodeDataset",
    "EpisodeWriter",
    "collate_samples",
    "normalize_params",
    "split_episodes",
]
