"""Real-robot recordings: the ``fourierpc-real-v1`` format, its checks and converter, imported formats, the datamodule.

* `format.py`: [`EpisodeSource`][fourierpc.integrations.real.EpisodeSource] and the two on-disk layouts (frame folders, HDF5
  episodes); `writer.py`: the HDF5 episode writer.
* `preprocess.py`: depth to clouds with the paper's real-robot settings.
* `check.py`: the checks of one episode, each problem a [`Problem`][fourierpc.integrations.real.Problem].
* `recording.py`: [`open_recording`][fourierpc.integrations.real.open_recording] and [`check_recording`][fourierpc.integrations.real.check_recording]
  (what ``fourierpc data check`` prints), whatever the format.
* `convert.py`: frame folders to HDF5 episodes, written atomically.
* [`fourierpc.integrations.real.imports`][fourierpc.integrations.real.imports]: ROS bags, DP3 zarr, LeRobot v3.
* [`RealRobotDataModule`][fourierpc.integrations.real.RealRobotDataModule] (`datamodule.py`).
"""

from fourierpc.integrations.real.check import CheckRefused, Problem, check_clouds, check_episode
from fourierpc.integrations.real.convert import convert_folder
from fourierpc.integrations.real.datamodule import RealRobotDataModule
from fourierpc.integrations.real.format import (
    REAL_FORMAT,
    EpisodeSource,
    FolderEpisode,
    H5Episode,
    RecordingError,
    output_outside,
)
from fourierpc.integrations.real.preprocess import PREPROCESS_DEFAULTS, default_preprocessor, preprocess_frame
from fourierpc.integrations.real.recording import check_recording, open_recording
from fourierpc.integrations.real.writer import write_h5_episode

__all__ = [
    "CheckRefused",
    "EpisodeSource",
    "FolderEpisode",
    "H5Episode",
    "PREPROCESS_DEFAULTS",
    "Problem",
    "REAL_FORMAT",
    "RealRobotDataModule",
    "RecordingError",
    "check_clouds",
    "check_episode",
    "check_recording",
    "convert_folder",
    "default_preprocessor",
    "open_recording",
    "output_outside",
    "preprocess_frame",
    "write_h5_episode",
]
