"""A scripted expert for the precision task, from privileged state, with configurable noise.

The expert moves the peg above the goal slot at a hover height, turns it to the nearest yaw that lines
its square up with the slot (the peg has four-fold symmetry), and descends once it is aligned to within
a fraction of the clearance, correcting its offset on the way down. It is closed-loop: when noise leaves
the peg resting on the fixture top it keeps correcting until the peg drops in.

Noise makes demonstrations diverse: each episode draws its own hover height and speed, and every action
gets Gaussian noise that fades out near the slot (so the expert stays near 100% successful) down to a floor
(so demonstrations also show the peg a little off the slot, and how the expert corrects it).

By default the noise only perturbs what is executed; the demonstration records the expert's noise-free
action at the perturbed state (``label="clean"``, the idea of DART, Laskey et al. 2017): the labels are then a
function of the state, and the perturbed states teach the policy to correct its own errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fourierpc.integrations.precision.env import PrecisionEnv

__all__ = ["ExpertEpisode", "PrecisionExpert", "run_expert"]


@dataclass
class PrecisionExpert:
    """Scripted peg-insertion expert.

    Args:
        noise: Scale of the action noise (1.0 = default; 0 disables noise and per-episode variation).
        xy_noise: Standard deviation of the ``(dx, dy)`` noise far from the slot (m), times ``noise``.
        z_noise: Standard deviation of the ``dz`` noise (m), times ``noise``.
        yaw_noise: Standard deviation of the ``dyaw`` noise (radians), times ``noise``.
        align_fraction: Descend into the slot only when the offset is below this fraction of the clearance.
        hover_range: Range of the per-episode hover height above the fixture top (m).
        speed_range: Range of the per-episode speed as a fraction of the per-step limit.
        near_noise: Floor of the noise's fade near the slot (fraction of the far-field noise; 0: no noise
            within a few millimetres of the slot). Inside the slot there is never noise.
        label: ``"clean"`` records the noise-free action at each (perturbed) state; ``"executed"`` records
            the noisy action that was executed (the behaviour before v0.3).
        miss_prob: Fraction of episodes in which the executed actions first aim at a point ``miss_range``
            off the slot and set the peg down on the fixture top there; from that resting state the expert
            lifts and corrects. With ``label="clean"`` the labels always aim at the slot, so these episodes
            teach recovery from a missed insertion, a state a policy reaches and a perfect expert never does.
        miss_range: Range of that offset's length (m); its direction is uniform.
    """

    noise: float = 1.0
    xy_noise: float = 0.003
    z_noise: float = 0.002
    yaw_noise: float = 0.03
    align_fraction: float = 0.2
    hover_range: tuple[float, float] = (0.015, 0.05)
    speed_range: tuple[float, float] = (0.6, 1.0)
    near_noise: float = 0.3
    label: str = "clean"
    miss_prob: float = 0.0
    miss_range: tuple[float, float] = (0.004, 0.012)

    def __post_init__(self) -> None:
        if self.noise < 0 or min(self.xy_noise, self.z_noise, self.yaw_noise) < 0:
            raise ValueError("PrecisionExpert: noise scales must be non-negative")
        if not 0.0 <= self.near_noise <= 1.0:
            raise ValueError(f"PrecisionExpert: near_noise must be in [0, 1], got {self.near_noise}")
        if not 0.0 <= self.miss_prob <= 1.0 or not 0.0 < self.miss_range[0] <= self.miss_range[1]:
            raise ValueError(
                f"PrecisionExpert: need miss_prob in [0, 1] and 0 < miss_range[0] <= miss_range[1], "
                f"got {self.miss_prob}, {self.miss_range}"
            )
        if self.label not in ("clean", "executed"):
            raise ValueError(f"PrecisionExpert: label must be 'clean' or 'executed', got {self.label!r}")
        if not 0.0 < self.align_fraction < 0.5:
            raise ValueError(f"PrecisionExpert: align_fraction must be in (0, 0.5), got {self.align_fraction}")

    def begin(self, env: PrecisionEnv, rng: np.random.Generator) -> dict[str, float]:
        """Draw the per-episode style (hover height and speed).

        Args:
            env: The env, just reset.
            rng: Random generator of the expert.

        Returns:
            The style dict passed to [`act`][fourierpc.integrations.precision.PrecisionExpert.act].
        """
        if self.noise == 0:
            return {"hover": float(np.mean(self.hover_range)), "speed": 1.0}
        style = {"hover": float(rng.uniform(*self.hover_range)), "speed": float(rng.uniform(*self.speed_range))}
        if self.miss_prob > 0 and rng.uniform() < self.miss_prob:
            angle, length = rng.uniform(0.0, 2 * math.pi), rng.uniform(*self.miss_range)
            style.update(miss=1.0, miss_x=length * math.cos(angle), miss_y=length * math.sin(angle))
        return style

    def _rule(self, env: PrecisionEnv, gx: float, gy: float, style: dict[str, float], ignore_yaw: bool) -> np.ndarray:
        """The noise-free action towards the point ``(gx, gy)`` (unclipped in x, y; float64)."""
        cfg, scene, s = env.config, env.scene, env.state
        assert scene is not None and s is not None
        # Nearest yaw congruent to the fixture's modulo 90 degrees.
        quarter = math.pi / 2
        dyaw = (scene.fixture_yaw - s.yaw + quarter / 2) % quarter - quarter / 2
        ex, ey = gx - s.x, gy - s.y
        dist = math.hypot(ex, ey)
        top = cfg.fixture_height
        tol = self.align_fraction * cfg.clearance
        aligned = max(abs(ex), abs(ey)) < tol and abs(dyaw) < 0.02
        if ignore_yaw:  # a deliberate miss: set down once over the (wrong) point, whatever the yaw
            aligned = max(abs(ex), abs(ey)) < tol
        inside = s.z < top
        step, ystep = cfg.max_step * style["speed"], cfg.max_yaw_step * style["speed"]
        if inside or aligned:
            dz = -step
        else:
            hover = top + style["hover"] * min(1.0, dist / 0.05)  # glide down as the slot comes close
            hover = max(hover, top + 0.002)
            dz = hover - s.z
        # Move laterally more slowly near the slot so the final alignment is precise.
        a = np.array([ex, ey, dz, dyaw])
        a[:2] *= min(1.0, step / max(dist, 1e-12))
        a[2] = float(np.clip(a[2], -step, step))
        a[3] = float(np.clip(a[3], -ystep, ystep))
        return a

    def act(self, env: PrecisionEnv, rng: np.random.Generator, style: dict[str, float]) -> np.ndarray:
        """The next action to execute from the env's privileged state (noise included).

        Args:
            env: The env (its ``scene`` and ``state`` are read).
            rng: Random generator of the noise.
            style: From [`begin`][fourierpc.integrations.precision.PrecisionExpert.begin].

        Returns:
            ``(dx, dy, dz, dyaw)`` float32, within the env's per-step limits.
        """
        return self.act_and_label(env, rng, style)[0]

    def act_and_label(
        self, env: PrecisionEnv, rng: np.random.Generator, style: dict[str, float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The action to execute and the action a demonstration records for the current state.

        Args:
            env: The env (its ``scene`` and ``state`` are read).
            rng: Random generator of the noise.
            style: From [`begin`][fourierpc.integrations.precision.PrecisionExpert.begin].

        Returns:
            ``(executed, label)``, each ``(dx, dy, dz, dyaw)`` float32 within the per-step limits; ``label`` is
            the noise-free action with ``label="clean"`` and ``executed`` itself otherwise.

        Raises:
            RuntimeError: If the env was not reset.
        """
        cfg, scene, s = env.config, env.scene, env.state
        if scene is None or s is None:
            raise RuntimeError("PrecisionExpert.act called before env.reset()")
        gx, gy = scene.slot_world(scene.goal_index)
        top = cfg.fixture_height
        clean = a = self._rule(env, gx, gy, style, ignore_yaw=False)
        if style.get("miss", 0.0) > 0:  # style is per episode: the miss ends once the peg has been set down
            if s.z <= top + 5e-4:
                style["miss"] = 0.0  # set down on the fixture top: from here on the expert corrects
            else:
                a = self._rule(env, gx + style["miss_x"], gy + style["miss_y"], style, ignore_yaw=True)
        dist = math.hypot(gx - s.x, gy - s.y)
        inside = s.z < top
        m, my = cfg.max_step, cfg.max_yaw_step
        lo, hi = [-m, -m, -m, -my], [m, m, m, my]
        clean = np.clip(clean, lo, hi).astype(np.float32)
        if self.noise > 0:
            fade = 0.0 if inside else max(min(1.0, dist / 0.03), self.near_noise)
            a = a + (
                rng.normal(0.0, 1.0, 4)
                * self.noise
                * np.array([self.xy_noise * fade, self.xy_noise * fade, self.z_noise * fade, self.yaw_noise * fade])
            )
        executed = np.clip(a, lo, hi).astype(np.float32)
        return executed, (clean if self.label == "clean" else executed)


