"""`ManiSkillDataModule`: ManiSkill3 trajectory files (HDF5 + JSON from its replay tool) to the episode cache.

Reads what ``python -m mani_skill.trajectory.replay_trajectory ... -o pointcloud --save-traj`` writes
(``traj_N/actions``, ``traj_N/obs/pointcloud/{xyzw, segmentation}``, ``traj_N/obs/sensor_param/...``,
``traj_N/obs/agent/*``, ``traj_N/env_states/actors/*`` and the JSON sidecar with env id and episode
seeds), or depth / RGB-D replays (``traj_N/obs/sensor_data/<cam>/depth``). Each frame goes through the same
conversion as the [`ManiSkillEnv`][fourierpc.integrations.maniskill.env.ManiSkillEnv] adapter: invalid points
(``w = 0``) dropped, optional segmentation ids removed, then the shared preprocessing (2 m max depth,
workspace crop, table and ground removed as the plane ``z <= 0.005``, 32768 random points, 1 cm voxels).
The target actor's position (``goal_region``) becomes the extra goal vector ``target`` for tasks that
mark their target by colour, as in the paper.

Example:
    ```python
    dm = ManiSkillDataModule(paths=["demos/PushCube-v1/motionplanning/trajectory.pointcloud.pd_ee_delta_pos.physx_cpu.h5"],
                             cache_dir="cache/pushcube")
    dm.prepare_data(); dm.setup()
    batch = next(iter(dm.train_dataloader()))
    ```
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from tqdm import tqdm

from fourierpc.data.base import BaseDataModule
from fourierpc.data.dataset import resolve_sources
from fourierpc.data.episode import Episode, EpisodeWriter
from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.maniskill.demos import demo_path
from fourierpc.integrations.maniskill.frames import (
    PROPRIO_KEYS,
    depth_frame,
    ee_pose_from_obs,
    goal_text,
    maniskill_preprocessor,
    pointcloud_frame,
    proprio_from_obs,
    resolve_target_actor,
)

__all__ = ["ManiSkillDataModule", "frame_cloud", "read_trajectory_index"]


def read_trajectory_index(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read the JSON sidecar of a ManiSkill trajectory file.

    Args:
        path: The ``.h5`` file (its sidecar is the same name with ``.json``).

    Returns:
        The JSON (``env_info`` and ``episodes``).

    Raises:
        FileNotFoundError: If the sidecar is missing.
        ValueError: If it lacks ``env_info.env_id`` or ``episodes``.
    """
    side = Path(path).with_suffix(".json")
    if not side.is_file():
        raise FileNotFoundError(f"ManiSkill trajectory {path} has no JSON sidecar {side}")
    meta = json.loads(side.read_text())
    if "episodes" not in meta or "env_id" not in meta.get("env_info", {}):
        raise ValueError(f"{side}: not a ManiSkill trajectory index (needs env_info.env_id and episodes)")
    return meta


