"""RoboCasa by its own name: the RoboCasa parts of [`fourierpc.integrations.robosuite`][fourierpc.integrations.robosuite].

RoboCasa is robosuite's kitchen suite (same renderer, robots and robomimic file layout), so its env, task
catalogue and datamodule are implemented there; this package names the main ones (the rest:
`fourierpc.integrations.robosuite.tasks`).
"""

from fourierpc.integrations.robosuite.datamodule import RoboCasaDataModule
from fourierpc.integrations.robosuite.env import RoboCasaEnv
from fourierpc.integrations.robosuite.tasks import ROBOCASA_GOALS, ROBOCASA_TASKS, robocasa_goal

__all__ = ["ROBOCASA_GOALS", "ROBOCASA_TASKS", "RoboCasaDataModule", "RoboCasaEnv", "robocasa_goal"]
