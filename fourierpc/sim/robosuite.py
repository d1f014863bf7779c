"""robosuite and RoboCasa adapters: depth from two static cameras and the eye-in-hand camera, fused clouds.

[`RobosuiteEnv`][fourierpc.sim.robosuite.RobosuiteEnv] renders offscreen z-depth for each camera
(``agentview``, ``sideview`` and ``robot0_eye_in_hand`` by default), flips it from robosuite's OpenGL
image convention to top-row-first, converts it to metres, and unprojects it with the shared
[`PointCloudPreprocessor.from_depth`][fourierpc.geometry.PointCloudPreprocessor] using MuJoCo's
intrinsics and camera-to-world extrinsics (OpenCV axes). [`render_depth`][fourierpc.sim.robosuite.render_depth]
is the one rendering path used by the adapter and by the RoboCasa replay converter
([`fourierpc.data.robocasa`][fourierpc.data.robocasa]), so training and rollouts see the same clouds.

Two CPU-rendering pitfalls are handled here: numba compiling robosuite's functions after a GL context
exists breaks every render of the process, so [`warm_up_numba`][fourierpc.sim.robosuite.warm_up_numba]
steps a camera-less env once per process before any renderer is made; and renders are checked for
non-finite depth with an error that names the camera.

[`RoboCasaEnv`][fourierpc.sim.robosuite.RoboCasaEnv] is the same path with RoboCasa's env names, robot
and cameras (``robot0_agentview_left``, ``robot0_agentview_right``, ``robot0_eye_in_hand``); it needs the
``robocasa`` package and its kitchen assets and says so when they are missing.

``fourierpc demos robosuite --env Lift --num 50`` records the scripted experts of
[`fourierpc.sim.experts`][fourierpc.sim.experts] in RoboCasa's robomimic HDF5 layout
([`record_robosuite_demos`][fourierpc.sim.robosuite.record_robosuite_demos]) and builds the episode cache
with [`RoboCasaDataModule`][fourierpc.data.robocasa.RoboCasaDataModule] (replay to depth included).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fourierpc._io import atomic_path
from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.types import Observation

__all__ = [
    "ROBOCASA_ABLATION_TASKS",
    "ROBOCASA_CAMERAS",
    "ROBOCASA_DYNAMIC_GOALS",
    "ROBOCASA_GOALS",
    "ROBOCASA_TASKS",
    "robocasa_goal",
    "ROBOSUITE_CAMERAS",
    "ROBOSUITE_GOALS",
    "RoboCasaEnv",
    "RobosuiteEnv",
    "import_robocasa",
    "make_robosuite",
    "record_robosuite_demos",
    "render_depth",
    "robocasa_preprocessor",
    "robosuite_demos_main",
    "seed_robosuite",
    "warm_up_numba",
]

ROBOSUITE_CAMERAS = ("agentview", "sideview", "robot0_eye_in_hand")
"""Two static cameras and the eye-in-hand camera of robosuite's single-arm tasks."""

ROBOCASA_CAMERAS = ("robot0_agentview_left", "robot0_agentview_right", "robot0_eye_in_hand")
"""RoboCasa's two agent-view cameras and the eye-in-hand camera."""

ROBOSUITE_GOALS: dict[str, str] = {
    "Lift": "Lift the cube.",
    "Door": "Open the door.",
    "NutAssemblySquare": "Put the square nut on the square peg.",
    "NutAssemblyRound": "Put the round nut on the round peg.",
    "Stack": "Stack the red cube on the green cube.",
    "PickPlaceCan": "Put the can into its bin.",
    "ToolHang": "Hang the tool on the stand.",
    "Wipe": "Wipe the table.",
}
"""Goal texts of robosuite tasks (RoboCasa episodes carry their own in ``ep_meta["lang"]``)."""

ROBOCASA_GOALS: dict[str, str] = {
    "CoffeeServeMug": "Remove the mug from the holder and place it on the counter.",
    "CoffeeSetupMug": "Place the mug into the coffee machine's mug holder.",
    "CoffeePressButton": "Press the button to pour coffee into the mug.",
    "TurnOnMicrowave": "Start the microwave by pressing the start button.",
    "TurnOffMicrowave": "Stop the microwave by pressing the stop button.",
    "TurnOnSinkFaucet": "Turn on the sink faucet to start water flow.",
    "TurnOffSinkFaucet": "Turn off the sink faucet to stop water flow.",
    "TurnSinkSpout": "Rotate the sink spout.",
    "TurnOnStove": "Turn on a specific stove burner by twisting its knob.",
    "TurnOffStove": "Turn off a specific stove burner by twisting its knob.",
    "OpenDrawer": "Open a drawer.",
    "CloseDrawer": "Close a drawer.",
    "OpenSingleDoor": "Open a microwave door or a cabinet with a single door.",
    "CloseSingleDoor": "Close a microwave door or a cabinet with a single door.",
    "OpenDoubleDoor": "Open a cabinet with two opposite-facing doors.",
    "CloseDoubleDoor": "Close a cabinet with two opposite-facing doors.",
}
"""Goal texts of the paper's 16 RoboCasa tasks (appendix table "RoboCasa evaluation tasks")."""