@dataclass
class ExpertEpisode:
    """One expert rollout with its observations.

    Attributes:
        points: Observed clouds, one ``[N_t, 3]`` float32 array per step (before each action).
        actions: Recorded actions ``[T, 4]`` float32 (the expert's noise-free actions with
            ``label="clean"``, else the executed ones).
        proprio: Proprioception before each action ``[T, 5]`` float32.
        ee_pose: The peg tip's pose before each action ``[T, 7]`` float32 (position, quaternion).
        goal: Goal text.
        success: Whether the episode ended in success.
        meta: Episode seed, scene layout and expert style.
    """

    points: list[np.ndarray]
    actions: np.ndarray
    proprio: np.ndarray
    ee_pose: np.ndarray
    goal: str
    success: bool
    meta: dict[str, Any]


def run_expert(
    env: PrecisionEnv,
    seed: int,
    expert: PrecisionExpert | None = None,
    goal_index: int | None = None,
    observe: bool = True,
) -> ExpertEpisode:
    """Roll the expert out for one episode.

    Args:
        env: The env.
        seed: Episode seed (the env layout and the expert's noise both derive from it).
        expert: The expert; ``None`` uses the default noisy one.
        goal_index: Force the goal slot.
        observe: Record point clouds (``False`` is faster, for success-rate checks; ``points`` is empty).

    Returns:
        The episode; its length is the number of actions taken (it ends on success or truncation).
    """
    expert = expert if expert is not None else PrecisionExpert()
    obs = env.reset(seed=seed, goal_index=goal_index)
    rng = np.random.default_rng([int(seed), 0x5EED])
    style = expert.begin(env, rng)
    points, actions, proprio, poses = [], [], [], []
    success = False
    for _ in range(env.max_episode_steps):
        if observe:
            points.append(obs.points[0].numpy().astype(np.float32, copy=False))
        proprio.append(env.proprio())
        poses.append(env.ee_pose())
        action, label = expert.act_and_label(env, rng, style)
        actions.append(label)
        if observe:
            obs, _, terminated, truncated, info = env.step(action)
        else:
            info = env.advance(action)
            terminated, truncated = info["success"], env.steps >= env.max_episode_steps
        success = bool(info["success"])
        if terminated or truncated:
            break
    assert env.scene is not None
    return ExpertEpisode(
        points=points,
        actions=np.stack(actions).astype(np.float32),
        proprio=np.stack(proprio).astype(np.float32),
        ee_pose=np.stack(poses).astype(np.float32),
        goal=env.goal,
        success=success,
        meta={"seed": int(seed), "success": success, "scene": env.scene.to_dict(), "style": style},
    )
