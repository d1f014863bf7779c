"""Coordinate frames: the frame a policy sees its inputs and predicts its actions in.

The data and the simulators deliver world-frame observations and world-frame actions. A frame component,
passed to [`Policy`][fourierpc.policy.Policy] as ``frame`` (YAML: ``model.init_args.frame.class_path``),
expresses the observation in another frame before any encoder sees it, expresses the training labels in
that frame, and turns the policy's predicted actions back into the world frame before they leave it:

* [`WorldFrame`][fourierpc.frames.WorldFrame] (the default): nothing moves.
* [`EndEffectorFrame`][fourierpc.frames.EndEffectorFrame]: origin at the end effector, axes turned with its
  yaw or its full orientation, read from ``Observation.ee_pose``. The offset of the scene from the gripper,
  which the action must undo, is then read off the points directly (the built-in precision task's recipe;
  ManiSkill's ``tcp_pose``).
* [`BaseFrame`][fourierpc.frames.BaseFrame]: origin at the robot's base, read from
  ``Observation.base_pose``. RoboCasa's kitchens place the robot metres from the world origin, beyond the
  +-2 m that the longest (4 m) Fourier band tells apart; in the base frame the workspace is near the origin.

A pose is ``[..., 7]``: position ``x, y, z`` in metres and a unit quaternion ``w, x, y, z`` (scalar first,
as ManiSkill and SAPIEN write it), the frame's orientation in the world. With an observation history every
frame is expressed in the frame of the *current* (last) observation, so the history lines up.

Example:
    >>> import math, torch
    >>> from fourierpc import Observation
    >>> from fourierpc.frames import EndEffectorFrame, yaw_quaternion
    >>> pose = torch.cat([torch.tensor([[1.0, 0.0, 0.0]]), yaw_quaternion(torch.tensor([math.pi / 2]))], dim=-1)
    >>> obs = Observation(points=torch.tensor([[[1.0, 1.0, 0.0]]]), ee_pose=pose)
    >>> frame = EndEffectorFrame(rotation="yaw", action_dims=[0, 1])
    >>> frame.observation(obs).points.round(decimals=4).tolist()
    [[[1.0, -0.0, 0.0]]]
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from fourierpc.types import Observation

__all__ = ["BaseFrame", "EndEffectorFrame", "Frame", "PoseFrame", "WorldFrame", "quaternion_matrix", "yaw_quaternion"]

ROTATIONS = ("none", "yaw", "full")
"""How a [`PoseFrame`][fourierpc.frames.PoseFrame] turns its axes with the pose."""


def quaternion_matrix(quat: Tensor) -> Tensor:
    """Rotation matrices of unit quaternions (normalised first).

    Args:
        quat: ``[..., 4]`` quaternions ``w, x, y, z``.

    Returns:
        ``[..., 3, 3]`` matrices whose columns are the frame's axes in the world.
    """
    q = quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def yaw_quaternion(yaw: Tensor) -> Tensor:
    """Quaternions ``w, x, y, z`` of rotations by ``yaw`` radians about the vertical axis.

    Args:
        yaw: ``[...]`` angles.

    Returns:
        ``[..., 4]`` unit quaternions.
    """
    half = yaw / 2
    zero = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zero, zero, torch.sin(half)], dim=-1)


def _turn_xy(xy: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotate the first two coordinates by the angle of ``(cos, sin)``; further coordinates are kept."""
    x, y = xy[..., 0], xy[..., 1]
    turned = torch.stack([cos * x - sin * y, sin * x + cos * y], dim=-1)
    return torch.cat([turned, xy[..., 2:]], dim=-1) if xy.shape[-1] > 2 else turned


