"""robosuite and RoboCasa adapters: depth from two static cameras and the eye-in-hand camera, fused clouds.

[`RobosuiteEnv`][fourierpc.integrations.robosuite.RobosuiteEnv] renders offscreen z-depth for each camera
(``agentview``, ``sideview`` and ``robot0_eye_in_hand`` by default), flips it from robosuite's OpenGL
image convention to top-row-first, converts it to metres, and unprojects it with the shared
[`PointCloudPreprocessor.from_depth`][fourierpc.geometry.PointCloudPreprocessor] using MuJoCo's
intrinsics and camera-to-world extrinsics (OpenCV axes). [`render_depth`][fourierpc.integrations.robosuite.render_depth]
is the one rendering path used by the adapter and by the RoboCasa replay converter
([`fourierpc.integrations.robosuite.datamodule`][fourierpc.integrations.robosuite.datamodule]), so training and rollouts see the same clouds.

Two CPU-rendering pitfalls are handled here: numba compiling robosuite's functions after a GL context
exists breaks every render of the process, so [`warm_up_numba`][fourierpc.integrations.robosuite.warm_up_numba]
steps a camera-less env once per process before any renderer is made; and renders are checked for
non-finite depth with an error that names the camera.

[`RoboCasaEnv`][fourierpc.integrations.robosuite.RoboCasaEnv] is the same path with RoboCasa's env names, robot
and cameras (``robot0_agentview_left``, ``robot0_agentview_right``, ``robot0_eye_in_hand``); it needs the
``robocasa`` package and its kitchen assets and says so when they are missing.

``fourierpc demos robosuite --env Lift --num 50`` records the scripted experts of
[`fourierpc.integrations.robosuite.experts`][fourierpc.integrations.robosuite] in RoboCasa's robomimic HDF5 layout
([`record_robosuite_demos`][fourierpc.integrations.robosuite.record_robosuite_demos]) and builds the episode cache
with [`RoboCasaDataModule`][fourierpc.integrations.robosuite.RoboCasaDataModule] (replay to depth included).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.robosuite.tasks import (
    PROPRIO_KEYS,
    ROBOCASA_CAMERAS,
    ROBOCASA_PROPRIO_KEYS,
    ROBOSUITE_CAMERAS,
    ROBOSUITE_GOALS,
    import_robocasa,
    robocasa_goal,
    robocasa_preprocessor,
)
from fourierpc.types import Observation

__all__ = [
    "RoboCasaEnv",
    "RobosuiteEnv",
    "base_pose",
    "make_robosuite",
    "render_depth",
    "seed_robosuite",
    "warm_up_numba",
]


_WARMED: set[str] = set()  # per-process record of numba warm-ups (each process warms itself)


def make_robosuite(env_name: str, cameras: bool, **kwargs: Any) -> Any:
    """``robosuite.make`` with the settings the adapter and the converter share.

    Args:
        env_name: robosuite (or RoboCasa, once imported) env name.
        cameras: Make an offscreen renderer (``False``: physics only, e.g. for experts and warm-up).
        **kwargs: More ``robosuite.make`` arguments (override the defaults).

    Returns:
        The robosuite env.
    """
    import robosuite

    options: dict[str, Any] = dict(
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=cameras,
        use_camera_obs=False,
        reward_shaping=False,
        control_freq=20,
        ignore_done=True,
    )
    options.update(kwargs)
    return robosuite.make(env_name, **options)


def seed_robosuite(env: Any, seed: int) -> None:
    """Seed the next ``env.reset()`` of a robosuite (or RoboCasa) env.

    robosuite 1.5 draws object placements and the robot's initial joint noise from ``env.rng`` (a numpy
    ``Generator`` made once at construction), not from numpy's global generator, and its placement samplers
    keep a reference to that generator. This replaces ``env.rng`` and the generator of every placement
    sampler, and also seeds numpy's global generator for code that still uses it.

    Args:
        env: A robosuite env (``robosuite.make`` result).
        seed: Episode seed.
    """
    rng = np.random.default_rng(int(seed))
    np.random.seed(int(seed) % (2**32))
    env.rng = rng
    stack = [getattr(env, "placement_initializer", None)]
    while stack:
        sampler = stack.pop()
        if sampler is None:
            continue
        if hasattr(sampler, "rng"):
            sampler.rng = rng
        stack.extend(getattr(sampler, "samplers", {}).values())


def warm_up_numba(env_name: str = "Lift", **kwargs: Any) -> None:
    """Step a camera-less env once so numba compiles robosuite's functions before any GL context exists.

    Cold numba compilation after a renderer exists breaks every render of that process (NaN depth,
    garbage images). Runs once per process and env name.

    Args:
        env_name: Env to step.
        **kwargs: ``robosuite.make`` arguments (robots, controller, ...).
    """
    if env_name in _WARMED or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    env = make_robosuite(env_name, cameras=False, **kwargs)
    try:
        env.reset()
        low, _ = env.action_spec
        env.step(np.zeros_like(low))
    finally:
        env.close()
    _WARMED.add(env_name)


def render_depth(
    sim: Any, cameras: Sequence[str], height: int = 128, width: int = 128
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render z-depth, intrinsics and camera-to-world extrinsics of ``cameras``.

    Depth is flipped from robosuite's OpenGL convention (bottom row first) to image convention (top row
    first) and converted to metres, so that ``depth_to_points`` with the returned matrices gives world
    points.

    Args:
        sim: robosuite's ``MjSim`` (with an offscreen render context).
        cameras: Camera names.
        height: Image height.
        width: Image width.

    Returns:
        ``(depth [V, H, W] float32 metres, K [V, 3, 3], cam2world [V, 4, 4] (OpenCV axes))``.

    Raises:
        RuntimeError: If a render holds non-finite depth (typically the cold numba cache problem).
    """
    from robosuite.utils import camera_utils

    depths, ks, ts = [], [], []
    for cam in cameras:
        _, raw = sim.render(width=width, height=height, camera_name=cam, depth=True)
        metres = camera_utils.get_real_depth_map(sim, raw)[::-1].astype(np.float32)
        if not np.all(np.isfinite(metres)):
            raise RuntimeError(
                f"render_depth: camera {cam!r} returned non-finite depth; call warm_up_numba() before creating "
                "the renderer (or set NUMBA_DISABLE_JIT=1)"
            )
        depths.append(np.ascontiguousarray(metres.reshape(height, width)))
        ks.append(camera_utils.get_camera_intrinsic_matrix(sim, cam, height, width))
        ts.append(camera_utils.get_camera_extrinsic_matrix(sim, cam))
    return np.stack(depths), np.stack(ks).astype(np.float32), np.stack(ts).astype(np.float32)


