"""ManiSkill3 adapter: any ManiSkill3 task as a fourierpc [`Env`][fourierpc.sim.Env], plus its demo command.

The adapter builds ``gym.make(env_id, obs_mode="pointcloud", ...)`` with one static camera (the task's
default ``base_camera``, 128x128, as in the paper), turns ManiSkill's world-frame ``pointcloud/xyzw``
into a clean cloud with the shared [`PointCloudPreprocessor`][fourierpc.geometry.PointCloudPreprocessor]
(invalid points with ``w = 0`` dropped, 2 m max depth, workspace crop, table and ground removed by the
``z <= 0.005`` plane), and adds the target position as the extra goal vector ``Observation.target``
for tasks that mark their target by colour (the ``goal_region`` actor of PushCube, PullCube, PokeCube,
RollBall, ...). The frame conversion ([`pointcloud_frame`][fourierpc.sim.maniskill.pointcloud_frame],
[`depth_frame`][fourierpc.sim.maniskill.depth_frame]) is shared with
[`ManiSkillDataModule`][fourierpc.data.maniskill.ManiSkillDataModule], so training data and rollouts see
the same clouds.

Physics runs on ManiSkill's CPU backend (``physx_cpu``) with CPU Vulkan rendering where there is no GPU,
and on its GPU backend (``physx_cuda``) with ``num_envs`` parallel environments where one is present
(``sim_backend="auto"``). Build it with ``make_env("maniskill", env_id="PushCube-v1")`` or directly.

``fourierpc demos maniskill --env PushCube-v1 --num 100`` makes demonstrations (ManiSkill's motion
planning solvers where they exist, the scripted experts of [`fourierpc.sim.experts`][fourierpc.sim.experts]
otherwise), replays them to point clouds with ManiSkill's replay tool and builds the episode cache.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fourierpc.geometry import PointCloudPreprocessor, depth_to_points
from fourierpc.types import Observation

__all__ = [
    "MANISKILL_GOALS",
    "MOTION_PLANNING_TASKS",
    "PAPER_TASKS",
    "PROPRIO_KEYS",
    "ManiSkillEnv",
    "depth_frame",
    "maniskill_demos_main",
    "maniskill_preprocessor",
    "make_maniskill_demos",
    "demo_path",
    "pointcloud_frame",
    "proprio_from_obs",
    "resolve_target_actor",
]

MANISKILL_GOALS: dict[str, str] = {
    "PullCube-v1": "Pick up the cube and pull it to the target.",
    "PushCube-v1": "Push the cube into the target.",
    "PokeCube-v1": "Use the tool to poke the cube until it reaches the target.",
    "RollBall-v1": "Push the ball to make it roll into the target.",
    "PullCubeTool-v1": "Use the tool to pull the cube closer.",
    "PickCube-v1": "Pick up the cube and move it to the goal position.",
}
"""Goal texts of the paper's ManiSkill3 tasks (appendix table); other ids get ``"Solve <id>."``."""

PAPER_TASKS = ("PullCube-v1", "PushCube-v1", "PokeCube-v1", "RollBall-v1")
"""The paper's four ManiSkill3 tasks; one multi-task policy is trained and evaluated on them."""

MOTION_PLANNING_TASKS = ("PushCube-v1", "PullCube-v1", "PullCubeTool-v1")
"""Tasks whose demos come from ManiSkill's own motion-planning solvers (others use scripted experts)."""

PROPRIO_KEYS = ("agent/qpos", "extra/tcp_pose")
"""Observation keys concatenated into ``Observation.proprio`` (9 joint positions + 7-D TCP pose)."""

TARGET_ACTORS = ("goal_region",)
"""Actor names that mark a task's target by colour; the first one present gives ``Observation.target``."""


def goal_text(env_id: str) -> str:
    """The goal text of a ManiSkill3 task.

    Args:
        env_id: ManiSkill env id, e.g. ``"PushCube-v1"``.

    Returns:
        The paper's goal text, or ``"Solve <env_id>."`` for other tasks.
    """
    return MANISKILL_GOALS.get(env_id, f"Solve {env_id}.")


