"""Kinematic contact dynamics of the held peg against the fixture (no physics engine).

The peg is a square prism of side ``peg_size`` whose tip (bottom-face centre) is at ``(x, y, z)`` with
yaw ``yaw``. A pose is *free* when the peg does not penetrate the table or the fixture:

* ``z >= 0`` always (the table);
* at or above the fixture top (``z >= fixture_height``) every pose is free;
* below it, either the peg's footprint lies inside one slot opening (and the tip is above that slot's
  floor), or the footprint does not overlap the fixture's footprint at all (the peg is beside it).

The footprint test is exact for a square in a square: a peg at offset ``(u, v)`` from a slot centre with
yaw ``a`` relative to the fixture fits iff ``|u| + e <= o/2`` and ``|v| + e <= o/2`` with
``e = peg_size/2 (|cos a| + |sin a|)`` and ``o = peg_size + clearance``. The fixture overlap uses the
separating-axis test of two rectangles.

A step moves yaw, then ``(x, y)``, then ``z``; each partial move that would leave the free set is cut back
by bisection to the last free fraction, so the peg rests on the fixture top when misaligned and slides
along a slot's walls once inside.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from fourierpc.integrations.precision.scene import PrecisionConfig, Scene

__all__ = ["PegState", "footprint_extent", "is_free", "overlaps_fixture", "slot_containing", "step_peg"]

_BISECT_STEPS = 14


class PegState:
    """Pose of the peg tip: position ``(x, y, z)`` and yaw.

    Args:
        x: Tip x (m).
        y: Tip y (m).
        z: Tip z (m).
        yaw: Yaw about world z (radians).
    """

    __slots__ = ("x", "y", "yaw", "z")

    def __init__(self, x: float, y: float, z: float, yaw: float) -> None:
        self.x, self.y, self.z, self.yaw = float(x), float(y), float(z), float(yaw)

    def as_array(self) -> np.ndarray:
        """``[x, y, z, yaw]`` float64."""
        return np.array([self.x, self.y, self.z, self.yaw])

    def copy(self) -> PegState:
        """An independent copy."""
        return PegState(self.x, self.y, self.z, self.yaw)

    def __repr__(self) -> str:
        return f"PegState(x={self.x:.5f}, y={self.y:.5f}, z={self.z:.5f}, yaw={self.yaw:.4f})"


def footprint_extent(peg_size: float, relative_yaw: float) -> float:
    """Half size of the axis-aligned box around a square of side ``peg_size`` rotated by ``relative_yaw``."""
    return 0.5 * peg_size * (abs(math.cos(relative_yaw)) + abs(math.sin(relative_yaw)))


def slot_containing(config: PrecisionConfig, scene: Scene, x: float, y: float, yaw: float) -> int:
    """Index of the slot whose opening contains the peg's footprint, or ``-1``.

    Args:
        config: Task parameters.
        scene: Episode layout.
        x: Tip x.
        y: Tip y.
        yaw: Peg yaw.

    Returns:
        The slot index (into ``scene.slot_offsets``) or ``-1``.
    """
    u, v = scene.to_local(x, y)
    e = footprint_extent(config.peg_size, yaw - scene.fixture_yaw)
    half = config.opening / 2
    if abs(u) + e > half:
        return -1
    for i, off in enumerate(scene.slot_offsets):
        if abs(v - off) + e <= half:
            return i
    return -1


def overlaps_fixture(config: PrecisionConfig, scene: Scene, x: float, y: float, yaw: float) -> bool:
    """Whether the peg's footprint overlaps the fixture's footprint (separating-axis test, touching = no).

    Args:
        config: Task parameters.
        scene: Episode layout.
        x: Tip x.
        y: Tip y.
        yaw: Peg yaw.

    Returns:
        ``True`` when the two rectangles overlap with positive area.
    """
    u, v = scene.to_local(x, y)
    a = yaw - scene.fixture_yaw
    ca, sa = abs(math.cos(a)), abs(math.sin(a))
    p2 = config.peg_size / 2
    hx, hy = scene.fixture_half
    e = p2 * (ca + sa)
    if abs(u) >= hx + e or abs(v) >= hy + e:  # fixture axes
        return False
    c, s = math.cos(a), math.sin(a)
    if abs(u * c + v * s) >= p2 + hx * ca + hy * sa:  # peg's first axis
        return False
    return abs(-u * s + v * c) < p2 + hx * sa + hy * ca  # peg's second axis


def is_free(config: PrecisionConfig, scene: Scene, x: float, y: float, z: float, yaw: float) -> bool:
    """Whether a peg pose penetrates nothing (see the module docstring).

    Args:
        config: Task parameters.
        scene: Episode layout.
        x: Tip x.
        y: Tip y.
        z: Tip z.
        yaw: Peg yaw.

    Returns:
        ``True`` for a free pose.
    """
    if z < 0.0:
        return False
    top = config.fixture_height
    if z >= top:
        return True
    if slot_containing(config, scene, x, y, yaw) >= 0:
        return z >= top - config.slot_depth
    return not overlaps_fixture(config, scene, x, y, yaw)


def _bisect(free_at: Callable[[float], bool]) -> float:
    """Largest fraction in ``[0, 1]`` with ``free_at`` true, assuming ``free_at(0)`` holds."""
    if free_at(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if free_at(mid):
            lo = mid
        else:
            hi = mid
    return lo


def clip_action(config: PrecisionConfig, action: np.ndarray) -> np.ndarray:
    """Clip an action ``(dx, dy, dz, dyaw)`` to the per-step limits.

    Args:
        config: Task parameters.
        action: Raw action ``[4]``.

    Returns:
        The clipped float64 action.

    Raises:
        ValueError: If the action is not 4 finite numbers.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (4,):
        raise ValueError(f"precision env: action must have 4 values (dx, dy, dz, dyaw), got shape {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"precision env: action must be finite, got {a.tolist()}")
    m, my = config.max_step, config.max_yaw_step
    return np.clip(a, [-m, -m, -m, -my], [m, m, m, my])


def step_peg(config: PrecisionConfig, scene: Scene, state: PegState, action: np.ndarray) -> PegState:
    """Apply one clipped action with contact: yaw, then ``(x, y)``, then ``z``.

    Args:
        config: Task parameters.
        scene: Episode layout.
        state: Current (free) pose.
        action: ``(dx, dy, dz, dyaw)``; clipped to the per-step limits.

    Returns:
        The new free pose (``state`` is not modified).
    """
    dx, dy, dz, dyaw = clip_action(config, action)
    lo, hi = config.workspace_low, config.workspace_high
    s = state.copy()
    if dyaw != 0.0:
        f = _bisect(lambda t: is_free(config, scene, s.x, s.y, s.z, s.yaw + t * dyaw))
        s.yaw = s.yaw + f * dyaw
    tx = min(max(s.x + dx, lo[0]), hi[0]) - s.x
    ty = min(max(s.y + dy, lo[1]), hi[1]) - s.y
    if tx != 0.0 or ty != 0.0:
        f = _bisect(lambda t: is_free(config, scene, s.x + t * tx, s.y + t * ty, s.z, s.yaw))
        s.x, s.y = s.x + f * tx, s.y + f * ty
    tz = min(max(s.z + dz, lo[2]), hi[2]) - s.z
    if tz != 0.0:
        f = _bisect(lambda t: is_free(config, scene, s.x, s.y, s.z + t * tz, s.yaw))
        s.z = s.z + f * tz
    # Keep yaw in (-pi, pi] so proprioception stays bounded over long episodes.
    if abs(s.yaw) > math.pi:
        s.yaw = math.atan2(math.sin(s.yaw), math.cos(s.yaw))
    return s
