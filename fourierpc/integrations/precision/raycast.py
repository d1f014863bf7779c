"""Batched ray casting of yawed boxes and pinhole cameras (OpenCV axes), in torch.

Every solid of the precision task is a box that is axis-aligned in its own frame and rotated by a yaw
about the world z axis. [`raycast_boxes`][fourierpc.integrations.precision.raycast.raycast_boxes] intersects all
rays with all boxes at once by the slab method and keeps the nearest hit, so a depth image is a handful of
tensor operations whatever its size.

Camera rays are built so that their camera-frame z component is 1: the ray parameter of a hit *is* the
z-depth a depth camera reports, and unprojecting that depth with the same intrinsics gives the hit point
back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "Boxes",
    "box_corners",
    "camera_rays",
    "intrinsics_from_fov",
    "look_at",
    "pixel_window_indices",
    "raycast_boxes",
]


@dataclass(frozen=True)
class Boxes:
    """A set of yawed boxes.

    Attributes:
        centers: Box centres ``[K, 3]`` (world frame, metres).
        half_extents: Half sizes along the box's own axes ``[K, 3]`` (all positive).
        yaws: Rotation of each box about the world z axis ``[K]`` (radians).
    """

    centers: np.ndarray
    half_extents: np.ndarray
    yaws: np.ndarray

    def __post_init__(self) -> None:
        k = np.asarray(self.centers).shape[0] if np.asarray(self.centers).ndim == 2 else -1
        if np.asarray(self.centers).shape != (k, 3) or np.asarray(self.half_extents).shape != (k, 3):
            raise ValueError(
                f"Boxes: centers and half_extents must both be [K, 3], got {np.shape(self.centers)} "
                f"and {np.shape(self.half_extents)}"
            )
        if np.asarray(self.yaws).shape != (k,):
            raise ValueError(f"Boxes: yaws must be [K]=({k},), got {np.shape(self.yaws)}")
        if np.any(np.asarray(self.half_extents) <= 0):
            raise ValueError("Boxes: every half extent must be positive")

    def __len__(self) -> int:
        return int(np.asarray(self.centers).shape[0])

    @staticmethod
    def concat(parts: Sequence[Boxes]) -> Boxes:
        """Join several box sets into one.

        Args:
            parts: Box sets.

        Returns:
            One set holding every box in order.
        """
        return Boxes(
            centers=np.concatenate([np.asarray(p.centers, dtype=np.float64) for p in parts]),
            half_extents=np.concatenate([np.asarray(p.half_extents, dtype=np.float64) for p in parts]),
            yaws=np.concatenate([np.asarray(p.yaws, dtype=np.float64) for p in parts]),
        )

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points to every box (negative inside).

        Args:
            points: Points ``[N, 3]``.

        Returns:
            Distances ``[N, K]``.
        """
        c = np.asarray(self.centers, dtype=np.float64)
        h = np.asarray(self.half_extents, dtype=np.float64)
        cos, sin = np.cos(self.yaws), np.sin(self.yaws)
        rel = np.asarray(points, dtype=np.float64)[:, None, :] - c[None]  # [N, K, 3]
        local = np.stack(
            [cos * rel[..., 0] + sin * rel[..., 1], -sin * rel[..., 0] + cos * rel[..., 1], rel[..., 2]], axis=-1
        )
        q = np.abs(local) - h[None]
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0.0)
        return outside + inside


