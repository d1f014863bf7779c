"""The episode cache and the base datamodule every source builds on.

* [`EpisodeWriter`][fourierpc.data.episode.EpisodeWriter] / [`EpisodeCache`][fourierpc.data.store.EpisodeCache]:
  the preprocessed, compressed, atomically written on-disk cache every datamodule trains from.
* [`BaseDataModule`][fourierpc.data.base.BaseDataModule]: splits, normalisation, sampling and collate
  (the dataset, sampler and collate in [`fourierpc.data.dataset`][fourierpc.data.dataset]).

The source datamodules live with their integrations: `PrecisionDataModule`
([`fourierpc.integrations.precision`][fourierpc.integrations.precision]), `ManiSkillDataModule`
([`fourierpc.integrations.maniskill`][fourierpc.integrations.maniskill]), `RoboCasaDataModule`
([`fourierpc.integrations.robosuite`][fourierpc.integrations.robosuite]) and `RealRobotDataModule`
([`fourierpc.integrations.real`][fourierpc.integrations.real]). Their old names here
(``fourierpc.data.PrecisionDataModule``) still resolve, with a deprecation warning, until fourierpc 0.3.
"""

from typing import Any

from fourierpc._deprecated import moved_attribute
from fourierpc.data.base import BaseDataModule
from fourierpc.data.dataset import EpisodeDataset, collate_samples, split_episodes
from fourierpc.data.episode import Episode, EpisodeWriter, normalize_params
from fourierpc.data.store import CorruptCacheError, EpisodeCache

_MOVED = {
    "PrecisionDataModule": "fourierpc.integrations.precision",
    "ManiSkillDataModule": "fourierpc.integrations.maniskill",
    "RoboCasaDataModule": "fourierpc.integrations.robosuite",
    "RealRobotDataModule": "fourierpc.integrations.real",
    "Problem": "fourierpc.integrations.real",
    "RecordingError": "fourierpc.integrations.real",
    "check_recording": "fourierpc.integrations.real",
    "convert_folder": "fourierpc.integrations.real",
    "open_recording": "fourierpc.integrations.real",
}


def __getattr__(name: str) -> Any:
    """The names that moved to ``fourierpc.integrations`` (deprecated here)."""
    if name in _MOVED:
        return moved_attribute(__name__, name, _MOVED[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
