"""The observation type shared by every part of fourierpc.

Conventions (used everywhere in the package):

* Points are in the **world frame**, metres, ``float32``.
* A batch of point clouds is padded to ``[B, N, 3]``; ``lengths[b]`` says how many leading points of
  cloud ``b`` are real. ``lengths=None`` means every cloud holds all ``N`` points. Padding values are
  never read by any operation (they are usually zeros).
* Images are channel-first: ``rgb`` is ``[B, V, 3, H, W]`` (``uint8`` 0..255 or float 0..1) for ``V``
  cameras, ``point_maps`` is ``[B, V, 3, H, W]`` world coordinates in metres per pixel (zeros where a
  pixel has no valid depth).
* Poses (``ee_pose``, ``base_pose``) are ``[B, 7]``: position ``x, y, z`` in metres and a unit quaternion
  ``w, x, y, z`` (scalar first), world frame. They place a coordinate frame
  ([`fourierpc.frames`][fourierpc.frames]) and are not policy inputs by themselves.
* With an observation history of ``T > 1`` frames the leading dimension is ``B * T`` (frames of one
  sample are contiguous, oldest first); the policy regroups tokens per sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

__all__ = ["POSE_FIELDS", "VECTOR_FIELDS", "Observation"]

POSE_FIELDS = ("ee_pose", "base_pose")
"""The optional pose fields of an observation (``[B, 7]`` each)."""

VECTOR_FIELDS = ("proprio", "target", *POSE_FIELDS)
"""The optional per-frame vector fields (``[B, D]``), stored and batched alike by every datamodule."""


@dataclass
class Observation:
    """A batch of robot observations.

    Attributes:
        points: World-frame point clouds ``[B, N, 3]`` (padded when clouds differ in size).
        lengths: Number of valid points per cloud ``[B]`` (``int64``), or ``None`` when all are full.
        rgb: Optional camera images ``[B, V, 3, H, W]``.
        point_maps: Optional per-camera point maps ``[B, V, 3, H, W]`` (world frame, metres).
        proprio: Optional proprioception ``[B, P]`` (e.g. end-effector pose, gripper state).
        target: Optional extra goal vector ``[B, G]`` (e.g. a target position for tasks that encode
            their target by colour, as ManiSkill's PushCube does).
        ee_pose: Optional end-effector pose ``[B, 7]`` (position, quaternion ``w, x, y, z``), read by
            [`EndEffectorFrame`][fourierpc.frames.EndEffectorFrame].
        base_pose: Optional robot-base pose ``[B, 7]``, read by [`BaseFrame`][fourierpc.frames.BaseFrame].

    Example:
        >>> import torch
        >>> obs = Observation(points=torch.zeros(2, 5, 3), lengths=torch.tensor([5, 3]))
        >>> obs.batch_size
        2
        >>> obs.mask().sum(dim=1).tolist()
        [5, 3]
    """

    points: Tensor
    lengths: Tensor | None = None
    rgb: Tensor | None = None
    point_maps: Tensor | None = None
    proprio: Tensor | None = None
    target: Tensor | None = None
    ee_pose: Tensor | None = None
    base_pose: Tensor | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.points, Tensor):
            raise TypeError(f"Observation.points must be a torch.Tensor, got {type(self.points).__name__}")
        if self.points.ndim != 3 or self.points.shape[-1] != 3:
            raise ValueError(f"Observation.points must have shape [B, N, 3], got {tuple(self.points.shape)}")
        b = self.points.shape[0]
        if self.lengths is not None:
            if self.lengths.shape != (b,):
                raise ValueError(f"Observation.lengths must have shape [B]=({b},), got {tuple(self.lengths.shape)}")
        for name in ("rgb", "point_maps"):
            value = getattr(self, name)
            if value is not None and (value.ndim != 5 or value.shape[0] != b or value.shape[2] != 3):
                raise ValueError(f"Observation.{name} must have shape [B, V, 3, H, W], got {tuple(value.shape)}")
        for name in VECTOR_FIELDS:
            value = getattr(self, name)
            if value is not None and (value.ndim != 2 or value.shape[0] != b):
                raise ValueError(f"Observation.{name} must have shape [B, D] with B={b}, got {tuple(value.shape)}")
            if name in POSE_FIELDS and value is not None and value.shape[1] != 7:
                raise ValueError(
                    f"Observation.{name} must have shape [B, 7] (x, y, z, qw, qx, qy, qz), got {tuple(value.shape)}"
                )

    @property
    def batch_size(self) -> int:
        """Number of observations in the batch."""
        return int(self.points.shape[0])

    @property
    def device(self) -> torch.device:
        """Device of the point tensor."""
        return self.points.device

    def mask(self) -> Tensor:
        """Validity mask of the padded points.

        Returns:
            Boolean tensor ``[B, N]``, ``True`` for real points.
        """
        b, n, _ = self.points.shape
        if self.lengths is None:
            return torch.ones(b, n, dtype=torch.bool, device=self.points.device)
        return torch.arange(n, device=self.points.device)[None, :] < self.lengths.to(self.points.device)[:, None]

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Observation:
        """Move every tensor to ``device``.

        Args:
            device: Target device.
            non_blocking: Passed to ``Tensor.to``.

        Returns:
            A new observation on ``device``.
        """
        kwargs = {}
        for f in fields(self):
            value = getattr(self, f.name)
            kwargs[f.name] = value.to(device, non_blocking=non_blocking) if isinstance(value, Tensor) else value
        return Observation(**kwargs)

    def replace(self, **changes: Tensor | None) -> Observation:
        """Return a copy with some fields replaced.

        Args:
            **changes: Field names and their new values.

        Returns:
            The new observation.
        """
        return replace(self, **changes)

    def __getitem__(self, index: int | slice | Tensor) -> Observation:
        """Select a sub-batch (keeps the batch dimension for integer indices)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        kwargs = {}
        for f in fields(self):
            value = getattr(self, f.name)
            kwargs[f.name] = value[index] if isinstance(value, Tensor) else value
        return Observation(**kwargs)

    @staticmethod
    def collate(observations: Sequence[Observation]) -> Observation:
        """Concatenate observations along the batch dimension, padding point clouds.

        Clouds of different sizes are zero-padded to the largest ``N`` and ``lengths`` records the real
        sizes.

        Args:
            observations: Observations to join (each with any batch size).

        Returns:
            One padded batch.

        Raises:
            ValueError: If ``observations`` is empty or the optional fields are set in only some of them.
        """
        if not observations:
            raise ValueError("Observation.collate needs at least one observation")
        n_max = max(o.points.shape[1] for o in observations)
        pts, lens = [], []
        for o in observations:
            b, n, _ = o.points.shape
            lens.append(o.lengths if o.lengths is not None else torch.full((b,), n, dtype=torch.long))
            if n < n_max:
                pad = o.points.new_zeros(b, n_max - n, 3)
                pts.append(torch.cat([o.points, pad], dim=1))
            else:
                pts.append(o.points)
        out: dict[str, Tensor | None] = {
            "points": torch.cat(pts),
            "lengths": torch.cat([ln.to(torch.long).cpu() for ln in lens]).to(observations[0].points.device),
        }
        for f in fields(Observation):
            if f.name in ("points", "lengths"):
                continue
            values = [getattr(o, f.name) for o in observations]
            present = [v is not None for v in values]
            if all(present):
                out[f.name] = torch.cat(values)  # type: ignore[arg-type]
            elif any(present):
                raise ValueError(f"Observation.collate: field {f.name!r} is set in some observations but not all")
            else:
                out[f.name] = None
        return Observation(**out)  # type: ignore[arg-type]
