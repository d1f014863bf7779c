"""The precision task's scene: configuration, per-episode randomisation, solids and contact geometry.

World frame: metres, z up, the table top is the plane ``z = 0``; the robot stands at ``-x`` and looks
along ``+x``, so *left* is ``+y``. A fixture block of height ``fixture_height`` with ``num_slots`` square
slots (depth ``slot_depth``) along its own y axis stands on the table at a random position and yaw. The
floating end-effector holds a square peg of side ``peg_size``; its pose is the peg tip (the centre of the
peg's bottom face) and a yaw. A slot opening is ``peg_size + clearance`` wide, so the peg enters only when
its footprint lies inside the opening (offset and yaw together, exactly).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from fourierpc.integrations.precision.raycast import Boxes

__all__ = [
    "PrecisionConfig",
    "Scene",
    "fixture_boxes",
    "goal_texts",
    "peg_boxes",
    "sample_scene",
    "slot_names",
    "table_boxes",
]

_ORDINALS = ("first", "second", "third", "fourth", "fifth", "sixth")


@dataclass(frozen=True)
class PrecisionConfig:
    """Every parameter of the precision task (the env, its cameras and its preprocessing).

    Attributes:
        clearance: Opening minus peg size in metres (total, both sides): the peg enters a slot only when its
            footprint fits, i.e. within ``clearance / 2`` of the slot centre when perfectly aligned.
        num_slots: Slots in the fixture (1 to 6); the goal text names one of them.
        peg_size: Side of the square peg (m).
        peg_length: Length of the peg below the end-effector body (m).
        fixture_height: Height of the fixture's top surface (m).
        slot_depth: Depth of each slot (m).
        insert_depth: How far below the fixture top the peg tip must go in the goal slot (m).
        slot_spacing: Range of the extra gap between neighbouring slot openings (m), drawn per episode.
        fixture_wall: Width of the fixture's material in front of and behind the slots (m).
        fixture_xy_range: Half ranges of the fixture centre around ``fixture_center`` (m).
        fixture_center: Mean fixture centre ``(x, y)`` (m).
        fixture_yaw_range: The fixture yaw is drawn from ``[-range, range]`` (radians).
        start_low: Lower corner of the peg tip's start box ``(x, y, z)`` (m).
        start_high: Upper corner of the peg tip's start box (m).
        start_yaw_range: The peg's start yaw is drawn from ``[-range, range]`` (radians).
        max_step: Largest position change per step and axis (m).
        max_yaw_step: Largest yaw change per step (radians).
        max_episode_steps: Steps after which an episode is truncated.
        workspace_low: Lower corner of the box the peg tip is kept in (m).
        workspace_high: Upper corner of the box the peg tip is kept in (m).
        image_size: Width and height of each depth camera (pixels).
        fov_deg: Horizontal field of view of each camera (degrees).
        camera_eyes: Camera centres, one per camera (2 or 3 cameras).
        camera_target: Point all cameras look at.
        voxel_size: Voxel size of the point-cloud preprocessing (m).
        num_random: Random downsampling size before the voxel grid.
        max_depth: Depth beyond which pixels are dropped (m).
        crop_low: Lower corner of the workspace crop (m).
        crop_high: Upper corner of the workspace crop (m).
        table_margin: Points below ``table_margin`` (the table plane is ``z = 0``) are removed (m).
        observe_target: Also observe the goal slot's true pose as ``obs.target`` ``[x, y, fixture yaw]``
            (privileged state, for the oracle of ``precision_oracle.yaml``; see
            [`Scene.goal_target`][fourierpc.integrations.precision.Scene.goal_target]).
        pixel_jitter: Sub-pixel dithering of the depth cameras: every frame, each camera's pixel grid is
            shifted by an offset drawn uniformly from ``[-pixel_jitter, pixel_jitter]`` pixels in both image
            axes (the unprojection uses the same shifted grid, so points stay exact). 0: the fixed grid, so a
            static scene is sampled at the same surface points every frame.
    """

    clearance: float = 0.004
    num_slots: int = 3
    peg_size: float = 0.02
    peg_length: float = 0.07
    fixture_height: float = 0.05
    slot_depth: float = 0.035
    insert_depth: float = 0.02
    slot_spacing: tuple[float, float] = (0.025, 0.04)
    fixture_wall: float = 0.02
    fixture_xy_range: tuple[float, float] = (0.05, 0.08)
    fixture_center: tuple[float, float] = (0.05, 0.0)
    fixture_yaw_range: float = math.pi / 6
    start_low: tuple[float, float, float] = (-0.20, -0.15, 0.10)
    start_high: tuple[float, float, float] = (-0.10, 0.15, 0.16)
    start_yaw_range: float = math.pi / 4
    max_step: float = 0.01
    max_yaw_step: float = 0.08
    max_episode_steps: int = 80
    workspace_low: tuple[float, float, float] = (-0.30, -0.30, 0.0)
    workspace_high: tuple[float, float, float] = (0.30, 0.30, 0.25)
    image_size: int = 80
    fov_deg: float = 50.0
    camera_eyes: tuple[tuple[float, float, float], ...] = field(
        default=((-0.40, 0.32, 0.42), (-0.40, -0.32, 0.42), (0.36, 0.0, 0.46))
    )
    camera_target: tuple[float, float, float] = (-0.03, 0.0, 0.04)
    voxel_size: float = 0.005
    num_random: int = 32768
    max_depth: float = 2.0
    crop_low: tuple[float, float, float] = (-0.35, -0.35, -0.02)
    crop_high: tuple[float, float, float] = (0.35, 0.35, 0.40)
    table_margin: float = 0.005
    observe_target: bool = False
    pixel_jitter: float = 0.0

    def __post_init__(self) -> None:
        # Normalise sequences to tuples so configs built from YAML/JSON lists compare and hash equal.
        for name in ("slot_spacing", "fixture_xy_range", "fixture_center", "start_low", "start_high",
                     "workspace_low", "workspace_high", "camera_target", "crop_low", "crop_high"):  # fmt: skip
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        object.__setattr__(self, "camera_eyes", tuple(tuple(float(v) for v in e) for e in self.camera_eyes))
        problems = []
        if not 0.0 < self.clearance <= 0.05:
            problems.append(f"clearance must be in (0, 0.05] m, got {self.clearance}")
        if not 1 <= self.num_slots <= len(_ORDINALS):
            problems.append(f"num_slots must be in [1, {len(_ORDINALS)}], got {self.num_slots}")
        if not 0.0 < self.insert_depth < self.slot_depth < self.fixture_height:
            problems.append(
                f"need 0 < insert_depth ({self.insert_depth}) < slot_depth ({self.slot_depth}) "
                f"< fixture_height ({self.fixture_height})"
            )
        if self.peg_length <= self.slot_depth:
            problems.append(f"peg_length ({self.peg_length}) must exceed slot_depth ({self.slot_depth})")
        if min(self.peg_size, self.fixture_wall, self.max_step, self.max_yaw_step, self.voxel_size) <= 0:
            problems.append("peg_size, fixture_wall, max_step, max_yaw_step and voxel_size must be positive")
        if not 0.0 <= self.pixel_jitter <= 0.5:
            problems.append(f"pixel_jitter must be in [0, 0.5] pixels, got {self.pixel_jitter}")
        if self.slot_spacing[0] <= self.max_step or self.slot_spacing[1] < self.slot_spacing[0]:
            problems.append(f"slot_spacing must be a range (lo, hi) with lo > max_step, got {self.slot_spacing}")
        if self.fixture_wall <= self.max_step:
            problems.append(f"fixture_wall ({self.fixture_wall}) must exceed max_step ({self.max_step})")
        if not 2 <= len(self.camera_eyes) <= 4:
            problems.append(f"camera_eyes must hold 2 to 4 cameras, got {len(self.camera_eyes)}")
        if self.image_size < 8 or self.max_episode_steps < 1:
            problems.append("image_size must be >= 8 and max_episode_steps >= 1")
        if any(lo >= hi for lo, hi in zip(self.start_low, self.start_high)):
            problems.append(f"start_low {self.start_low} must lie below start_high {self.start_high}")
        if any(abs(v) >= 1.5 for v in (*self.workspace_low, *self.workspace_high, *self.crop_low, *self.crop_high)):
            problems.append("workspace and crop must stay within +-1.5 m (Fourier features are periodic at 4 m)")
        if problems:
            raise ValueError("PrecisionConfig: " + "; ".join(problems))

    @property
    def opening(self) -> float:
        """Side of a slot opening: ``peg_size + clearance``."""
        return self.peg_size + self.clearance

    def to_dict(self) -> dict:
        """JSON-able dict of every field (tuples become lists)."""
        out = asdict(self)
        return {k: ([list(e) for e in v] if k == "camera_eyes" else list(v) if isinstance(v, tuple) else v)
                for k, v in out.items()}  # fmt: skip


def slot_names(num_slots: int) -> list[str]:
    """Names of the slots from right (``-y``) to left (``+y``).

    Args:
        num_slots: Number of slots.

    Returns:
        ``["right", "middle", "left"]`` for three slots, ``["right", "left"]`` for two, ``["only"]`` for one,
        and ordinals counted from the left otherwise (``"second from the left"``).
    """
    if num_slots == 1:
        return ["only"]
    if num_slots == 2:
        return ["right", "left"]
    if num_slots == 3:
        return ["right", "middle", "left"]
    names = [f"{_ORDINALS[num_slots - 1 - i]} from the left" for i in range(num_slots)]
    names[-1], names[0] = "leftmost", "rightmost"
    return names


def goal_texts(num_slots: int) -> list[str]:
    """Goal texts, one per slot, in slot order (right to left).

    Args:
        num_slots: Number of slots.

    Returns:
        E.g. ``"insert the peg into the left slot"``.
    """
    if num_slots == 1:
        return ["insert the peg into the slot"]
    return [f"insert the peg into the {name} slot" for name in slot_names(num_slots)]


@dataclass(frozen=True)
class Scene:
    """One episode's randomised layout (privileged state for the expert; never observed directly).

    Attributes:
        fixture_xy: Fixture centre on the table ``(x, y)``.
        fixture_yaw: Fixture yaw (radians).
        slot_offsets: Slot centres along the fixture's own y axis ``[num_slots]``, increasing (right to left).
        fixture_half: Half size of the fixture footprint in its own frame ``(hx, hy)``.
        goal_index: Index of the goal slot into ``slot_offsets``.
        start_tip: Peg tip start position ``(x, y, z)``.
        start_yaw: Peg start yaw.
    """

    fixture_xy: tuple[float, float]
    fixture_yaw: float
    slot_offsets: tuple[float, ...]
    fixture_half: tuple[float, float]
    goal_index: int
    start_tip: tuple[float, float, float]
    start_yaw: float

    def slot_world(self, index: int) -> tuple[float, float]:
        """World ``(x, y)`` of a slot's centre."""
        c, s = math.cos(self.fixture_yaw), math.sin(self.fixture_yaw)
        off = self.slot_offsets[index]
        return (self.fixture_xy[0] - s * off, self.fixture_xy[1] + c * off)

    def goal_target(self) -> np.ndarray:
        """The goal slot's pose ``[x, y, fixture yaw]`` float32 (the privileged target of the oracle)."""
        gx, gy = self.slot_world(self.goal_index)
        return np.array([gx, gy, self.fixture_yaw], dtype=np.float32)

    def to_local(self, x: float, y: float) -> tuple[float, float]:
        """World ``(x, y)`` to the fixture's own frame."""
        dx, dy = x - self.fixture_xy[0], y - self.fixture_xy[1]
        c, s = math.cos(self.fixture_yaw), math.sin(self.fixture_yaw)
        return (c * dx + s * dy, -s * dx + c * dy)

    def to_dict(self) -> dict:
        """JSON-able dict of the layout."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def sample_scene(config: PrecisionConfig, rng: np.random.Generator, goal_index: int | None = None) -> Scene:
    """Draw an episode layout.

    Args:
        config: Task parameters.
        rng: Random generator (the only source of randomness).
        goal_index: Force the goal slot (``None`` draws it uniformly).

    Returns:
        The scene.
    """
    n = config.num_slots
    o = config.opening
    gaps = rng.uniform(config.slot_spacing[0], config.slot_spacing[1], size=max(n - 1, 0)) + o
    offsets = np.concatenate([[0.0], np.cumsum(gaps)])
    end_wall = rng.uniform(config.slot_spacing[0], config.slot_spacing[1])
    offsets -= offsets.mean()
    half_y = float(offsets[-1] + o / 2 + end_wall)
    half_x = o / 2 + config.fixture_wall
    cx = config.fixture_center[0] + rng.uniform(-config.fixture_xy_range[0], config.fixture_xy_range[0])
    cy = config.fixture_center[1] + rng.uniform(-config.fixture_xy_range[1], config.fixture_xy_range[1])
    yaw = rng.uniform(-config.fixture_yaw_range, config.fixture_yaw_range)
    g = int(rng.integers(n)) if goal_index is None else int(goal_index)
    if not 0 <= g < n:
        raise ValueError(f"sample_scene: goal_index must be in [0, {n}), got {goal_index}")
    start = rng.uniform(config.start_low, config.start_high)
    start_yaw = rng.uniform(-config.start_yaw_range, config.start_yaw_range)
    return Scene(
        fixture_xy=(float(cx), float(cy)),
        fixture_yaw=float(yaw),
        slot_offsets=tuple(float(v) for v in offsets),
        fixture_half=(float(half_x), half_y),
        goal_index=g,
        start_tip=(float(start[0]), float(start[1]), float(start[2])),
        start_yaw=float(start_yaw),
    )


def table_boxes() -> Boxes:
    """The table: a 1.2 m square slab whose top is ``z = 0``."""
    return Boxes(np.array([[0.0, 0.0, -0.025]]), np.array([[0.6, 0.6, 0.025]]), np.zeros(1))


def fixture_boxes(config: PrecisionConfig, scene: Scene) -> Boxes:
    """The fixture as boxes: a base under the slots and a top layer with square holes cut into it.

    Args:
        config: Task parameters.
        scene: Episode layout.

    Returns:
        The fixture's boxes (world frame).
    """
    hx, hy = scene.fixture_half
    o2 = config.opening / 2
    top, floor = config.fixture_height, config.fixture_height - config.slot_depth
    local: list[tuple[float, float, float, float, float, float]] = []  # (x0, x1, y0, y1, z0, z1)
    local.append((-hx, hx, -hy, hy, 0.0, floor))
    edges = [-hy] + [e for off in scene.slot_offsets for e in (off - o2, off + o2)] + [hy]
    for y0, y1 in zip(edges[0::2], edges[1::2]):  # material between (and beyond) the openings
        local.append((-hx, hx, y0, y1, floor, top))
    for off in scene.slot_offsets:  # material in front of and behind each opening
        local.append((-hx, -o2, off - o2, off + o2, floor, top))
        local.append((o2, hx, off - o2, off + o2, floor, top))
    arr = np.asarray(local)
    centers_local = np.stack([(arr[:, 0] + arr[:, 1]) / 2, (arr[:, 2] + arr[:, 3]) / 2, (arr[:, 4] + arr[:, 5]) / 2], 1)
    half = np.stack([(arr[:, 1] - arr[:, 0]) / 2, (arr[:, 3] - arr[:, 2]) / 2, (arr[:, 5] - arr[:, 4]) / 2], 1)
    c, s = math.cos(scene.fixture_yaw), math.sin(scene.fixture_yaw)
    centers = np.stack(
        [
            scene.fixture_xy[0] + c * centers_local[:, 0] - s * centers_local[:, 1],
            scene.fixture_xy[1] + s * centers_local[:, 0] + c * centers_local[:, 1],
            centers_local[:, 2],
        ],
        1,
    )
    return Boxes(centers, half, np.full(len(local), scene.fixture_yaw))


def peg_boxes(config: PrecisionConfig, tip: np.ndarray, yaw: float) -> Boxes:
    """The held peg and the end-effector body above it.

    Args:
        config: Task parameters.
        tip: Peg tip ``(x, y, z)`` (centre of the peg's bottom face).
        yaw: End-effector yaw.

    Returns:
        Two boxes: the peg, then the end-effector body (``0.03 x 0.06 x 0.025`` m).
    """
    x, y, z = (float(v) for v in tip)
    p2, length = config.peg_size / 2, config.peg_length
    body = (0.015, 0.03, 0.0125)
    return Boxes(
        np.array([[x, y, z + length / 2], [x, y, z + length + body[2]]]),
        np.array([[p2, p2, length / 2], list(body)]),
        np.array([yaw, yaw]),
    )