ROBOCASA_TASKS = tuple(ROBOCASA_GOALS)
"""The paper's 16 RoboCasa atomic tasks (all but the 8 pick-and-place tasks and NavigateKitchen)."""

ROBOCASA_ABLATION_TASKS = (
    "CoffeePressButton",
    "TurnOnMicrowave",
    "TurnOffMicrowave",
    "TurnOnSinkFaucet",
    "TurnOffSinkFaucet",
    "TurnSinkSpout",
    "TurnOnStove",
    "TurnOffStove",
)
"""The 8-task subset of the paper's ablations (the Pressing Buttons, Turning Levers and Twisting Knobs groups)."""

ROBOCASA_DYNAMIC_GOALS = frozenset({"TurnSinkSpout", "TurnOnStove", "TurnOffStove"})
"""Tasks whose goal varies per episode (the paper notes it): their text comes from the episode's ``ep_meta``."""


def robocasa_goal(task: str, episode_lang: str | None = None, source: str = "paper") -> str:
    """The goal text of a RoboCasa episode.

    Args:
        task: RoboCasa task name.
        episode_lang: The episode's own text (``ep_meta["lang"]``), if any.
        source: ``"paper"``: the paper's table text, except for the tasks in ``ROBOCASA_DYNAMIC_GOALS``
            (which burner, which direction), which keep the episode's text; ``"episode"``: the episode's
            text wherever it has one.

    Returns:
        The text.

    Raises:
        ValueError: If ``source`` is unknown.
    """
    if source not in ("paper", "episode"):
        raise ValueError(f"robocasa_goal: source must be 'paper' or 'episode', got {source!r}")
    if source == "paper" and task in ROBOCASA_GOALS and not (task in ROBOCASA_DYNAMIC_GOALS and episode_lang):
        return ROBOCASA_GOALS[task]
    return str(episode_lang or ROBOCASA_GOALS.get(task) or ROBOSUITE_GOALS.get(task, f"Solve {task}."))


PROPRIO_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
"""robosuite observation keys concatenated into ``Observation.proprio`` (3 + 4 + 2 = 9)."""

ROBOCASA_PROPRIO_KEYS = ("robot0_base_to_eef_pos", "robot0_base_to_eef_quat", "robot0_gripper_qpos")
"""RoboCasa's proprioception keys (end effector relative to the mobile base)."""

_WARMED: set[str] = set()  # per-process record of numba warm-ups (each process warms itself)


def robocasa_preprocessor(**overrides: Any) -> PointCloudPreprocessor:
    """The paper's RoboCasa preprocessing (10 m max depth, 32768 random points, 1 cm voxels, no crop, no table removal).

    Nothing is cropped, as in the paper: every point within 10 m of depth reaches the policy (the episode
    cache stores coordinates to 0.1 mm over +-214 km, so its format cuts nothing off either).

    Args:
        **overrides: Constructor arguments of ``PointCloudPreprocessor`` to change.

    Returns:
        The preprocessor.
    """
    params: dict[str, Any] = dict(
        max_depth=10.0,
        table_height=None,
        num_random=32768,
        voxel_size=0.01,
        allow_empty=True,
    )
    params.update(overrides)
    return PointCloudPreprocessor(**params)


def import_robocasa() -> Any:
    """Import ``robocasa`` (registers its kitchen envs with robosuite).

    Returns:
        The module.

    Raises:
        ImportError: With the install steps, when RoboCasa is not installed.
    """
    try:
        import robocasa  # type: ignore[import-not-found]
    except ImportError as err:
        raise ImportError(
            "RoboCasa is not installed: it is not on PyPI, and its kitchen assets (about 10 GB) come from "
            "its own file host. Install it from its repository (`pip install -e robocasa` and "
            "`python robocasa/scripts/download_kitchen_assets.py`), or use the robosuite tasks "
            f"(make_env('robosuite', env_name='Lift')) ({err})"
        ) from err
    return robocasa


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


