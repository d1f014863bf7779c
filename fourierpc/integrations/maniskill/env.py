"""The ManiSkill3 adapter: [`ManiSkillEnv`][fourierpc.integrations.maniskill.ManiSkillEnv]."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.maniskill.frames import (
    PROPRIO_KEYS,
    _as_tensor,
    ee_pose_from_obs,
    goal_text,
    maniskill_preprocessor,
    pointcloud_frame,
    proprio_from_obs,
    resolve_target_actor,
)
from fourierpc.types import Observation

__all__ = ["ManiSkillEnv"]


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
        preprocessor: Point-cloud preprocessing (default [`maniskill_preprocessor`][fourierpc.integrations.maniskill.frames.maniskill_preprocessor]).
        num_envs: Parallel environments (more than one needs the GPU backend); observations then have
            batch ``num_envs`` and ``step`` takes ``[num_envs, A]``.
        sim_backend: ``"auto"`` (``physx_cuda`` with a GPU, else ``physx_cpu``), or a ManiSkill backend.
        render_backend: ``"auto"``, ``"cpu"`` or ``"gpu"``.
        shader: Sensor shader pack (``"minimal"`` is fastest and is what the demo replay uses).
        target_actor: ``"auto"``, an actor name or ``None`` (see
            [`resolve_target_actor`][fourierpc.integrations.maniskill.frames.resolve_target_actor]).
        drop_segmentation_ids: Segmentation ids removed from clouds (the plane removal already drops the
            table and ground; see [`segmentation_ids`][fourierpc.integrations.maniskill.env.ManiSkillEnv.segmentation_ids]).
        proprio_keys: Observation keys concatenated into ``proprio``; ``[]``: none (``obs.proprio`` is ``None``).
        goal: Goal text (default: the paper's text for the task).
        device: Device of the returned observations.
        env_kwargs: Extra ``gym.make`` arguments.

    Attributes:
        empty_frames: Frames whose preprocessed cloud was empty (the arm out of the workspace box); each was
            given one point, the TCP's position, instead of ending the evaluation.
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
        self.empty_frames = 0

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
        ee_pose = ee_pose_from_obs(obs)
        clouds = []
        for b in range(self.num_envs):
            pts, depth = pointcloud_frame(xyzw[b], None if seg is None else seg[b], extr[b], self.drop_segmentation_ids)
            cloud = self.preprocessor.from_points(pts.cpu(), None if depth is None else depth.cpu(), self._generator)
            if cloud.shape[0] == 0:
                cloud = self._stand_in_point(ee_pose, b)
            clouds.append(Observation(points=cloud[None]))
        out = Observation.collate(clouds)
        proprio = proprio_from_obs(obs, self.proprio_keys)
        out = out.replace(
            proprio=None if proprio is None else proprio.reshape(self.num_envs, -1),
            target=self.target(),
            ee_pose=None if ee_pose is None else ee_pose.reshape(self.num_envs, 7),
        )
        self.last_raw = {"xyzw": xyzw, "segmentation": seg, "extrinsic_cv": extr}
        return out.to(self.device)

    def _stand_in_point(self, ee_pose: Tensor | None, b: int) -> Tensor:
        """The one point of a frame whose cloud preprocessing emptied: the TCP's position.

        A policy that moves the arm out of the camera's workspace box (RollBall's ball rolled away) leaves
        no point to encode; the gripper's own position is the one thing the robot always knows, so the
        frame holds that point (``empty_frames`` counts them) instead of failing the whole evaluation.
        """
        if ee_pose is None:
            raise ValueError(
                f"ManiSkillEnv({self.env_id!r}): preprocessing left no points ({self.preprocessor.last_stats}) and "
                "the observation has no extra/tcp_pose to stand in for them"
            )
        self.empty_frames += 1
        return ee_pose.reshape(self.num_envs, 7)[b, :3].detach().cpu().float().reshape(1, 3)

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