def frame_cloud(
    obs: h5py.Group,
    t: int,
    drop_segmentation_ids: Sequence[int] = (),
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """World points and camera depth of frame ``t`` of a replayed ``traj_N/obs`` group.

    Args:
        obs: The ``obs`` group (point-cloud or depth observations).
        t: Frame index.
        drop_segmentation_ids: Segmentation ids to remove.

    Returns:
        ``(points [M, 3], depth [M] or None)`` before preprocessing.

    Raises:
        KeyError: If the group holds neither ``pointcloud/xyzw`` nor ``sensor_data/<cam>/depth``.
    """
    cams = list(obs["sensor_param"].keys()) if "sensor_param" in obs else []
    if "pointcloud" in obs:
        pc = obs["pointcloud"]
        seg = pc["segmentation"][t] if "segmentation" in pc else None
        extr = np.stack([obs["sensor_param"][c]["extrinsic_cv"][t] for c in cams]) if cams else None
        return pointcloud_frame(pc["xyzw"][t], seg, extr, drop_segmentation_ids)
    if "sensor_data" in obs and cams and all("depth" in obs["sensor_data"][c] for c in cams):
        sd, sp = obs["sensor_data"], obs["sensor_param"]
        depth = np.stack([sd[c]["depth"][t] for c in cams])
        seg = np.stack([sd[c]["segmentation"][t] for c in cams]) if all("segmentation" in sd[c] for c in cams) else None
        k = np.stack([sp[c]["intrinsic_cv"][t] for c in cams])
        e = np.stack([sp[c]["extrinsic_cv"][t] for c in cams])
        return depth_frame(depth, k, e, seg, drop_segmentation_ids)
    raise KeyError(
        f"{obs.file.filename}:{obs.name} holds neither pointcloud/xyzw nor sensor_data/<cam>/depth observations "
        "(replay it with `-o pointcloud` or `-o rgbd`)"
    )


class ManiSkillDataModule(BaseDataModule):
    """ManiSkill3 replayed trajectories (point cloud or depth) as an episode cache.

    Train on several tasks by naming them: ``tasks`` (with ``root``, where ``fourierpc demos maniskill --env
    all --out <root>`` wrote them) sets the trajectory files, and a ``RolloutCallback`` without ``envs``
    evaluates exactly those tasks ([`eval_envs`][fourierpc.integrations.maniskill.datamodule.ManiSkillDataModule.eval_envs]),
    so training and evaluation cannot drift apart.

    Args:
        paths: Replayed trajectory ``.h5`` files (each with its ``.json`` sidecar); ``None`` with ``tasks``.
        tasks: ManiSkill env ids whose demos to train on (files from
            [`demo_path`][fourierpc.integrations.maniskill.demos.demo_path] under ``root``); ``None`` with ``paths``.
        root: Demos folder that ``tasks`` are looked up in.
        cache_dir: Folder of the episode cache (default: ``<root>/cache`` with ``tasks``, else
            ``<first file>.cache`` beside it).
        num_demos: Episodes used per file (the first ``num_demos``; ``None``: all). The paper uses 500.
        preprocessor: Point-cloud preprocessing (default [`maniskill_preprocessor`][fourierpc.integrations.maniskill.frames.maniskill_preprocessor]).
        target_actor: ``"auto"`` (``goal_region`` where the scene has one), an actor name, or ``None``.
        drop_segmentation_ids: Segmentation ids removed from the clouds.
        proprio_keys: Observation keys concatenated into ``proprio``; ``[]``: no proprioception (the paper's
            policies see none; ``maniskill.yaml`` sets it).
        goal: Goal text for every episode (default: the paper's text for the task).
        successful_only: Skip episodes whose JSON entry says ``success: false``.
        **kwargs: The other [`BaseDataModule`][fourierpc.data.base.BaseDataModule] arguments (``horizon``,
            ``history``, ``batch_size``, ``num_workers``, ``val_fraction``, ``split_seed``, ``train_transform``,
            ``max_points``, ``pin_memory``, ``persistent_workers``).
    """

    def __init__(
        self,
        paths: str | Sequence[str] | None = None,
        tasks: Sequence[str] | None = None,
        root: str = "data/maniskill",
        cache_dir: str | None = None,
        num_demos: int | None = None,
        preprocessor: PointCloudPreprocessor | None = None,
        target_actor: str | None = "auto",
        drop_segmentation_ids: Sequence[int] = (),
        proprio_keys: Sequence[str] = PROPRIO_KEYS,
        goal: str | None = None,
        successful_only: bool = True,
        **kwargs: Any,
    ) -> None:
        self.task_ids, self.paths = resolve_sources("ManiSkillDataModule", paths, tasks, lambda t: demo_path(root, t))
        self.root = str(root)
        default_cache = str(Path(root) / "cache") if tasks is not None else self.paths[0] + ".cache"
        super().__init__(
            cache_dir=cache_dir or default_cache,
            **kwargs,
        )
        if num_demos is not None and num_demos < 1:
            raise ValueError(f"ManiSkillDataModule: num_demos must be >= 1 or None, got {num_demos}")
        self.num_demos = num_demos
        self.preprocessor = preprocessor if preprocessor is not None else maniskill_preprocessor()
        self.target_actor = target_actor
        self.drop_segmentation_ids = [int(i) for i in drop_segmentation_ids]
        self.proprio_keys = tuple(proprio_keys)
        self.goal = goal
        self.successful_only = successful_only
        if os.path.isfile(self.paths[0]):
            self._read_dims(self.paths[0])

    def train_tasks(self) -> list[str]:
        """The env ids trained on: ``tasks``, else each file's ``env_info.env_id`` (or its folder's name).

        Returns:
            Env ids in file order, without repeats.
        """
        if self.task_ids is not None:
            return list(self.task_ids)
        out: list[str] = []
        for p in self.paths:
            env_id = None
            sidecar = Path(p).with_suffix(".json")
            if sidecar.is_file():
                env_id = json.loads(sidecar.read_text()).get("env_info", {}).get("env_id")
            if env_id is None:  # <root>/<env_id>/<motionplanning|scripted>/trajectory...h5
                env_id = Path(p).parent.parent.name
            if env_id not in out:
                out.append(str(env_id))
        return out

    def demo_seeds(self) -> dict[str, list[int]]:
        """The episode seeds of the demonstrations trained on, per env id (from the JSON sidecars).

        A ``RolloutCallback`` warns when its evaluation seeds replay one of them (an evaluation on
        training states). Files that are not there yet (demos still to be made) give nothing.

        Returns:
            ``{env_id: [episode_seed, ...]}`` of the used episodes (after ``successful_only`` and ``num_demos``).
        """
        out: dict[str, list[int]] = {}
        for i, p in enumerate(self.paths):
            if not Path(p).with_suffix(".json").is_file():
                continue
            env_id = read_trajectory_index(p)["env_info"]["env_id"]
            if self.task_ids is not None and i < len(self.task_ids):
                env_id = self.task_ids[i]
            seeds = [int(e["episode_seed"]) for e in self.episodes(p) if e.get("episode_seed") is not None]
            out.setdefault(str(env_id), []).extend(seeds)
        return out

    def state_dict(self) -> dict[str, Any]:
        """Training progress (see ``BaseDataModule``) plus ``eval_envs``: one env spec per task trained on.

        Checkpoints thereby say which envs evaluate them (``fourierpc rollout CKPT --env-kwargs
        '{"env_id": ...}'`` picks one task; see [`checkpoint_env`][fourierpc.cli.checkpoint.checkpoint_env]).
        """
        return {**super().state_dict(), "eval_envs": self.eval_envs()}

    def eval_envs(self) -> list[dict[str, Any]]:
        """Env specs of the tasks trained on, for a ``RolloutCallback`` without ``envs`` (one per task).

        Returns:
            ``[{"name": "maniskill", "env_id": ..., "proprio_keys": [...], ...}, ...]``, observing what the
            demonstrations observed (proprioception keys, target actor, dropped segmentation ids).
        """
        return [
            {
                "name": "maniskill",
                "env_id": env_id,
                "proprio_keys": list(self.proprio_keys),
                "target_actor": self.target_actor,
                "drop_segmentation_ids": list(self.drop_segmentation_ids),
            }
            for env_id in self.train_tasks()
        ]

    def _read_dims(self, path: str) -> None:
        """Set action/proprio/target sizes from the first trajectory of ``path`` (read before the cache)."""
        with h5py.File(path, "r") as f:
            names = sorted((k for k in f if k.startswith("traj_")), key=lambda k: int(k.split("_")[1]))
            if not names:
                raise ValueError(f"{path}: no traj_N groups (not a ManiSkill trajectory file)")
            g = f[names[0]]
            self.action_dim = int(g["actions"].shape[1])
            proprio = proprio_from_obs(g["obs"], self.proprio_keys, slice(0, 1))
            self.proprio_dim = 0 if proprio is None else int(proprio.shape[-1])
            actors = list(g["env_states/actors"].keys()) if "env_states/actors" in g else []
            self.target_dim = 3 if resolve_target_actor(actors, self.target_actor) else 0

    def cache_params(self) -> dict[str, Any]:
        """Stamp: source files (path, size, mtime), selection and preprocessing parameters."""
        files = []
        for p in self.paths:
            if not os.path.isfile(p):
                raise FileNotFoundError(f"ManiSkillDataModule: trajectory file {p} does not exist")
            st = os.stat(p)
            files.append([os.path.abspath(p), st.st_size, int(st.st_mtime)])
        return {
            "source": "maniskill",
            "version": 2,  # 2: the TCP pose is stored as ee_pose
            "files": files,
            "num_demos": self.num_demos,
            "preprocessor": self.preprocessor.params(),
            "target_actor": self.target_actor,
            "drop_segmentation_ids": self.drop_segmentation_ids,
            "proprio_keys": list(self.proprio_keys),
            "goal": self.goal,
            "successful_only": self.successful_only,
        }

    def episodes(self, path: str) -> list[dict[str, Any]]:
        """Episode entries of ``path`` that this datamodule uses (after ``successful_only`` and ``num_demos``).

        Args:
            path: Trajectory file.

        Returns:
            JSON episode entries (``episode_id``, ``episode_seed``, ...).
        """
        eps = read_trajectory_index(path)["episodes"]
        if self.successful_only:
            eps = [e for e in eps if e.get("success", True)]
        return eps[: self.num_demos] if self.num_demos is not None else eps

    def load_episode(self, f: h5py.File, entry: dict[str, Any], env_id: str, where: str) -> Episode:
        """Convert one trajectory of an open file to a cache episode.

        The random downsampling of episode ``k`` uses a generator seeded with the episode's seed, so a
        frame equals what [`ManiSkillEnv.reset`][fourierpc.integrations.maniskill.env.ManiSkillEnv.reset] with that seed
        produces.

        Args:
            f: The open trajectory file.
            entry: Its JSON episode entry.
            env_id: Task id.
            where: Description for error messages.

        Returns:
            The episode.
        """
        key = f"traj_{entry['episode_id']}"
        if key not in f:
            raise KeyError(f"{where}: group {key!r} is missing")
        g = f[key]
        actions = np.asarray(g["actions"], dtype=np.float32)
        if actions.ndim != 2:
            raise ValueError(f"{where}/{key}: 'actions' must be (T, A), got {actions.shape}")
        t_len = actions.shape[0]
        obs = g["obs"]
        gen = torch.Generator().manual_seed(int(entry.get("episode_seed", entry["episode_id"])))
        clouds = []
        for t in range(t_len):
            pts, depth = frame_cloud(obs, t, self.drop_segmentation_ids)
            cloud = self.preprocessor.from_points(pts, depth, generator=gen)
            if cloud.shape[0] == 0:
                raise ValueError(
                    f"{where}/{key}, frame {t}: preprocessing left no points ({self.preprocessor.last_stats})"
                )
            clouds.append(cloud.numpy())
        proprio = proprio_from_obs(obs, self.proprio_keys, slice(0, t_len))
        proprio = None if proprio is None else proprio.numpy()
        ee_pose = ee_pose_from_obs(obs, slice(0, t_len))
        actors = list(g["env_states/actors"].keys()) if "env_states/actors" in g else []
        actor = resolve_target_actor(actors, self.target_actor)
        target = np.asarray(g["env_states/actors"][actor][:t_len, :3], dtype=np.float32) if actor else None
        return Episode(
            points=clouds,
            actions=actions,
            proprio=proprio,
            target=target,
            ee_pose=None if ee_pose is None else ee_pose.numpy(),
            goal=self.goal if self.goal is not None else goal_text(env_id),
            task=env_id,
            meta={
                "source": os.path.abspath(f.filename),
                "episode_id": int(entry["episode_id"]),
                "seed": entry.get("episode_seed"),
                "success": entry.get("success"),
            },
        )

    def build_cache(self, writer: EpisodeWriter) -> None:
        """Convert every selected trajectory of every file (with a progress bar)."""
        jobs = [(p, e) for p in self.paths for e in self.episodes(p)]
        if not jobs:
            raise ValueError(f"ManiSkillDataModule: no (successful) episodes in {self.paths}")
        handles: dict[str, h5py.File] = {}
        try:
            for path, entry in tqdm(jobs, desc="ManiSkill -> cache", disable=None):
                if path not in handles:
                    handles[path] = h5py.File(path, "r")
                env_id = read_trajectory_index(path)["env_info"]["env_id"]
                writer.add(self.load_episode(handles[path], entry, env_id, path))
        finally:
            for h in handles.values():
                h.close()
