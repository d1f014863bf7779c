"""ManiSkill3: the env adapter, its frame conversion, demonstrations (motion planning and scripted experts), the datamodule.

* [`ManiSkillEnv`][fourierpc.integrations.maniskill.ManiSkillEnv] (`env.py`): a ManiSkill3 task as a
  fourierpc env, fused point clouds from its cameras.
* `frames.py`: observation conversion shared by the env and the datamodule (clouds, depth, proprio, goals).
* `demos.py` / `experts.py`: demonstrations from ManiSkill's motion-planning solutions and from the
  scripted experts of PokeCube and RollBall, replayed to point clouds.
* [`ManiSkillDataModule`][fourierpc.integrations.maniskill.ManiSkillDataModule] (`datamodule.py`): trajectory
  files to the episode cache.

ManiSkill itself is imported only when an env is built or demonstrations are made.
"""

from fourierpc.integrations.maniskill.datamodule import ManiSkillDataModule, frame_cloud, read_trajectory_index
from fourierpc.integrations.maniskill.demos import (
    SHARD_SIZE,
    demo_path,
    make_maniskill_demos,
    make_maniskill_demos_many,
    record_seeds,
)
from fourierpc.integrations.maniskill.env import ManiSkillEnv
from fourierpc.integrations.maniskill.experts import (
    SCRIPTED_MANISKILL,
    ManiSkillExpert,
    PokeCubeExpert,
    RollBallExpert,
)
from fourierpc.integrations.maniskill.frames import (
    EE_POSE_KEY,
    MANISKILL_GOALS,
    MOTION_PLANNING_TASKS,
    PAPER_TASKS,
    PROPRIO_KEYS,
    TARGET_ACTORS,
    depth_frame,
    ee_pose_from_obs,
    goal_text,
    maniskill_preprocessor,
    pointcloud_frame,
    proprio_from_obs,
    resolve_target_actor,
)

__all__ = [
    "SHARD_SIZE",
    "EE_POSE_KEY",
    "MANISKILL_GOALS",
    "MOTION_PLANNING_TASKS",
    "ManiSkillDataModule",
    "ManiSkillEnv",
    "ManiSkillExpert",
    "PAPER_TASKS",
    "PROPRIO_KEYS",
    "PokeCubeExpert",
    "RollBallExpert",
    "SCRIPTED_MANISKILL",
    "TARGET_ACTORS",
    "demo_path",
    "depth_frame",
    "ee_pose_from_obs",
    "frame_cloud",
    "goal_text",
    "make_maniskill_demos",
    "make_maniskill_demos_many",
    "maniskill_preprocessor",
    "pointcloud_frame",
    "proprio_from_obs",
    "read_trajectory_index",
    "record_seeds",
    "resolve_target_actor",
]