def raycast_boxes(origins: Tensor, directions: Tensor, boxes: Boxes) -> tuple[Tensor, Tensor]:
    """Nearest intersection of every ray with a set of yawed boxes (slab method, batched).

    Rays start at ``origins`` and run along ``directions`` (not necessarily unit length); a hit at
    parameter ``t`` lies at ``origin + t * direction``. Only hits with ``t > 0`` count; a ray that starts
    inside a box hits that box where it leaves it.

    Args:
        origins: Ray origins ``[R, 3]`` (or ``[3]``, shared by all rays).
        directions: Ray directions ``[R, 3]``.
        boxes: The solids.

    Returns:
        ``(t [R], index [R])``: the ray parameter of the nearest hit (``inf`` where a ray hits nothing) and
        the index of the box hit (``-1`` for none).

    Raises:
        ValueError: If a shape is wrong.
    """
    if directions.ndim != 2 or directions.shape[-1] != 3:
        raise ValueError(f"raycast_boxes: directions must be [R, 3], got {tuple(directions.shape)}")
    if origins.shape not in ((3,), tuple(directions.shape)):
        raise ValueError(f"raycast_boxes: origins must be [3] or [R, 3]=like directions, got {tuple(origins.shape)}")
    dtype, device = directions.dtype, directions.device
    r = directions.shape[0]
    if len(boxes) == 0:
        return torch.full((r,), math.inf, dtype=dtype, device=device), torch.full((r,), -1, device=device)
    c = torch.as_tensor(np.asarray(boxes.centers), dtype=dtype, device=device)  # [K, 3]
    h = torch.as_tensor(np.asarray(boxes.half_extents), dtype=dtype, device=device)  # [K, 3]
    yaw = torch.as_tensor(np.asarray(boxes.yaws), dtype=dtype, device=device)  # [K]
    cos, sin = torch.cos(yaw)[None], torch.sin(yaw)[None]  # [1, K]
    o = origins.reshape(-1, 3)
    ox, oy, oz = (o[:, i : i + 1] - c[None, :, i] for i in range(3))  # [R or 1, K]
    dx, dy, dz = (directions[:, i : i + 1] for i in range(3))  # [R, 1]
    # Box frame (rotation by -yaw about z): x' = c x + s y, y' = -s x + c y, z' = z.
    o_local = (cos * ox + sin * oy, cos * oy - sin * ox, oz)
    d_local = (cos * dx + sin * dy, cos * dy - sin * dx, dz.expand(-1, len(boxes)))
    tiny = torch.finfo(dtype).tiny
    t_near: Tensor | None = None
    t_far: Tensor | None = None
    for axis in range(3):  # three slabs; every op is over all rays x all boxes
        d = d_local[axis]
        inv = 1.0 / torch.where(d.abs() < tiny, torch.full_like(d, tiny), d)
        t1 = (-h[None, :, axis] - o_local[axis]) * inv
        t2 = (h[None, :, axis] - o_local[axis]) * inv
        lo, hi = torch.minimum(t1, t2), torch.maximum(t1, t2)
        t_near = lo if t_near is None else torch.maximum(t_near, lo)
        t_far = hi if t_far is None else torch.minimum(t_far, hi)
    assert t_near is not None and t_far is not None
    t_hit = torch.where(t_near > 0, t_near, t_far)
    hit = (t_far >= t_near) & (t_hit > 0)
    t_hit = torch.where(hit, t_hit, torch.full_like(t_hit, math.inf))
    t_min, index = t_hit.min(dim=-1)
    index = torch.where(torch.isfinite(t_min), index, torch.full_like(index, -1))
    return t_min, index