def maniskill_preprocessor(**overrides: Any) -> PointCloudPreprocessor:
    """The paper's ManiSkill3 preprocessing.

    2 m max depth, a workspace box around ManiSkill's table-top scenes (the table top lies at ``z = 0``,
    the ground 0.92 m below it), table and ground removed as the plane ``z <= 0.005``, 32768 random points,
    1 cm voxels.

    Args:
        **overrides: Constructor arguments of ``PointCloudPreprocessor`` to change.

    Returns:
        The preprocessor.
    """
    params: dict[str, Any] = dict(
        max_depth=2.0,
        crop_min=(-1.0, -1.2, -0.05),
        crop_max=(1.0, 1.2, 1.2),
        table_height=0.0,
        table_margin=0.005,
        num_random=32768,
        voxel_size=0.01,
        allow_empty=True,
    )
    params.update(overrides)
    return PointCloudPreprocessor(**params)


def _as_tensor(x: Any, dtype: torch.dtype | None = None) -> Tensor:
    t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x))
    return t.to(dtype) if dtype is not None else t


def _world_to_cam(extrinsic_cv: Tensor) -> Tensor:
    """``[..., 3, 4]`` or ``[..., 4, 4]`` world-to-camera to ``[..., 4, 4]`` float64."""
    e = extrinsic_cv.to(torch.float64)
    if e.shape[-2:] == (3, 4):
        bottom = torch.zeros(*e.shape[:-2], 1, 4, dtype=e.dtype, device=e.device)
        bottom[..., 0, 3] = 1.0
        e = torch.cat([e, bottom], dim=-2)
    if e.shape[-2:] != (4, 4):
        raise ValueError(f"extrinsic_cv must be [..., 3, 4] or [..., 4, 4], got {tuple(extrinsic_cv.shape)}")
    return e


