"""ManiSkill3 observations as fourierpc observations: fused clouds, depth unprojection, proprioception, goal texts."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fourierpc.geometry import PointCloudPreprocessor, depth_to_points

__all__ = [
    "MANISKILL_GOALS",
    "MOTION_PLANNING_TASKS",
    "PAPER_TASKS",
    "EE_POSE_KEY",
    "PROPRIO_KEYS",
    "TARGET_ACTORS",
    "depth_frame",
    "ee_pose_from_obs",
    "goal_text",
    "maniskill_preprocessor",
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


EE_POSE_KEY = "extra/tcp_pose"
"""The observation key of the tool-centre point's pose ``[x, y, z, qw, qx, qy, qz]`` (``Observation.ee_pose``)."""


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


def ee_pose_from_obs(obs: Mapping[str, Any], index: Any = slice(None)) -> Tensor | None:
    """The tool-centre point's pose (``extra/tcp_pose``: position and quaternion ``w, x, y, z``), if observed.

    Args:
        obs: Nested mapping or HDF5 group, as for [`proprio_from_obs`][fourierpc.integrations.maniskill.frames.proprio_from_obs].
        index: Index applied to the first dimension (frames or envs).

    Returns:
        ``[..., 7]`` float32, or ``None`` when the task's observation has no TCP pose.
    """
    try:
        return proprio_from_obs(obs, (EE_POSE_KEY,), index)
    except KeyError:
        return None


def resolve_target_actor(actor_names: Sequence[str], target_actor: str | None = "auto") -> str | None:
    """Pick the actor whose position is the target goal vector.

    Args:
        actor_names: Actors of the scene (names in ``env_states/actors``).
        target_actor: ``"auto"`` (the first of [`TARGET_ACTORS`][fourierpc.integrations.maniskill.frames.TARGET_ACTORS]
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