def intrinsics_from_fov(width: int, height: int, fov_deg: float) -> np.ndarray:
    """Pinhole intrinsics with square pixels and the principal point at the image centre.

    Args:
        width: Image width in pixels.
        height: Image height in pixels.
        fov_deg: Horizontal field of view in degrees.

    Returns:
        ``K`` ``[3, 3]`` float64.
    """
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"intrinsics_from_fov: fov_deg must be in (0, 180), got {fov_deg}")
    f = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world transform of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The camera's z axis points at the target, x to the right of the image and y down.

    Args:
        eye: Camera centre (world frame).
        target: Point the optical axis passes through.
        up: World direction that appears up in the image.

    Returns:
        ``[4, 4]`` float64 matrix ``[[R, eye], [0, 1]]`` whose columns of ``R`` are the camera axes.

    Raises:
        ValueError: If ``eye`` equals ``target`` or the view direction is parallel to ``up``.
    """
    eye_v, target_v, up_v = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    forward = target_v - eye_v
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up_v)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = right, down, forward, eye_v
    return out


def camera_rays(
    intrinsics: np.ndarray, cam2world: np.ndarray, height: int, width: int, pixel_center: float = 0.5
) -> tuple[Tensor, Tensor]:
    """World-frame rays through every pixel centre of pinhole cameras.

    Args:
        intrinsics: ``K`` ``[V, 3, 3]``.
        cam2world: Camera-to-world transforms ``[V, 4, 4]`` (OpenCV axes).
        height: Image height ``H``.
        width: Image width ``W``.
        pixel_center: Offset of the pixel centre (0.5, as ``fourierpc.geometry.depth_to_points`` assumes).

    Returns:
        ``(origins [V*H*W, 3], directions [V*H*W, 3])`` float32, row-major per view; each direction has
        camera-frame z = 1, so a hit's ray parameter equals its z-depth.
    """
    k = np.asarray(intrinsics, dtype=np.float64)
    t = np.asarray(cam2world, dtype=np.float64)
    v = k.shape[0]
    us, vs = np.meshgrid(np.arange(width) + pixel_center, np.arange(height) + pixel_center)
    pix = np.stack([us, vs, np.ones_like(us)], axis=-1).reshape(-1, 3)  # [HW, 3]
    cam = pix @ np.linalg.inv(k).transpose(0, 2, 1)  # [V, HW, 3]
    cam = cam / cam[..., 2:3]
    world = cam @ t[:, :3, :3].transpose(0, 2, 1)
    origins = np.broadcast_to(t[:, None, :3, 3], world.shape)
    return (
        torch.from_numpy(np.ascontiguousarray(origins.reshape(-1, 3), dtype=np.float32)),
        torch.from_numpy(np.ascontiguousarray(world.reshape(v * height * width, 3), dtype=np.float32)),
    )


def box_corners(boxes: Boxes) -> np.ndarray:
    """The eight corners of every box ``[K, 8, 3]`` (world frame)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    local = signs[None] * np.asarray(boxes.half_extents, dtype=np.float64)[:, None, :]  # [K, 8, 3]
    c, s = np.cos(boxes.yaws)[:, None], np.sin(boxes.yaws)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + np.asarray(boxes.centers, dtype=np.float64)[:, None, :]


def pixel_window_indices(
    boxes: Boxes, intrinsics: np.ndarray, cam2world: np.ndarray, height: int, width: int, pixel_center: float = 0.5
) -> Tensor:
    """Indices of the pixels whose rays may hit the boxes (into the ``V*H*W`` rays of `camera_rays`).

    Per view, the pixel rectangle around the boxes' projected corners.

    A ray through a pixel centre can only hit a box if the centre lies in the projection of the box's
    convex hull, which lies inside the rectangle spanned by the projected corners; one pixel of margin is
    added. A view in which a corner lies behind the camera falls back to all its pixels.

    Args:
        boxes: The boxes to cover.
        intrinsics: ``[V, 3, 3]``.
        cam2world: ``[V, 4, 4]`` (OpenCV axes).
        height: Image height.
        width: Image width.
        pixel_center: Offset of the pixel centre.

    Returns:
        ``int64`` indices, sorted within each view.
    """
    corners = box_corners(boxes).reshape(-1, 3)
    out = []
    for view in range(intrinsics.shape[0]):  # one small rectangle per camera
        rot, eye = cam2world[view, :3, :3], cam2world[view, :3, 3]
        cam = (corners - eye) @ rot  # world -> camera: R^T (p - t)
        if np.any(cam[:, 2] <= 1e-6):
            u0, u1, v0, v1 = 0, width - 1, 0, height - 1
        else:
            pix = cam @ intrinsics[view].T
            u, v = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
            u0 = max(int(math.floor(u.min() - pixel_center)) - 1, 0)
            u1 = min(int(math.ceil(u.max() - pixel_center)) + 1, width - 1)
            v0 = max(int(math.floor(v.min() - pixel_center)) - 1, 0)
            v1 = min(int(math.ceil(v.max() - pixel_center)) + 1, height - 1)
        if u0 > u1 or v0 > v1:
            continue
        rows = torch.arange(v0, v1 + 1)
        cols = torch.arange(u0, u1 + 1)
        out.append((view * height * width + rows[:, None] * width + cols[None, :]).reshape(-1))
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.long)