class RobosuiteEnv:
    """A robosuite task with point clouds fused from depth cameras.

    Args:
        env_name: robosuite env name (``Lift``, ``Door``, ``NutAssemblySquare``, ...).
        robots: Robot name(s).
        cameras: Depth cameras fused into the cloud.
        camera_size: Square render size in pixels.
        preprocessor: Point-cloud preprocessing (default [`robocasa_preprocessor`][fourierpc.sim.robosuite.robocasa_preprocessor]).
        max_episode_steps: Truncation limit.
        proprio_keys: Observation keys concatenated into ``proprio``; ``[]``: none (``obs.proprio`` is ``None``).
        action_dims: Keep only the first ``action_dims`` action entries given to ``step`` (others are
            zero); ``None`` uses the env's full action.
        goal: Goal text (default: [`ROBOSUITE_GOALS`][fourierpc.sim.robosuite.ROBOSUITE_GOALS] or the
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
        return Observation(points=cloud[None], proprio=proprio)

    def reset(self, seed: int | None = None) -> Observation:
        """Start an episode (placements and robot noise seeded with [`seed_robosuite`][fourierpc.sim.robosuite.seed_robosuite]).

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
        preprocessor: Point-cloud preprocessing (default [`robocasa_preprocessor`][fourierpc.sim.robosuite.robocasa_preprocessor]).
        max_episode_steps: Truncation limit.
        action_dims: Policy action size; the paper uses RoboCasa's first 7 entries (eef position,
            rotation, gripper), the base entries stay zero.
        goal: Goal text (default: see ``goal_source``).
        env_kwargs: More ``robosuite.make`` arguments (layout and style ids, ...).
        proprio_keys: Observation keys concatenated into ``proprio`` (RoboCasa's base-relative ones by
            default; ``[]``: none, as the paper's policies).
        goal_source: Without ``goal``: ``"paper"`` (the paper's table text, the episode's own for the tasks
            whose goal varies) or ``"episode"`` (``ep_meta["lang"]``); see
            [`robocasa_goal`][fourierpc.sim.robosuite.robocasa_goal]. Match the training data's.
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


# ------------------------------------------------------------------------------------------------
# Scripted demos in RoboCasa's robomimic layout
# ------------------------------------------------------------------------------------------------

LOW_DIM_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "object-state")