def pointcloud_frame(
    xyzw: Any,
    segmentation: Any | None = None,
    extrinsic_cv: Any | None = None,
    drop_segmentation_ids: Sequence[int] = (),
) -> tuple[Tensor, Tensor | None]:
    """One ManiSkill ``pointcloud`` frame to world points and their camera depth.

    Args:
        xyzw: ``pointcloud/xyzw`` of one frame ``[N, 4]`` (world frame; ``w = 0`` marks invalid points).
        segmentation: ``pointcloud/segmentation`` ``[N]`` or ``[N, 1]`` (per-actor ids), or ``None``.
        extrinsic_cv: World-to-camera ``[3, 4]`` of the camera, or ``[V, 3, 4]`` for ``V`` cameras whose
            ``H*W`` points are concatenated in order (ManiSkill's layout), or ``None`` (no depth).
        drop_segmentation_ids: Segmentation ids to remove (e.g. the table and ground actors).

    Returns:
        ``(points [M, 3] float32, depth [M] float32 or None)`` of the valid, kept points.

    Raises:
        ValueError: If a shape is wrong.
    """
    xyzw = _as_tensor(xyzw, torch.float32)
    if xyzw.ndim != 2 or xyzw.shape[1] != 4:
        raise ValueError(f"pointcloud_frame: pointcloud/xyzw must have shape [N, 4], got {tuple(xyzw.shape)}")
    keep = xyzw[:, 3] > 0
    if segmentation is not None and len(drop_segmentation_ids):
        seg = _as_tensor(segmentation).reshape(-1).to(torch.long)
        if seg.shape[0] != xyzw.shape[0]:
            raise ValueError(f"pointcloud_frame: segmentation has {seg.shape[0]} points, xyzw has {xyzw.shape[0]}")
        drop = torch.as_tensor(list(drop_segmentation_ids), dtype=torch.long, device=seg.device)
        keep &= ~torch.isin(seg, drop)
    depth = None
    if extrinsic_cv is not None:
        w2c = _world_to_cam(_as_tensor(extrinsic_cv).to(xyzw.device))
        if w2c.ndim == 2:
            w2c = w2c[None]
        v, n = w2c.shape[0], xyzw.shape[0]
        if n % v:
            raise ValueError(f"pointcloud_frame: {n} points cannot be split evenly over {v} cameras")
        cam_of_point = torch.arange(v, device=xyzw.device).repeat_interleave(n // v)
        rows = w2c[cam_of_point, 2]  # [N, 4]: the depth row of each point's camera
        depth = (xyzw[:, :3].to(torch.float64) * rows[:, :3]).sum(-1) + rows[:, 3]
        depth = depth.to(torch.float32)[keep]
    return xyzw[keep, :3].contiguous(), depth


def depth_frame(
    depth: Any,
    intrinsic_cv: Any,
    extrinsic_cv: Any,
    segmentation: Any | None = None,
    drop_segmentation_ids: Sequence[int] = (),
) -> tuple[Tensor, Tensor]:
    """One ManiSkill depth (or RGB-D) frame of ``V`` cameras to world points and their camera depth.

    Args:
        depth: ``sensor_data/<cam>/depth`` stacked ``[V, H, W]`` or ``[V, H, W, 1]``: integer millimetres
            (ManiSkill's ``int16``) or float metres.
        intrinsic_cv: ``[V, 3, 3]`` pinhole matrices.
        extrinsic_cv: ``[V, 3, 4]`` world-to-camera matrices (OpenCV axes).
        segmentation: Optional per-pixel actor ids ``[V, H, W(, 1)]``.
        drop_segmentation_ids: Segmentation ids to remove.

    Returns:
        ``(points [M, 3] float32, depth [M] float32)`` of the pixels with positive depth.
    """
    d = _as_tensor(depth)
    if d.ndim == 4 and d.shape[-1] == 1:
        d = d[..., 0]
    if d.ndim == 2:
        d = d[None]
    if d.ndim != 3:
        raise ValueError(f"depth_frame: depth must be [V, H, W] or [V, H, W, 1], got {tuple(_as_tensor(depth).shape)}")
    metres = d.to(torch.float32) / 1000.0 if not torch.is_floating_point(d) else d.to(torch.float32)
    if segmentation is not None and len(drop_segmentation_ids):
        seg = _as_tensor(segmentation).reshape(metres.shape).to(torch.long)
        drop = torch.as_tensor(list(drop_segmentation_ids), dtype=torch.long)
        metres = torch.where(torch.isin(seg, drop), torch.zeros((), dtype=metres.dtype), metres)
    k = _as_tensor(intrinsic_cv, torch.float32).reshape(-1, 3, 3)
    cam2world = torch.linalg.inv(_world_to_cam(_as_tensor(extrinsic_cv)).reshape(-1, 4, 4)).to(torch.float32)
    points, valid = depth_to_points(metres, k, cam2world)
    flat_valid = valid.reshape(-1)
    return points.reshape(-1, 3)[flat_valid], metres.reshape(-1)[flat_valid]


def proprio_from_obs(
    obs: Mapping[str, Any], keys: Sequence[str] = PROPRIO_KEYS, index: Any = slice(None)
) -> Tensor | None:
    """Concatenate proprioception from a (nested) ManiSkill observation or a replayed ``obs`` group.

    Args:
        obs: Nested mapping (``obs["agent"]["qpos"]``) or HDF5 group.
        keys: Slash-separated keys.
        index: Index applied to each array's first dimension (frames or envs).

    Returns:
        ``[..., P]`` float32, or ``None`` when ``keys`` is empty (no proprioception, as in the paper).

    Raises:
        KeyError: If a key is missing (the message lists the key).
    """
    if not keys:
        return None
    parts = []
    for key in keys:
        node: Any = obs
        for part in key.split("/"):
            if part not in node:
                raise KeyError(f"ManiSkill observation has no {key!r} (missing {part!r})")
            node = node[part]
        arr = node[index] if not isinstance(node, Tensor) else node[index]
        parts.append(_as_tensor(arr, torch.float32).cpu())
    return torch.cat(parts, dim=-1)


def resolve_target_actor(actor_names: Sequence[str], target_actor: str | None = "auto") -> str | None:
    """Pick the actor whose position is the target goal vector.

    Args:
        actor_names: Actors of the scene (names in ``env_states/actors``).
        target_actor: ``"auto"`` (the first of [`TARGET_ACTORS`][fourierpc.sim.maniskill.TARGET_ACTORS]
            present), an explicit actor name, or ``None`` for no target.

    Returns:
        The actor name or ``None``.

    Raises:
        KeyError: If an explicit actor is not in the scene.
    """
    if target_actor is None:
        return None
    if target_actor == "auto":
        return next((a for a in TARGET_ACTORS if a in actor_names), None)
    if target_actor not in actor_names:
        raise KeyError(f"target actor {target_actor!r} is not in the scene (actors: {sorted(actor_names)})")
    return target_actor


def _resolve_backends(sim_backend: str, render_backend: str) -> tuple[str, str]:
    cuda = torch.cuda.is_available()
    if sim_backend == "auto":
        sim_backend = "physx_cuda" if cuda else "physx_cpu"
    if render_backend == "auto":
        render_backend = "gpu" if cuda and sim_backend != "physx_cpu" else "cpu"
    return sim_backend, render_backend


class ManiSkillEnv:
    """A ManiSkill3 task with point-cloud observations from one static camera.

    Args:
        env_id: Any ManiSkill3 env id (the paper: ``PushCube-v1``, ``PullCube-v1``, ``PokeCube-v1``,
            ``RollBall-v1``).
        control_mode: ManiSkill controller; the demos are replayed into ``pd_ee_delta_pos`` (4-D).
        max_episode_steps: Truncation limit (motion-planned demos take 64-79 steps, so about 100).
        preprocessor: Point-cloud preprocessing (default [`maniskill_preprocessor`][fourierpc.sim.maniskill.maniskill_preprocessor]).
        num_envs: Parallel environments (more than one needs the GPU backend); observations then have
            batch ``num_envs`` and ``step`` takes ``[num_envs, A]``.
        sim_backend: ``"auto"`` (``physx_cuda`` with a GPU, else ``physx_cpu``), or a ManiSkill backend.
        render_backend: ``"auto"``, ``"cpu"`` or ``"gpu"``.
        shader: Sensor shader pack (``"minimal"`` is fastest and is what the demo replay uses).
        target_actor: ``"auto"``, an actor name or ``None`` (see
            [`resolve_target_actor`][fourierpc.sim.maniskill.resolve_target_actor]).
        drop_segmentation_ids: Segmentation ids removed from clouds (the plane removal already drops the
            table and ground; see [`segmentation_ids`][fourierpc.sim.maniskill.ManiSkillEnv.segmentation_ids]).
        proprio_keys: Observation keys concatenated into ``proprio``; ``[]``: none (``obs.proprio`` is ``None``).
        goal: Goal text (default: the paper's text for the task).
        device: Device of the returned observations.
        env_kwargs: Extra ``gym.make`` arguments.
    """

    def __init__(
        self,
        env_id: str = "PushCube-v1",
        control_mode: str = "pd_ee_delta_pos",
        max_episode_steps: int = 100,
        preprocessor: PointCloudPreprocessor | None = None,
        num_envs: int = 1,
        sim_backend: str = "auto",
        render_backend: str = "auto",
        shader: str = "minimal",
        target_actor: str | None = "auto",
        drop_segmentation_ids: Sequence[int] = (),
        proprio_keys: Sequence[str] = PROPRIO_KEYS,
        goal: str | None = None,
        device: str = "cpu",
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        try:
            import gymnasium as gym
            import mani_skill.envs  # noqa: F401  (registers the tasks)
        except ImportError as err:
            raise ImportError(
                f"ManiSkillEnv needs ManiSkill3: pip install 'fourierpc[maniskill]' ({err}); on a CPU-only "
                "machine run `bash .ci/setup-sim.sh` for the Vulkan driver"
            ) from err
        if num_envs < 1:
            raise ValueError(f"ManiSkillEnv: num_envs must be >= 1, got {num_envs}")
        sim_backend, render_backend = _resolve_backends(sim_backend, render_backend)
        if num_envs > 1 and sim_backend == "physx_cpu":
            raise ValueError("ManiSkillEnv: num_envs > 1 needs the GPU backend (sim_backend='physx_cuda')")
        if sim_backend == "physx_cpu" and os.environ.get("OMP_NUM_THREADS") is None:
            torch.set_num_threads(1)  # torch threads fight the CPU renderer (llvmpipe)
        self.name = "maniskill"
        self.task = env_id
        self.env_id = env_id
        self.goal = goal if goal is not None else goal_text(env_id)
        self.max_episode_steps = int(max_episode_steps)
        self.num_envs = int(num_envs)
        self.preprocessor = preprocessor if preprocessor is not None else maniskill_preprocessor()
        self.drop_segmentation_ids = [int(i) for i in drop_segmentation_ids]
        self.proprio_keys = tuple(proprio_keys)
        self.device = torch.device(device)
        kwargs: dict[str, Any] = dict(
            obs_mode="pointcloud",
            control_mode=control_mode,
            sim_backend=sim_backend,
            render_backend=render_backend,
            max_episode_steps=self.max_episode_steps,
            num_envs=self.num_envs,
            sensor_configs=dict(shader_pack=shader),
        )
        kwargs.update(env_kwargs or {})
        try:
            self._env = gym.make(env_id, **kwargs)
        except RuntimeError as err:
            if "physical device" in str(err) or "Vulkan" in str(err) or "vk" in str(err).lower():
                raise RuntimeError(
                    f"ManiSkillEnv({env_id!r}): SAPIEN found no usable Vulkan device ({err}). On a CPU-only "
                    'machine run `eval "$(bash .ci/setup-sim.sh)"` to install the Mesa 25 lavapipe driver and '
                    "export VK_ICD_FILENAMES"
                ) from err
            raise
        self._unwrapped = self._env.unwrapped
        space = self._unwrapped.single_action_space
        self.action_dim = int(np.prod(space.shape))
        self.action_low = np.asarray(space.low, dtype=np.float32)
        self.action_high = np.asarray(space.high, dtype=np.float32)
        obs_space = self._unwrapped.single_observation_space
        self.proprio_dim = 0
        for key in self.proprio_keys:
            node = obs_space
            for part in key.split("/"):
                node = node[part]
            self.proprio_dim += int(np.prod(node.shape))
        actors = list(self._unwrapped.get_state_dict()["actors"].keys())
        self.target_actor = resolve_target_actor(actors, target_actor)
        self.target_dim = 3 if self.target_actor else 0
        self._generator = torch.Generator()
        self._elapsed = 0
        self.last_raw: dict[str, Any] | None = None

    # ----- helpers -----
    def segmentation_ids(self, names: Sequence[str] = ("table-workspace", "ground")) -> list[int]:
        """Segmentation ids of the scene's actors or links with these names.

        Args:
            names: Actor or link names (ManiSkill's table scenes call them ``table-workspace`` and ``ground``).

        Returns:
            The ids, for ``drop_segmentation_ids``.
        """
        return sorted(int(i) for i, obj in self._unwrapped.segmentation_id_map.items() if obj.name in set(names))

    def target(self) -> Tensor | None:
        """Position of the target actor ``[num_envs, 3]`` (privileged state), or ``None``."""
        if self.target_actor is None:
            return None
        state = self._unwrapped.get_state_dict()["actors"][self.target_actor]
        return _as_tensor(state, torch.float32)[:, :3].cpu()

    def _observation(self, obs: Mapping[str, Any]) -> Observation:
        xyzw = obs["pointcloud"]["xyzw"]
        seg = obs["pointcloud"].get("segmentation")
        params = obs["sensor_param"]
        extr = torch.stack([_as_tensor(params[c]["extrinsic_cv"]) for c in params], dim=1)  # [B, V, 3, 4]
        clouds = []
        for b in range(self.num_envs):
            pts, depth = pointcloud_frame(xyzw[b], None if seg is None else seg[b], extr[b], self.drop_segmentation_ids)
            cloud = self.preprocessor.from_points(pts.cpu(), None if depth is None else depth.cpu(), self._generator)
            clouds.append(Observation(points=cloud[None]))
        out = Observation.collate(clouds)
        proprio = proprio_from_obs(obs, self.proprio_keys)
        out = out.replace(proprio=None if proprio is None else proprio.reshape(self.num_envs, -1), target=self.target())
        self.last_raw = {"xyzw": xyzw, "segmentation": seg, "extrinsic_cv": extr}
        return out.to(self.device)

    # ----- Env protocol -----
    def reset(self, seed: int | Sequence[int] | None = None) -> Observation:
        """Start an episode (the same seed gives the same scene and the same downsampling).

        Args:
            seed: Episode seed, or ``None`` for a fresh one. With ``num_envs > 1``: one seed per sub-env
                (ManiSkill seeds each sub-env's episode with its own), or one seed from which ManiSkill
                derives them all.

        Returns:
            The first observation (batch ``num_envs``).

        Raises:
            ValueError: If a list of seeds does not have one seed per sub-env.
        """
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] % (2**31))
        if isinstance(seed, int | np.integer):
            seeds: int | list[int] = int(seed)
            first = int(seed)
        else:
            seeds = [int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"ManiSkillEnv.reset: got {len(seeds)} seeds for num_envs={self.num_envs}")
            first = seeds[0]
            if self.num_envs == 1:
                seeds = first
        self._generator.manual_seed(first)
        obs, _ = self._env.reset(seed=seeds)
        self._elapsed = 0
        return self._observation(obs)

    def object_goal_distance(self) -> np.ndarray | None:
        """Horizontal distance (mm) of the task's object to its goal region, per sub-env.

        The object is the task's ``obj``, ``cube`` or ``ball`` actor (PushCube, PullCube, PokeCube,
        RollBall) and the goal its ``goal_region``; tasks without both give ``None``.

        Returns:
            ``[num_envs]`` float64 millimetres, or ``None``.
        """
        task = self._unwrapped
        goal = getattr(task, "goal_region", None)
        obj = next((getattr(task, n) for n in ("obj", "cube", "ball") if getattr(task, n, None) is not None), None)
        if goal is None or obj is None:
            return None
        try:
            d = _as_tensor(obj.pose.p)[..., :2] - _as_tensor(goal.pose.p)[..., :2]
        except AttributeError:
            return None
        return (1000.0 * d.double().norm(dim=-1)).reshape(-1).cpu().numpy()

    def step(self, action: np.ndarray) -> tuple[Observation, Any, Any, Any, dict[str, Any]]:
        """Apply an action (``[A]``, or ``[num_envs, A]`` with several envs).

        Args:
            action: Raw action(s) in the controller's units.

        Returns:
            ``(observation, reward, terminated, truncated, info)``; with one env the reward is a float and
            the flags are bools, with several they are arrays. ``info["success"]`` is always set, and
            ``info["metrics"]["object_goal_distance_mm"]`` for tasks with an object and a goal region.
        """
        act = torch.as_tensor(np.asarray(action, dtype=np.float32))
        if act.shape[-1] != self.action_dim:
            raise ValueError(f"ManiSkillEnv.step: action must end in {self.action_dim} values, got {tuple(act.shape)}")
        act = act.reshape(self.num_envs, self.action_dim) if self.num_envs > 1 else act.reshape(self.action_dim)
        obs, reward, terminated, truncated, info = self._env.step(act)
        self._elapsed += 1
        success = info.get("success", torch.zeros(self.num_envs, dtype=torch.bool))
        out_info = {k: v for k, v in info.items()}
        dist = self.object_goal_distance()
        if dist is not None:
            out_info["metrics"] = {"object_goal_distance_mm": float(dist[0]) if self.num_envs == 1 else dist}
        if self.num_envs == 1:
            out_info["success"] = bool(_as_tensor(success).reshape(-1)[0])
            rew = float(_as_tensor(reward).reshape(-1)[0])
            term = bool(_as_tensor(terminated).reshape(-1)[0])
            trunc = bool(_as_tensor(truncated).reshape(-1)[0]) or self._elapsed >= self.max_episode_steps
            return self._observation(obs), rew, term, trunc, out_info
        out_info["success"] = _as_tensor(success).cpu().numpy().astype(bool)
        return (
            self._observation(obs),
            _as_tensor(reward).cpu().numpy(),
            _as_tensor(terminated).cpu().numpy(),
            _as_tensor(truncated).cpu().numpy(),
            out_info,
        )

    def close(self) -> None:
        """Close the ManiSkill environment."""
        self._env.close()


