"""robosuite and RoboCasa (robosuite's kitchen suite): envs, scripted experts, demonstrations, the datamodule.

* `tasks.py`: the task catalogue (cameras, goal texts, task lists, proprio keys) and the preprocessing.
* [`RobosuiteEnv`][fourierpc.integrations.robosuite.RobosuiteEnv] / [`RoboCasaEnv`][fourierpc.integrations.robosuite.RoboCasaEnv]
  (`env.py`): offscreen z-depth from the static and eye-in-hand cameras, unprojected into one cloud.
* `experts.py` / `demos.py`: scripted experts recorded in RoboCasa's robomimic HDF5 layout.
* [`RoboCasaDataModule`][fourierpc.integrations.robosuite.RoboCasaDataModule] (`datamodule.py`): robomimic
  HDF5 demonstrations (RoboCasa's or robosuite's), replayed to depth where they have none.

RoboCasa shares robosuite's rendering, robot and file layout, so both live here;
[`fourierpc.integrations.robocasa`][fourierpc.integrations.robocasa] names the RoboCasa parts.
"""

from fourierpc.integrations.robosuite.datamodule import (
    RoboCasaDataModule,
    demo_names,
    has_depth,
    read_env_args,
    replay_to_depth,
)
from fourierpc.integrations.robosuite.demos import LOW_DIM_KEYS, record_robosuite_demos
from fourierpc.integrations.robosuite.env import (
    RoboCasaEnv,
    RobosuiteEnv,
    make_robosuite,
    render_depth,
    seed_robosuite,
    warm_up_numba,
)
from fourierpc.integrations.robosuite.experts import (
    SCRIPTED_ROBOSUITE,
    DoorExpert,
    LiftExpert,
    NutAssemblySquareExpert,
    RobosuiteExpert,
)
from fourierpc.integrations.robosuite.tasks import (
    PROPRIO_KEYS,
    ROBOCASA_ABLATION_TASKS,
    ROBOCASA_CAMERAS,
    ROBOCASA_DYNAMIC_GOALS,
    ROBOCASA_GOALS,
    ROBOCASA_PROPRIO_KEYS,
    ROBOCASA_TASKS,
    ROBOSUITE_CAMERAS,
    ROBOSUITE_GOALS,
    import_robocasa,
    robocasa_goal,
    robocasa_preprocessor,
)

__all__ = [
    "DoorExpert",
    "LOW_DIM_KEYS",
    "LiftExpert",
    "NutAssemblySquareExpert",
    "PROPRIO_KEYS",
    "ROBOCASA_ABLATION_TASKS",
    "ROBOCASA_CAMERAS",
    "ROBOCASA_DYNAMIC_GOALS",
    "ROBOCASA_GOALS",
    "ROBOCASA_PROPRIO_KEYS",
    "ROBOCASA_TASKS",
    "ROBOSUITE_CAMERAS",
    "ROBOSUITE_GOALS",
    "RoboCasaDataModule",
    "RoboCasaEnv",
    "RobosuiteEnv",
    "RobosuiteExpert",
    "SCRIPTED_ROBOSUITE",
    "demo_names",
    "has_depth",
    "import_robocasa",
    "make_robosuite",
    "read_env_args",
    "record_robosuite_demos",
    "render_depth",
    "replay_to_depth",
    "robocasa_goal",
    "robocasa_preprocessor",
    "seed_robosuite",
    "warm_up_numba",
]