def record_robosuite_demos(
    env_name: str,
    num: int,
    path: str | os.PathLike[str],
    seed: int = 0,
    max_steps: int = 250,
    hold_steps: int = 5,
    max_attempts: int | None = None,
) -> dict[str, Any]:
    """Record ``num`` successful scripted demos in RoboCasa's robomimic HDF5 layout.

    Layout: ``data.attrs["env_args"]`` (JSON: ``env_name``, ``type`` 1, ``env_version``, ``env_kwargs``),
    ``data.attrs["total"]``; per demo ``data/demo_N/{actions, states, rewards, dones, obs/<low-dim keys>}``
    with attributes ``model_file`` (MJCF XML), ``ep_meta`` (JSON with ``lang``, the goal text) and
    ``num_samples``; ``mask/train`` and ``mask/valid`` list the demo names. ``states[t]`` is the flattened
    MuJoCo state before ``actions[t]``. Written to a temporary file and renamed.

    Args:
        env_name: A task in [`SCRIPTED_ROBOSUITE`][fourierpc.sim.experts.SCRIPTED_ROBOSUITE].
        num: Successful demos wanted.
        path: Output ``.hdf5`` path.
        seed: First seed (one per attempt).
        max_steps: Step limit per attempt.
        hold_steps: Steps recorded after the first success.
        max_attempts: Give up after this many (default ``5 * num``).

    Returns:
        ``{"successes", "attempts", "success_rate", "path"}``.

    Raises:
        KeyError: If the task has no scripted expert.
        RuntimeError: If fewer than ``num`` attempts succeed.
    """
    import h5py
    import robosuite

    from fourierpc.sim.experts import SCRIPTED_ROBOSUITE

    if env_name not in SCRIPTED_ROBOSUITE:
        raise KeyError(f"no scripted robosuite expert for {env_name!r} (have: {sorted(SCRIPTED_ROBOSUITE)})")
    env_kwargs: dict[str, Any] = dict(robots=["Panda"], control_freq=20, reward_shaping=False, ignore_done=True)
    env = make_robosuite(env_name, cameras=False, **env_kwargs)
    expert = SCRIPTED_ROBOSUITE[env_name]()
    goal = ROBOSUITE_GOALS.get(env_name, f"Solve {env_name}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    max_attempts = max_attempts if max_attempts is not None else 5 * num
    successes = attempts = 0
    try:
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                data = f.create_group("data")
                total = 0
                while successes < num and attempts < max_attempts:
                    seed_robosuite(env, seed + attempts)
                    attempts += 1
                    obs = env.reset()
                    expert.reset(env)
                    xml = env.sim.model.get_xml()
                    states, actions, rewards, low_dim = [], [], [], {k: [] for k in LOW_DIM_KEYS if k in obs}
                    first_success = None
                    for t in range(max_steps):
                        states.append(np.asarray(env.sim.get_state().flatten(), dtype=np.float64))
                        for k in low_dim:
                            low_dim[k].append(np.asarray(obs[k], dtype=np.float64))
                        action = expert.act(env)
                        obs, reward, _, _ = env.step(action)
                        actions.append(action)
                        rewards.append(float(reward))
                        if first_success is None and env._check_success():
                            first_success = t
                        if first_success is not None and t >= first_success + hold_steps:
                            break
                    if first_success is None:
                        continue
                    n = len(actions)
                    demo = data.create_group(f"demo_{successes}")
                    demo.create_dataset("actions", data=np.asarray(actions, dtype=np.float64))
                    demo.create_dataset("states", data=np.asarray(states))
                    demo.create_dataset("rewards", data=np.asarray(rewards))
                    dones = np.zeros(n, dtype=np.int64)
                    dones[-1] = 1
                    demo.create_dataset("dones", data=dones)
                    for k, v in low_dim.items():
                        demo.create_dataset(f"obs/{k}", data=np.asarray(v))
                    demo.attrs["model_file"] = xml
                    demo.attrs["ep_meta"] = json.dumps({"lang": goal, "seed": seed + attempts - 1})
                    demo.attrs["num_samples"] = n
                    total += n
                    successes += 1
                names = [f"demo_{i}" for i in range(successes)]
                n_valid = max(1, successes // 10) if successes > 1 else 0
                f.create_dataset("mask/train", data=np.array(names[n_valid:], dtype="S"))
                f.create_dataset("mask/valid", data=np.array(names[:n_valid], dtype="S"))
                data.attrs["total"] = total
                data.attrs["env_args"] = json.dumps(
                    {"env_name": env_name, "type": 1, "env_version": robosuite.__version__, "env_kwargs": env_kwargs}
                )
            if successes < num:
                raise RuntimeError(
                    f"{env_name}: only {successes}/{attempts} scripted attempts succeeded (wanted {num})"
                )
    finally:
        env.close()
    return {"successes": successes, "attempts": attempts, "success_rate": successes / attempts, "path": str(path)}


def robosuite_demos_main(argv: list[str]) -> int:
    """``fourierpc demos robosuite``: scripted demos in robomimic layout -> replay to depth -> episode cache.

    Args:
        argv: Command-line arguments (see ``--help``).

    Returns:
        Exit code.
    """
    parser = argparse.ArgumentParser(
        prog="fourierpc demos robosuite",
        description=(
            "Record scripted-expert demonstrations of a robosuite task in RoboCasa's robomimic HDF5 layout, "
            "replay their states to depth point clouds and build the episode cache."
        ),
    )
    parser.add_argument(
        "--env", default="Lift", help="robosuite task with a scripted expert (Lift, Door, NutAssemblySquare)"
    )
    parser.add_argument("--num", type=int, default=50, help="successful demonstrations to record")
    parser.add_argument("--out", default="data/robosuite", help="output folder")
    parser.add_argument("--cache-dir", default=None, help="episode cache (default <out>/<env>/cache)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--camera-size", type=int, default=128, help="depth render size")
    parser.add_argument("--no-cache", action="store_true", help="stop after recording the demos")
    args = parser.parse_args(argv)
    path = Path(args.out) / args.env / "demo.hdf5"
    info = record_robosuite_demos(args.env, args.num, path, seed=args.seed)
    print(
        f"{args.env}: {info['successes']} demos in {path} ({info['attempts']} attempts, "
        f"expert success rate {info['success_rate']:.2f})"
    )
    if not args.no_cache:
        from fourierpc.data.robocasa import RoboCasaDataModule

        cache_dir = args.cache_dir or str(Path(args.out) / args.env / "cache")
        dm = RoboCasaDataModule(paths=[str(path)], cache_dir=cache_dir, camera_size=args.camera_size, num_demos=None)
        dm.prepare_data()
        print(f"episode cache: {cache_dir}")
    return 0