# ----------------------------------------------------------------------------------------------------
# Demonstrations: ManiSkill's solvers or scripted experts -> replay to point clouds -> episode cache
# ----------------------------------------------------------------------------------------------------


def _sim_subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _run(cmd: list[str], what: str) -> None:
    proc = subprocess.run(cmd, env=_sim_subprocess_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-20:])
        raise RuntimeError(f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")


def demo_path(out_dir: str | os.PathLike[str], env_id: str, control_mode: str = "pd_ee_delta_pos") -> Path:
    """Where [`make_maniskill_demos`][fourierpc.sim.maniskill.make_maniskill_demos] writes a task's replayed demos.

    ``<out_dir>/<env_id>/motionplanning/...`` for the tasks of ManiSkill's motion-planning solvers,
    ``<out_dir>/<env_id>/scripted/...`` for the others; the file is
    ``trajectory.pointcloud.<control_mode>.physx_cpu.h5``.

    Args:
        out_dir: The demos' root folder (``fourierpc demos maniskill --out``).
        env_id: ManiSkill env id.
        control_mode: Control mode of the replay.

    Returns:
        The path of the replayed point-cloud trajectory file.
    """
    kind = "motionplanning" if env_id in MOTION_PLANNING_TASKS else "scripted"
    return Path(out_dir) / env_id / kind / f"trajectory.pointcloud.{control_mode}.physx_cpu.h5"


def make_maniskill_demos(
    env_id: str,
    num: int,
    out_dir: str | os.PathLike[str],
    num_procs: int = 1,
    seed: int = 0,
    control_mode: str = "pd_ee_delta_pos",
    max_episode_steps: int = 100,
) -> dict[str, Any]:
    """Make ``num`` successful demonstrations of a task and replay them to point clouds.

    Tasks in [`MOTION_PLANNING_TASKS`][fourierpc.sim.maniskill.MOTION_PLANNING_TASKS] use ManiSkill's
    motion-planning solvers (recorded in ``pd_joint_pos``); PokeCube and RollBall use the scripted experts
    of [`fourierpc.sim.experts`][fourierpc.sim.experts] (recorded in ``pd_ee_delta_pos``). Either way
    ``mani_skill.trajectory.replay_trajectory`` then replays them with point-cloud observations in
    ``control_mode``.

    Args:
        env_id: ManiSkill env id.
        num: Number of successful demonstrations.
        out_dir: Output folder (``<out_dir>/<env_id>/...``).
        num_procs: Worker processes of ManiSkill's tools.
        seed: First episode seed of the scripted experts.
        control_mode: Controller of the replayed demos.
        max_episode_steps: Step limit of the scripted experts.

    Returns:
        ``{"source": raw h5, "replayed": point-cloud h5, "success_rate": float, "attempts": int}``.
    """
    out = Path(out_dir) / env_id
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    info: dict[str, Any] = {}
    if env_id in MOTION_PLANNING_TASKS:
        record = out / "motionplanning"
        cmd = [py, "-m", "mani_skill.examples.motionplanning.panda.run", "-e", env_id, "-n", str(num), "-b", "cpu"]
        cmd += ["--record-dir", str(out.parent), "--traj-name", "trajectory", "--only-count-success"]
        cmd += ["--num-procs", str(num_procs)]
        _run(cmd, f"motion planning for {env_id}")
        source = record / "trajectory.h5"
        meta = json.loads(source.with_suffix(".json").read_text())
        info["attempts"] = len(meta.get("episodes", []))
        info["success_rate"] = 1.0
    else:
        from fourierpc.sim.experts import record_scripted_demos

        source = out / "scripted" / "trajectory.h5"
        stats = record_scripted_demos(env_id, num, source, seed=seed, max_episode_steps=max_episode_steps)
        info.update(attempts=stats["attempts"], success_rate=stats["success_rate"])
    cmd = [py, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(source), "-o", "pointcloud"]
    cmd += ["-c", control_mode, "--shader", "minimal", "--save-traj", "-b", "physx_cpu", "--use-first-env-state"]
    cmd += ["--num-envs", str(num_procs)]
    _run(cmd, f"replaying {source} to point clouds")
    replayed = demo_path(out_dir, env_id, control_mode)
    if not replayed.is_file():
        raise FileNotFoundError(f"the replay tool did not write {replayed}")
    info.update(source=str(source), replayed=str(replayed))
    return info


def maniskill_demos_main(argv: list[str]) -> int:
    """``fourierpc demos maniskill``: demonstrations -> point-cloud replay -> episode cache.

    Args:
        argv: Command-line arguments (see ``--help``).

    Returns:
        Exit code.
    """
    parser = argparse.ArgumentParser(
        prog="fourierpc demos maniskill",
        description=(
            "Make ManiSkill3 demonstrations (motion-planning solver or scripted expert), replay them to point "
            "clouds with ManiSkill's replay tool and build the episode cache."
        ),
    )
    parser.add_argument(
        "--env",
        default="PushCube-v1",
        help="ManiSkill3 env id, a comma-separated list of ids, or 'all' (the paper's four tasks: "
        + ", ".join(PAPER_TASKS)
        + ")",
    )
    parser.add_argument("--num", type=int, default=100, help="successful demonstrations to make (per task)")
    parser.add_argument("--out", default="data/maniskill", help="output folder")
    parser.add_argument("--cache-dir", default=None, help="episode cache of one task (default <out>/<env>/cache)")
    parser.add_argument("--num-procs", type=int, default=1, help="worker processes of ManiSkill's tools")
    parser.add_argument("--seed", type=int, default=0, help="first seed of the scripted experts")
    parser.add_argument("--no-cache", action="store_true", help="stop after the point-cloud replay")
    args = parser.parse_args(argv)
    envs = list(PAPER_TASKS) if args.env.strip() == "all" else [e.strip() for e in args.env.split(",") if e.strip()]
    if not envs:
        parser.error("--env: give an env id, a comma-separated list or 'all'")
    if args.num < 1:
        parser.error(f"--num must be >= 1, got {args.num}")
    if args.cache_dir is not None and len(envs) > 1:
        parser.error("--cache-dir names one task's cache; leave it out with several tasks (<out>/<env>/cache each)")
    for env_id in envs:
        info = make_maniskill_demos(env_id, args.num, args.out, num_procs=args.num_procs, seed=args.seed)
        print(
            f"{env_id}: {args.num} demos ({info['attempts']} attempts, expert success rate "
            f"{info['success_rate']:.2f}); point clouds in {info['replayed']}"
        )
        if not args.no_cache:
            from fourierpc.data.maniskill import ManiSkillDataModule

            cache_dir = args.cache_dir or str(Path(args.out) / env_id / "cache")
            dm = ManiSkillDataModule(paths=[info["replayed"]], cache_dir=cache_dir, num_demos=None)
            dm.prepare_data()
            print(f"episode cache: {cache_dir}")
    return 0
