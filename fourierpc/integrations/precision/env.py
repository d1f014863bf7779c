"""`PrecisionEnv`: the built-in peg-in-slot task behind the [`Env`][fourierpc.sim.Env] protocol.

Each step renders z-depth images from the virtual cameras by ray casting the scene's boxes, unprojects
and preprocesses them with [`PointCloudPreprocessor`][fourierpc.geometry.PointCloudPreprocessor] (the
same pipeline the datamodules and real robots use) and returns an
[`Observation`][fourierpc.Observation] with the fused cloud and the proprioception
``[x, y, z, cos(yaw), sin(yaw)]`` of the peg tip. The table and fixture do not move during an episode,
so their depth is cast once per reset and each step only casts the two moving boxes (peg and
end-effector body).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.precision.dynamics import PegState, slot_containing, step_peg
from fourierpc.integrations.precision.raycast import (
    Boxes,
    camera_rays,
    intrinsics_from_fov,
    look_at,
    pixel_window_indices,
    raycast_boxes,
)
from fourierpc.integrations.precision.scene import (
    PrecisionConfig,
    Scene,
    fixture_boxes,
    goal_texts,
    peg_boxes,
    sample_scene,
    table_boxes,
)
from fourierpc.types import Observation

__all__ = ["PrecisionEnv", "make_preprocessor", "torch_threads"]

_COLORS = {
    "table": (0.78, 0.74, 0.68),
    "fixture": (0.35, 0.50, 0.72),
    "peg": (0.93, 0.55, 0.20),
    "body": (0.30, 0.30, 0.33),
}
_BACKGROUND = (0.95, 0.95, 0.97)


@contextmanager
def torch_threads(num: int | None) -> Iterator[None]:
    """Run a block with ``num`` torch threads, then restore the previous count (``None``: unchanged).

    The env's tensors are small; several threads only add overhead, and on a busy machine they make
    rendering an order of magnitude slower, so the env renders on one thread by default.
    """
    if num is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(num)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def make_preprocessor(config: PrecisionConfig) -> PointCloudPreprocessor:
    """The point-cloud preprocessing of the precision task.

    Args:
        config: Task parameters (crop, table margin, voxel size, ...).

    Returns:
        A preprocessor that crops to the workspace and removes the table plane ``z = 0``.
    """
    return PointCloudPreprocessor(
        max_depth=config.max_depth,
        crop_min=config.crop_low,
        crop_max=config.crop_high,
        table_height=0.0,
        table_margin=config.table_margin,
        num_random=config.num_random,
        voxel_size=config.voxel_size,
    )


class PrecisionEnv:
    """Insert a held square peg into the slot the goal text names, to millimetre precision.

    Args:
        config: Task parameters; ``None`` uses the defaults.
        seed: Seeds the episode seeds drawn by ``reset(seed=None)``.
        preprocessor: Point-cloud preprocessing; ``None`` builds the task's own from ``config``.
        num_threads: Torch threads while rendering (restored afterwards); ``None`` leaves them alone.
        **overrides: Fields of [`PrecisionConfig`][fourierpc.integrations.precision.PrecisionConfig] to change
            (e.g. ``clearance=0.002``), applied on top of ``config``.

    Attributes:
        name: ``"precision"``.
        task: ``"precision"``.
        goal: Goal text of the current episode.
        goals: Every goal text, in slot order (right to left).
        action_dim: 4: ``(dx, dy, dz, dyaw)`` in metres and radians, clipped per step.
        proprio_dim: 5: ``(x, y, z, cos yaw, sin yaw)`` of the peg tip.
        target_dim: 3 with ``config.observe_target`` (``obs.target`` is the goal slot's ``[x, y, yaw]``), else 0.
        max_episode_steps: From the config.

    Example:
        >>> import numpy as np
        >>> env = PrecisionEnv(seed=0)
        >>> obs = env.reset(seed=3)
        >>> obs.points.shape[0], obs.proprio.shape
        (1, torch.Size([1, 5]))
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(4))
        >>> info["success"]
        False
    """

    name = "precision"
    task = "precision"
    action_dim = 4
    proprio_dim = 5

    def __init__(
        self,
        config: PrecisionConfig | None = None,
        seed: int | None = None,
        preprocessor: PointCloudPreprocessor | None = None,
        num_threads: int | None = 1,
        **overrides: Any,
    ) -> None:
        config = config if config is not None else PrecisionConfig()
        if overrides:
            unknown = sorted(set(overrides) - set(PrecisionConfig.__dataclass_fields__))
            if unknown:
                raise TypeError(
                    f"PrecisionEnv: unknown config fields {unknown}; known: {sorted(PrecisionConfig.__dataclass_fields__)}"
                )
            config = replace(config, **overrides)
        self.config = config
        self.num_threads = num_threads
        self.preprocessor = preprocessor if preprocessor is not None else make_preprocessor(config)
        self.goals = goal_texts(config.num_slots)
        self.max_episode_steps = config.max_episode_steps
        self.target_dim = 3 if config.observe_target else 0
        self._seeds = np.random.default_rng(seed)
        size = config.image_size
        k = intrinsics_from_fov(size, size, config.fov_deg)
        self.intrinsics = np.stack([k] * len(config.camera_eyes))
        self.cam2world = np.stack([look_at(eye, config.camera_target) for eye in config.camera_eyes])
        self._origins, self._dirs = camera_rays(self.intrinsics, self.cam2world, size, size)
        self._k_t = torch.as_tensor(self.intrinsics, dtype=torch.float32)
        self._c2w_t = torch.as_tensor(self.cam2world, dtype=torch.float32)
        self._generator = torch.Generator()
        self.goal = self.goals[0]
        self.scene: Scene | None = None
        self.state: PegState | None = None
        self.episode_seed: int | None = None
        self.steps = 0
        self._static_depth: torch.Tensor | None = None
        self._static_boxes: Boxes | None = None
        self._table_boxes: Boxes | None = None
        self._fixture_boxes: Boxes | None = None

    # ----- protocol -----
    def reset(self, seed: int | None = None, goal_index: int | None = None) -> Observation:
        """Start an episode with a fresh random layout.

        Args:
            seed: Episode seed (the same seed gives the same layout, goal and observations); ``None`` draws
                one from the constructor's seed.
            goal_index: Force the goal slot (index into ``goals``); ``None`` draws it from the seed.

        Returns:
            The first observation (batch 1).
        """
        if seed is None:
            seed = int(self._seeds.integers(2**31 - 1))
        self.episode_seed = int(seed)
        rng = np.random.default_rng(self.episode_seed)
        self.scene = sample_scene(self.config, rng, goal_index=goal_index)
        self.goal = self.goals[self.scene.goal_index]
        self.state = PegState(*self.scene.start_tip, self.scene.start_yaw)
        self.steps = 0
        self._generator.manual_seed(self.episode_seed)
        self._table_boxes, self._fixture_boxes = table_boxes(), fixture_boxes(self.config, self.scene)
        self._static_boxes = Boxes.concat([self._table_boxes, self._fixture_boxes])
        with torch_threads(self.num_threads):
            # With pixel_jitter every frame casts the scene through its own grid (_depth): nothing to cache.
            jitter = self.config.pixel_jitter > 0
            self._static_depth = None if jitter else raycast_boxes(self._origins, self._dirs, self._static_boxes)[0]
            return self._observe()

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Move the peg by one clipped action with contact, then observe.

        Args:
            action: ``(dx, dy, dz, dyaw)`` in metres and radians (numpy array or tensor).

        Returns:
            ``(observation, reward, terminated, truncated, info)``: reward 1 on success; terminated on
            success; truncated after ``max_episode_steps``. ``info`` holds ``success``, ``slot`` (index of the
            slot the peg is in, ``-1`` if none), ``insertion`` (depth of the tip below the fixture top, m),
            ``goal_index``, ``steps`` and ``metrics`` (see
            [`precision_errors`][fourierpc.integrations.precision.PrecisionEnv.precision_errors]).

        Raises:
            RuntimeError: If ``reset`` was not called.
            ValueError: If the action is malformed.
        """
        info = self.advance(action)
        success = bool(info["success"])
        truncated = (not success) and self.steps >= self.max_episode_steps
        with torch_threads(self.num_threads):
            obs = self._observe()
        return obs, float(success), success, truncated, info

    def advance(self, action: np.ndarray) -> dict[str, Any]:
        """Move the peg by one action without rendering an observation (for fast expert checks).

        Args:
            action: ``(dx, dy, dz, dyaw)``.

        Returns:
            The ``info`` dict of [`status`][fourierpc.integrations.precision.PrecisionEnv.status].

        Raises:
            RuntimeError: If ``reset`` was not called.
            ValueError: If the action is malformed.
        """
        if self.state is None or self.scene is None:
            raise RuntimeError("PrecisionEnv.step called before reset()")
        if isinstance(action, torch.Tensor):
            action = action.detach().cpu().numpy()
        self.state = step_peg(self.config, self.scene, self.state, action)
        self.steps += 1
        return self.status()

    def close(self) -> None:
        """Nothing to release (kept for the protocol); rendering needs a new ``reset()``."""
        self._static_depth = self._table_boxes = self._fixture_boxes = None

    # ----- privileged state and rendering -----
    def status(self) -> dict[str, Any]:
        """Task state of the current pose: ``success``, ``slot``, ``insertion``, ``goal_index``, ``steps``, ``metrics``."""
        if self.state is None or self.scene is None:
            raise RuntimeError("PrecisionEnv.status called before reset()")
        s = self.state
        top = self.config.fixture_height
        slot = slot_containing(self.config, self.scene, s.x, s.y, s.yaw) if s.z < top else -1
        insertion = max(top - s.z, 0.0) if slot >= 0 else 0.0
        success = slot == self.scene.goal_index and insertion >= self.config.insert_depth - 1e-9
        return {
            "success": bool(success),
            "slot": int(slot),
            "insertion": float(insertion),
            "goal_index": int(self.scene.goal_index),
            "steps": int(self.steps),
            "metrics": self.precision_errors(),
        }

    def precision_errors(self) -> dict[str, float]:
        """How far the peg is from fitting the goal slot: the continuous errors behind ``success``.

        Returns:
            ``{"distance_mm": ..., "yaw_error_deg": ...}``: the horizontal distance of the peg tip from the
            goal slot's centre in millimetres, and the yaw difference between peg and fixture modulo 90
            degrees (the peg is four-fold symmetric), in ``[0, 45]`` degrees. Evaluation stores the values of
            an episode's last step (``EpisodeRecord.metrics``).

        Raises:
            RuntimeError: If ``reset`` was not called.
        """
        if self.state is None or self.scene is None:
            raise RuntimeError("PrecisionEnv.precision_errors called before reset()")
        s = self.state
        gx, gy = self.scene.slot_world(self.scene.goal_index)
        quarter = math.pi / 2
        dyaw = (self.scene.fixture_yaw - s.yaw + quarter / 2) % quarter - quarter / 2
        return {
            "distance_mm": 1000.0 * math.hypot(s.x - gx, s.y - gy),
            "yaw_error_deg": abs(math.degrees(dyaw)),
        }

    def proprio(self) -> np.ndarray:
        """Proprioception ``[x, y, z, cos yaw, sin yaw]`` float32 of the current pose."""
        if self.state is None:
            raise RuntimeError("PrecisionEnv.proprio called before reset()")
        s = self.state
        return np.array([s.x, s.y, s.z, math.cos(s.yaw), math.sin(s.yaw)], dtype=np.float32)

    def ee_pose(self) -> np.ndarray:
        """The peg tip's pose ``[x, y, z, qw, qx, qy, qz]`` float32 (a rotation by the yaw about the vertical)."""
        if self.state is None:
            raise RuntimeError("PrecisionEnv.ee_pose called before reset()")
        s = self.state
        half = s.yaw / 2
        return np.array([s.x, s.y, s.z, math.cos(half), 0.0, 0.0, math.sin(half)], dtype=np.float32)

    def moving_boxes(self) -> Boxes:
        """The peg and end-effector body at the current pose."""
        if self.state is None:
            raise RuntimeError("PrecisionEnv.moving_boxes called before reset()")
        s = self.state
        return peg_boxes(self.config, np.array([s.x, s.y, s.z]), s.yaw)

    def scene_boxes(self) -> Boxes:
        """Every solid of the current scene: table, fixture, then peg and end-effector body."""
        if self._static_boxes is None:
            raise RuntimeError("PrecisionEnv.scene_boxes called before reset()")
        return Boxes.concat([self._static_boxes, self.moving_boxes()])

    def render_depth(self) -> np.ndarray:
        """z-depth images of the current pose ``[V, H, W]`` float32 in metres (0 where a ray hits nothing).

        With ``config.pixel_jitter`` each call draws a new sub-pixel grid (its intrinsics are then ``self._k_t``).
        """
        with torch_threads(self.num_threads):
            return self._depth().numpy()

    def _depth(self) -> torch.Tensor:
        if self._table_boxes is None or self._fixture_boxes is None:
            raise RuntimeError("PrecisionEnv: call reset() before rendering")
        boxes = self.moving_boxes()
        size = self.config.image_size
        if self.config.pixel_jitter > 0:  # a shifted pixel grid per camera: cast every box through it
            jitter = self.config.pixel_jitter
            shift = (torch.rand(len(self.config.camera_eyes), 2, generator=self._generator) * 2 - 1) * jitter
            k = self.intrinsics.copy()
            k[:, 0, 2] -= shift[:, 0].double().numpy()  # rays through u + 0.5 + du <=> principal point cx - du
            k[:, 1, 2] -= shift[:, 1].double().numpy()
            self._k_t = torch.as_tensor(k, dtype=torch.float32)
            origins, dirs = camera_rays(k, self.cam2world, size, size)
            depth = raycast_boxes(origins, dirs, self._table_boxes)[0]  # one slab through every pixel, then
            for group in (self._fixture_boxes, boxes):  # the rest only where it can be seen
                self._cast_visible(depth, group, k, origins, dirs)
        else:  # the fixed grid: the static scene's depth was cast once at reset
            assert self._static_depth is not None
            depth = self._static_depth.clone()
            self._cast_visible(depth, boxes, self.intrinsics, self._origins, self._dirs)
        depth = torch.where(torch.isfinite(depth), depth, torch.zeros_like(depth))
        return depth.reshape(len(self.config.camera_eyes), size, size)

    def _cast_visible(
        self, depth: torch.Tensor, boxes: Boxes, k: np.ndarray, origins: torch.Tensor, dirs: torch.Tensor
    ) -> None:
        """Lower ``depth`` in place to the hits of ``boxes``, casting only the pixels their image can cover."""
        size = self.config.image_size
        idx = pixel_window_indices(boxes, k, self.cam2world, size, size)
        if idx.numel():
            depth[idx] = torch.minimum(depth[idx], raycast_boxes(origins[idx], dirs[idx], boxes)[0])

    def _observe(self) -> Observation:
        points = self.preprocessor.from_depth(self._depth(), self._k_t, self._c2w_t, generator=self._generator)
        proprio = torch.from_numpy(self.proprio())[None]
        ee_pose = torch.from_numpy(self.ee_pose())[None]
        target = None
        if self.config.observe_target and self.scene is not None:
            target = torch.from_numpy(self.scene.goal_target())[None]
        return Observation(points=points[None].contiguous(), proprio=proprio, target=target, ee_pose=ee_pose)

    def render_frame(self, camera: int = 0, size: int | None = None) -> np.ndarray:
        """A shaded colour picture of the scene (for videos and docs; never observed by the policy).

        Args:
            camera: Which camera to view through.
            size: Image width and height (default: the depth cameras' size).

        Returns:
            ``(H, W, 3)`` uint8 image.
        """
        if not 0 <= camera < len(self.config.camera_eyes):
            raise ValueError(f"render_frame: camera must be in [0, {len(self.config.camera_eyes)}), got {camera}")
        size = size or self.config.image_size
        k = intrinsics_from_fov(size, size, self.config.fov_deg)[None]
        c2w = self.cam2world[camera : camera + 1]
        origins, dirs = camera_rays(k, c2w, size, size)
        boxes = self.scene_boxes()
        n_fixture = len(boxes) - 3
        colors = np.array([_COLORS["table"]] + [_COLORS["fixture"]] * n_fixture + [_COLORS["peg"], _COLORS["body"]])
        with torch_threads(self.num_threads):
            t, index = raycast_boxes(origins.double(), dirs.double(), boxes)
        t_np, idx = t.numpy(), index.numpy()
        hit = idx >= 0
        image = np.tile(np.asarray(_BACKGROUND), (size * size, 1))
        if hit.any():
            p = origins.numpy()[hit] + t_np[hit, None] * dirs.numpy()[hit]
            k_hit = idx[hit]
            yaw = np.asarray(boxes.yaws)[k_hit]
            c, s = np.cos(yaw), np.sin(yaw)
            rel = p - np.asarray(boxes.centers)[k_hit]
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1)
            ratio = np.abs(local) / np.asarray(boxes.half_extents)[k_hit]
            axis = ratio.argmax(1)
            n_local = np.zeros_like(local)
            n_local[np.arange(len(axis)), axis] = np.sign(local[np.arange(len(axis)), axis])
            normal = np.stack(
                [c * n_local[:, 0] - s * n_local[:, 1], s * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]], 1
            )
            light = np.array([-0.4, 0.3, 0.86])
            light /= np.linalg.norm(light)
            shade = 0.35 + 0.65 * np.clip(normal @ light, 0.0, 1.0)
            image[hit] = colors[k_hit] * shade[:, None]
        return (np.clip(image, 0.0, 1.0) * 255).astype(np.uint8).reshape(size, size, 3)

    def __repr__(self) -> str:
        return f"PrecisionEnv(clearance={self.config.clearance}, num_slots={self.config.num_slots})"
