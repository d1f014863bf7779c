"""One package per data source and simulator: each holds its env, datamodule, demonstrations and experts.

| package | env | datamodule | more |
|---|---|---|---|
| [`precision`][fourierpc.integrations.precision] | `PrecisionEnv` (built in, torch only) | `PrecisionDataModule` | scene, dynamics, ray casting, expert |
| [`maniskill`][fourierpc.integrations.maniskill] | `ManiSkillEnv` | `ManiSkillDataModule` | frames, demos, scripted experts |
| [`robosuite`][fourierpc.integrations.robosuite] | `RobosuiteEnv`, `RoboCasaEnv` | `RoboCasaDataModule` | task catalogue, demos, scripted experts |
| [`robocasa`][fourierpc.integrations.robocasa] | (names the RoboCasa parts of `robosuite`) | | |
| [`real`][fourierpc.integrations.real] | (a robot: see the deployment guide) | `RealRobotDataModule` | format, check, convert, importers |

Integrations import [`fourierpc.data`][fourierpc.data] and [`fourierpc.sim`][fourierpc.sim] (and the model
packages), never the reverse; envs are registered with [`make_env`][fourierpc.sim.make_env] by name only.
The short class names of configs (``class_path: PrecisionDataModule``) resolve here.
"""

from fourierpc.integrations.maniskill import ManiSkillDataModule, ManiSkillEnv
from fourierpc.integrations.precision import PrecisionDataModule, PrecisionEnv
from fourierpc.integrations.real import RealRobotDataModule
from fourierpc.integrations.robosuite import RoboCasaDataModule, RoboCasaEnv, RobosuiteEnv

__all__ = [
    "ManiSkillDataModule",
    "ManiSkillEnv",
    "PrecisionDataModule",
    "PrecisionEnv",
    "RealRobotDataModule",
    "RoboCasaDataModule",
    "RoboCasaEnv",
    "RobosuiteEnv",
]