class Frame(nn.Module):
    """The interface of a coordinate frame (subclasses override what moves).

    ``pose`` arguments are the frame's pose at the current observation, ``[B, 7]`` (or ``None`` for
    frames that need none); [`current_pose`][fourierpc.frames.Frame.current_pose] reads it off an
    observation.
    """

    pose_field: str | None = None
    """The ``Observation`` field holding the frame's pose (``None``: none needed)."""

    def check(self, action_dim: int, target_dim: int) -> None:
        """Check that the frame fits the policy's sizes (called by ``Policy.__init__``).

        Args:
            action_dim: Action size ``A``.
            target_dim: ``obs.target`` size ``G``.
        """

    @property
    def moves_actions(self) -> bool:
        """Whether [`actions_to_frame`][fourierpc.frames.Frame.actions_to_frame] changes actions."""
        return False

    def current_pose(self, obs: Observation, history: int = 1) -> Tensor | None:
        """The frame's pose at each sample's current (last) observation frame.

        Args:
            obs: Observation with leading ``B * history``.
            history: Frames per sample.

        Returns:
            ``[B, 7]`` float32, or ``None`` for a frame that needs no pose.
        """
        return None

    def observation(self, obs: Observation, pose: Tensor | None = None, history: int = 1) -> Observation:
        """Express an observation's cloud (and target positions) in this frame.

        Args:
            obs: World-frame observation with leading ``B * history``.
            pose: The current pose ``[B, 7]``; ``None`` reads it with ``current_pose``.
            history: Frames per sample.

        Returns:
            The observation in this frame.
        """
        return obs

    def actions_to_frame(self, actions: Tensor, pose: Tensor | None) -> Tensor:
        """World-frame action chunks ``[B, H, A]`` into this frame (the training labels)."""
        return actions

    def actions_to_world(self, actions: Tensor, pose: Tensor | None) -> Tensor:
        """Action chunks ``[B, H, A]`` predicted in this frame back into the world frame."""
        return actions


class WorldFrame(Frame):
    """The world frame: observations and actions as the data and the simulator give them (the default)."""