def _proprio(obs: dict[str, Any], keys: Sequence[str]) -> np.ndarray:
    missing = [k for k in keys if k not in obs]
    if missing:
        raise KeyError(f"robosuite observation lacks {missing} (has {sorted(obs)})")
    if not keys:  # no proprioception (the paper's policies see none)
        return np.zeros(0, dtype=np.float32)
    return np.concatenate([np.asarray(obs[k], dtype=np.float32).reshape(-1) for k in keys])


def base_pose(env: Any) -> np.ndarray:
    """The first robot's base pose ``[x, y, z, qw, qx, qy, qz]`` float32 (world frame), read from the simulation.

    Works for fixed and mobile bases alike (the pose of the robot model's root body); it places a
    [`BaseFrame`][fourierpc.frames.BaseFrame].

    Args:
        env: A robosuite (or RoboCasa) environment.

    Returns:
        The pose, position in metres and MuJoCo's scalar-first quaternion.
    """
    root = env.robots[0].robot_model.root_body
    pos = np.asarray(env.sim.data.get_body_xpos(root), dtype=np.float32)
    quat = np.asarray(env.sim.data.get_body_xquat(root), dtype=np.float32)
    return np.concatenate([pos, quat])


class RobosuiteEnv:
    """A robosuite task with point clouds fused from depth cameras.

    Args:
        env_name: robosuite env name (``Lift``, ``Door``, ``NutAssemblySquare``, ...).
        robots: Robot name(s).
        cameras: Depth cameras fused into the cloud.
        camera_size: Square render size in pixels.
        preprocessor: Point-cloud preprocessing (default [`robocasa_preprocessor`][fourierpc.integrations.robosuite.tasks.robocasa_preprocessor]).
        max_episode_steps: Truncation limit.
        proprio_keys: Observation keys concatenated into ``proprio``; ``[]``: none (``obs.proprio`` is ``None``).
        action_dims: Keep only the first ``action_dims`` action entries given to ``step`` (others are
            zero); ``None`` uses the env's full action.
        goal: Goal text (default: [`ROBOSUITE_GOALS`][fourierpc.integrations.robosuite.tasks.ROBOSUITE_GOALS] or the
            episode's ``ep_meta["lang"]``).
        env_kwargs: More ``robosuite.make`` arguments.
    """

    name = "robosuite"

    def __init__(
        self,
        env_name: str = "Lift",
        robots: str | Sequence[str] = "Panda",
        cameras: Sequence[str] = ROBOSUITE_CAMERAS,
        camera_size: int = 128,
        preprocessor: PointCloudPreprocessor | None = None,
        max_episode_steps: int = 200,
        proprio_keys: Sequence[str] = PROPRIO_KEYS,
        action_dims: int | None = None,
        goal: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        try:
            import robosuite  # noqa: F401
        except ImportError as err:
            raise ImportError(f"RobosuiteEnv needs robosuite: pip install 'fourierpc[robosuite]' ({err})") from err
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.task = env_name
        self.env_name = env_name
        self.cameras = tuple(cameras)
        self.camera_size = int(camera_size)
        self.preprocessor = preprocessor if preprocessor is not None else robocasa_preprocessor()
        self.max_episode_steps = int(max_episode_steps)
        self.proprio_keys = tuple(proprio_keys)
        self._goal_override = goal
        kwargs = dict(robots=robots, horizon=self.max_episode_steps, **(env_kwargs or {}))
        warm_up_numba(env_name, **kwargs)
        self._env = make_robosuite(env_name, cameras=True, **kwargs)
        low, _ = self._env.action_spec
        self.env_action_dim = int(low.shape[0])
        self.action_dim = int(action_dims) if action_dims is not None else self.env_action_dim
        obs = self._env.reset()
        self.proprio_dim = int(_proprio(obs, self.proprio_keys).shape[0])
        self.goal = self._episode_goal()
        self._generator = torch.Generator()
        self._elapsed = 0

    def _episode_goal(self) -> str:
        if self._goal_override is not None:
            return self._goal_override
        meta = self._env.get_ep_meta() if hasattr(self._env, "get_ep_meta") else {}
        return str(meta.get("lang") or ROBOSUITE_GOALS.get(self.env_name, f"Solve {self.env_name}."))

    def depth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render the current depth, intrinsics and extrinsics of the adapter's cameras."""
        return render_depth(self._env.sim, self.cameras, self.camera_size, self.camera_size)

    def _observation(self, obs: dict[str, Any]) -> Observation:
        depth, k, t = self.depth()
        cloud = self.preprocessor.from_depth(
            torch.from_numpy(depth), torch.from_numpy(k), torch.from_numpy(t), generator=self._generator
        )
        proprio = torch.from_numpy(_proprio(obs, self.proprio_keys))[None] if self.proprio_keys else None
        pose = torch.from_numpy(base_pose(self._env))[None]
        return Observation(points=cloud[None], proprio=proprio, base_pose=pose)

    def reset(self, seed: int | None = None) -> Observation:
        """Start an episode (placements and robot noise seeded with [`seed_robosuite`][fourierpc.integrations.robosuite.env.seed_robosuite]).

        Args:
            seed: Episode seed, or ``None`` for a fresh one.

        Returns:
            The first observation.
        """
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] % (2**31))
        seed_robosuite(self._env, int(seed))
        self._generator.manual_seed(int(seed))
        obs = self._env.reset()
        self.goal = self._episode_goal()
        self._elapsed = 0
        return self._observation(obs)

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Apply one action.

        Args:
            action: ``[action_dim]`` raw action.

        Returns:
            ``(observation, reward, terminated, truncated, info)`` with ``info["success"]``.
        """
        act = np.asarray(action, dtype=np.float64).reshape(-1)
        if act.shape[0] != self.action_dim:
            raise ValueError(
                f"{type(self).__name__}.step: action must have {self.action_dim} values, got {act.shape[0]}"
            )
        full = np.zeros(self.env_action_dim)
        full[: self.action_dim] = act
        obs, reward, _, info = self._env.step(full)
        self._elapsed += 1
        success = bool(self._env._check_success())
        info = dict(info)
        info["success"] = success
        return self._observation(obs), float(reward), success, self._elapsed >= self.max_episode_steps, info

    @property
    def env(self) -> Any:
        """The wrapped robosuite env (privileged state, for experts)."""
        return self._env

    def close(self) -> None:
        """Close the robosuite env and its renderer."""
        self._env.close()


class RoboCasaEnv(RobosuiteEnv):
    """A RoboCasa kitchen task through the robosuite path (needs ``robocasa`` and its assets).

    Args:
        env_name: RoboCasa task (``TurnOnStove``, ``CoffeeSetupMug``, ...).
        robots: RoboCasa's mobile manipulator.
        cameras: Depth cameras (RoboCasa's two agent-view cameras and the eye-in-hand camera).
        camera_size: Square render size.
        preprocessor: Point-cloud preprocessing (default [`robocasa_preprocessor`][fourierpc.integrations.robosuite.tasks.robocasa_preprocessor]).
        max_episode_steps: Truncation limit.
        action_dims: Policy action size; the paper uses RoboCasa's first 7 entries (eef position,
            rotation, gripper), the base entries stay zero.
        goal: Goal text (default: see ``goal_source``).
        env_kwargs: More ``robosuite.make`` arguments (layout and style ids, ...).
        proprio_keys: Observation keys concatenated into ``proprio`` (RoboCasa's base-relative ones by
            default; ``[]``: none, as the paper's policies).
        goal_source: Without ``goal``: ``"paper"`` (the paper's table text, the episode's own for the tasks
            whose goal varies) or ``"episode"`` (``ep_meta["lang"]``); see
            [`robocasa_goal`][fourierpc.integrations.robosuite.tasks.robocasa_goal]. Match the training data's.
    """

    name = "robocasa"

    def __init__(
        self,
        env_name: str = "TurnOnStove",
        robots: str | Sequence[str] = "PandaOmron",
        cameras: Sequence[str] = ROBOCASA_CAMERAS,
        camera_size: int = 128,
        preprocessor: PointCloudPreprocessor | None = None,
        max_episode_steps: int = 500,
        action_dims: int | None = 7,
        goal: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        proprio_keys: Sequence[str] = ROBOCASA_PROPRIO_KEYS,
        goal_source: str = "paper",
    ) -> None:
        import_robocasa()
        if goal_source not in ("paper", "episode"):
            raise ValueError(f"RoboCasaEnv: goal_source must be 'paper' or 'episode', got {goal_source!r}")
        self.goal_source = goal_source
        super().__init__(
            env_name=env_name,
            robots=robots,
            cameras=cameras,
            camera_size=camera_size,
            preprocessor=preprocessor,
            max_episode_steps=max_episode_steps,
            proprio_keys=proprio_keys,
            action_dims=action_dims,
            goal=goal,
            env_kwargs=env_kwargs,
        )

    def _episode_goal(self) -> str:
        if self._goal_override is not None:
            return self._goal_override
        meta = self._env.get_ep_meta() if hasattr(self._env, "get_ep_meta") else {}
        return robocasa_goal(self.env_name, meta.get("lang"), self.goal_source)