class PoseFrame(Frame):
    """A frame placed by a pose of the observation (the base of [`EndEffectorFrame`] and [`BaseFrame`]).

    Args:
        rotation: ``"none"``: the frame's origin moves with the pose, its axes stay the world's;
            ``"yaw"``: the axes also turn with the pose's heading about the vertical axis (the heading of the
            pose's x axis); ``"full"``: the axes are the pose's own.
        action_dims: Indices of the action entries that form a vector in space (``x, y`` or ``x, y, z``),
            turned into the frame for the labels and back for the output. Two entries need
            ``rotation`` ``"none"`` or ``"yaw"``. Empty: actions are not frame-dependent (joint commands).
        absolute_actions: The ``action_dims`` entries are positions (absolute end-effector targets): they
            are also moved by the frame's origin. ``False``: they are displacements (deltas).
        target_dims: Leading ``obs.target`` entries that are a position (0, 2 or 3) to express in the frame.
        target_yaw_dim: ``obs.target`` entry holding a yaw angle (radians) to express relative to the
            frame's heading (``None``: none; needs ``rotation="yaw"``).

    Raises:
        ValueError: On an unknown rotation or inconsistent dimensions.
    """

    pose_field = "ee_pose"

    def __init__(
        self,
        rotation: str = "full",
        action_dims: Sequence[int] = (),
        absolute_actions: bool = False,
        target_dims: int = 0,
        target_yaw_dim: int | None = None,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        if rotation not in ROTATIONS:
            raise ValueError(f"{name}: rotation must be one of {ROTATIONS}, got {rotation!r}")
        dims = [int(i) for i in action_dims]
        if dims and (len(dims) not in (2, 3) or len(set(dims)) != len(dims) or min(dims) < 0):
            raise ValueError(f"{name}: action_dims must name 2 or 3 distinct action entries (x, y[, z]), got {dims}")
        if len(dims) == 2 and rotation == "full":
            raise ValueError(f"{name}: rotation='full' turns 3-D vectors; action_dims must name x, y and z, got {dims}")
        if target_dims not in (0, 2, 3):
            raise ValueError(f"{name}: target_dims must be 0, 2 or 3, got {target_dims}")
        if target_dims == 2 and rotation == "full":
            raise ValueError(f"{name}: rotation='full' needs target_dims 0 or 3, got 2")
        if target_yaw_dim is not None and rotation != "yaw":
            raise ValueError(f"{name}: target_yaw_dim needs rotation='yaw', got rotation={rotation!r}")
        self.rotation = rotation
        self.action_dims = dims
        self.absolute_actions = bool(absolute_actions)
        self.target_dims = int(target_dims)
        self.target_yaw_dim = None if target_yaw_dim is None else int(target_yaw_dim)

    def check(self, action_dim: int, target_dim: int) -> None:
        """Check the action and target indices against the policy's sizes.

        Args:
            action_dim: Action size ``A``.
            target_dim: ``obs.target`` size ``G``.

        Raises:
            ValueError: If an index is out of range.
        """
        name = type(self).__name__
        if self.action_dims and max(self.action_dims) >= action_dim:
            raise ValueError(f"{name}: action_dims {self.action_dims} must be below action_dim={action_dim}")
        if self.target_dims > target_dim:
            raise ValueError(f"{name}: target_dims={self.target_dims} exceeds target_dim={target_dim}")
        if self.target_yaw_dim is not None and not 0 <= self.target_yaw_dim < target_dim:
            raise ValueError(f"{name}: target_yaw_dim={self.target_yaw_dim} must be below target_dim={target_dim}")

    @property
    def moves_actions(self) -> bool:
        """Whether actions change between the world and this frame."""
        return bool(self.action_dims) and (self.rotation != "none" or self.absolute_actions)

    def current_pose(self, obs: Observation, history: int = 1) -> Tensor:
        """The pose at each sample's current (last) frame, ``[B, 7]`` float32.

        Raises:
            ValueError: If the observation lacks the pose field or it is not ``[B * history, 7]``.
        """
        pose = getattr(obs, self.pose_field)
        if pose is None or pose.shape[-1] != 7 or pose.shape[0] % history:
            got = None if pose is None else tuple(pose.shape)
            raise ValueError(
                f"{type(self).__name__} needs obs.{self.pose_field} [B*T, 7] (position x, y, z and quaternion "
                f"w, x, y, z), got {got}; the datamodule and env must provide it (see docs: Policy, coordinate frames)"
            )
        return pose.reshape(-1, history, 7)[:, -1].float()

    def _axes(self, pose: Tensor) -> Tensor | tuple[Tensor, Tensor] | None:
        """``None`` (world axes), ``(cos, sin)`` of the heading, or the rotation matrices ``[B, 3, 3]``."""
        if self.rotation == "none":
            return None
        rot = quaternion_matrix(pose[:, 3:7])
        if self.rotation == "full":
            return rot
        c, s = rot[:, 0, 0], rot[:, 1, 0]
        norm = torch.sqrt(c * c + s * s).clamp_min(1e-8)
        return c / norm, s / norm

    @staticmethod
    def _into(vectors: Tensor, axes: Tensor | tuple[Tensor, Tensor] | None) -> Tensor:
        """World vectors ``[B, ..., D]`` (D = 2 or 3) into the frame's axes."""
        if axes is None:
            return vectors
        if isinstance(axes, tuple):
            cos, sin = (a.to(vectors.dtype).reshape(-1, *([1] * (vectors.ndim - 2))) for a in axes)
            return _turn_xy(vectors, cos, -sin)
        flat = vectors.reshape(vectors.shape[0], -1, 3)
        return torch.bmm(flat, axes.to(vectors.dtype)).reshape(vectors.shape)

    @staticmethod
    def _out(vectors: Tensor, axes: Tensor | tuple[Tensor, Tensor] | None) -> Tensor:
        """Frame vectors ``[B, ..., D]`` back into the world's axes."""
        if axes is None:
            return vectors
        if isinstance(axes, tuple):
            cos, sin = (a.to(vectors.dtype).reshape(-1, *([1] * (vectors.ndim - 2))) for a in axes)
            return _turn_xy(vectors, cos, sin)
        flat = vectors.reshape(vectors.shape[0], -1, 3)
        return torch.bmm(flat, axes.to(vectors.dtype).transpose(1, 2)).reshape(vectors.shape)

    def observation(self, obs: Observation, pose: Tensor | None = None, history: int = 1) -> Observation:
        """Express the cloud and the first ``target_dims`` target entries in the frame of the current pose.

        Padding points move too; they stay masked by ``lengths``.

        Args:
            obs: World-frame observation with leading ``B * history``.
            pose: The current pose ``[B, 7]``; ``None`` reads it with ``current_pose``.
            history: Frames per sample.

        Returns:
            The observation in this frame.
        """
        if pose is None:
            pose = self.current_pose(obs, history)
        per_frame = pose.repeat_interleave(history, dim=0) if history > 1 else pose
        axes = self._axes(per_frame)
        origin = per_frame[:, :3].to(obs.points.dtype)
        points = self._into(obs.points - origin[:, None, :], axes)
        changes: dict[str, Tensor] = {"points": points}
        if obs.target is not None and (self.target_dims or self.target_yaw_dim is not None):
            target = obs.target.clone()
            k = self.target_dims
            if k:
                rel = target[:, :k] - origin[:, :k].to(target.dtype)
                target[:, :k] = self._into(rel[:, None], axes)[:, 0]
            if self.target_yaw_dim is not None:
                cos, sin = axes  # type: ignore[misc]
                j = self.target_yaw_dim
                target[:, j] = target[:, j] - torch.atan2(sin, cos).to(target.dtype)
            changes["target"] = target
        return obs.replace(**changes)

    def actions_to_frame(self, actions: Tensor, pose: Tensor | None) -> Tensor:
        """World-frame action chunks ``[B, H, A]`` into the frame of ``pose`` ``[B, 7]`` (the labels)."""
        if not self.moves_actions:
            return actions
        assert pose is not None
        idx = self.action_dims
        vec = actions[..., idx]
        if self.absolute_actions:
            vec = vec - pose[:, None, : len(idx)].to(vec.dtype)
        out = actions.clone()
        out[..., idx] = self._into(vec, self._axes(pose))
        return out

    def actions_to_world(self, actions: Tensor, pose: Tensor | None) -> Tensor:
        """Action chunks ``[B, H, A]`` predicted in the frame of ``pose`` back into the world frame."""
        if not self.moves_actions:
            return actions
        assert pose is not None
        idx = self.action_dims
        vec = self._out(actions[..., idx], self._axes(pose))
        if self.absolute_actions:
            vec = vec + pose[:, None, : len(idx)].to(vec.dtype)
        out = actions.clone()
        out[..., idx] = vec
        return out

    def extra_repr(self) -> str:
        """The settings, as ``repr`` shows them."""
        return (
            f"rotation={self.rotation!r}, action_dims={self.action_dims}, absolute_actions={self.absolute_actions}, "
            f"target_dims={self.target_dims}, target_yaw_dim={self.target_yaw_dim}"
        )


class EndEffectorFrame(PoseFrame):
    """The end effector's frame, placed by ``Observation.ee_pose``.

    The precision task's recipe is ``EndEffectorFrame(rotation="yaw", action_dims=[0, 1])``: the cloud
    relative to the peg, turned with its yaw, and the planar translation ``dx, dy`` predicted in that frame.
    On ManiSkill (``extra/tcp_pose``) with ``pd_ee_delta_pos`` actions:
    ``EndEffectorFrame(rotation="full", action_dims=[0, 1, 2], target_dims=3)``.

    Args:
        rotation: See [`PoseFrame`][fourierpc.frames.PoseFrame] (default ``"full"``).
        action_dims: See [`PoseFrame`][fourierpc.frames.PoseFrame].
        absolute_actions: See [`PoseFrame`][fourierpc.frames.PoseFrame].
        target_dims: See [`PoseFrame`][fourierpc.frames.PoseFrame].
        target_yaw_dim: See [`PoseFrame`][fourierpc.frames.PoseFrame].
    """

    pose_field = "ee_pose"


class BaseFrame(PoseFrame):
    """The robot base's frame, placed by ``Observation.base_pose`` (a mobile base turns about the vertical).

    Args:
        rotation: See [`PoseFrame`][fourierpc.frames.PoseFrame] (default ``"yaw"``: a base turns about the
            vertical axis only).
        action_dims: See [`PoseFrame`][fourierpc.frames.PoseFrame]; RoboCasa's end-effector deltas are
            already in the base frame, so the default is none.
        absolute_actions: See [`PoseFrame`][fourierpc.frames.PoseFrame].
        target_dims: See [`PoseFrame`][fourierpc.frames.PoseFrame].
        target_yaw_dim: See [`PoseFrame`][fourierpc.frames.PoseFrame].
    """

    pose_field = "base_pose"

    def __init__(
        self,
        rotation: str = "yaw",
        action_dims: Sequence[int] = (),
        absolute_actions: bool = False,
        target_dims: int = 0,
        target_yaw_dim: int | None = None,
    ) -> None:
        super().__init__(rotation, action_dims, absolute_actions, target_dims, target_yaw_dim)
