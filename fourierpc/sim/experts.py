"""Scripted experts from privileged simulator state, for tasks without a motion-planning solver.

ManiSkill3 (``pd_ee_delta_pos``, 4-D action ``[dx, dy, dz, gripper]`` normalised to ``[-1, 1]`` = 0.1 m):

* [`PokeCubeExpert`][fourierpc.sim.experts.PokeCubeExpert]: grasp the peg at its middle, line it up with
  the cube, push the cube into the target with the peg's head, hold still.
* [`RollBallExpert`][fourierpc.sim.experts.RollBallExpert]: grasp the ball, set it down where the
  fingertips' flat front face points at the target, strike it flat at full speed.

robosuite (default ``OSC_POSE`` controller, 7-D delta action ``[dpos(3), drot(3), gripper]``):

* [`LiftExpert`][fourierpc.sim.experts.LiftExpert]: above the cube, down, close, lift.
* [`DoorExpert`][fourierpc.sim.experts.DoorExpert]: grasp the lever handle head-on, turn it (wrist and
  hand along its arc) past the spring latch, swing the door open along the hinge circle.
* [`NutAssemblySquareExpert`][fourierpc.sim.experts.NutAssemblySquareExpert]: grasp the square nut's
  handle, carry it above the peg, lower it.

Every expert is a small state machine: ``reset(env)`` then ``act(env) -> action`` each step, reading
poses from the simulator (never from observations the policy sees).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DoorExpert",
    "LiftExpert",
    "ManiSkillExpert",
    "NutAssemblySquareExpert",
    "PokeCubeExpert",
    "RollBallExpert",
    "RobosuiteExpert",
    "SCRIPTED_MANISKILL",
    "SCRIPTED_ROBOSUITE",
    "record_scripted_demos",
]


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "cpu"):
        x = x.cpu().numpy()
    return np.asarray(x, dtype=np.float64).reshape(-1)


# ------------------------------------------------------------------------------------------------
# ManiSkill3
# ------------------------------------------------------------------------------------------------


class ManiSkillExpert:
    """Base of the ManiSkill3 experts: a waypoint follower in ``pd_ee_delta_pos``.

    Args:
        gain: Proportional gain from position error (metres) to normalised action.
        step_size: Metres per unit of normalised action (ManiSkill's ``pd_ee_delta_pos`` uses 0.1).
    """

    def __init__(self, gain: float = 1.0, step_size: float = 0.1) -> None:
        self.gain = gain
        self.step_size = step_size
        self.phase = 0
        self.counter = 0

    def reset(self, env: Any) -> None:
        """Start a new episode.

        Args:
            env: The ManiSkill env (wrapped or not).
        """
        self.phase = 0
        self.counter = 0

    def tcp(self, env: Any) -> np.ndarray:
        """World position of the tool centre point."""
        return _np(env.unwrapped.agent.tcp.pose.p)

    def move(self, env: Any, target: np.ndarray, gripper: float, speed: float = 1.0) -> tuple[np.ndarray, float]:
        """Action towards ``target`` and the remaining distance.

        Args:
            env: The env.
            target: World target of the TCP.
            gripper: ``1`` open, ``-1`` closed.
            speed: Largest normalised action per axis.

        Returns:
            ``(action [4], distance)``.
        """
        err = np.asarray(target, dtype=np.float64) - self.tcp(env)
        delta = np.clip(self.gain * err / self.step_size, -speed, speed)
        return np.concatenate([delta, [gripper]]).astype(np.float32), float(np.linalg.norm(err))

    def act(self, env: Any) -> np.ndarray:
        """Next action (implemented by each task's expert)."""
        raise RuntimeError(f"{type(self).__name__} does not define act()")


class PokeCubeExpert(ManiSkillExpert):
    """PokeCube-v1: grasp the peg, align it with the cube, push the cube into the target."""

    def act(self, env: Any) -> np.ndarray:
        """Next action from the peg, cube and goal poses."""
        u = env.unwrapped
        peg = _np(u.peg.pose.p)
        cube = _np(u.cube.pose.p)
        goal = _np(u.goal_region.pose.p)
        self.counter += 1
        if self.phase == 0:  # above the peg's middle, gripper open
            a, d = self.move(env, peg + [0.0, 0.0, 0.08], 1.0)
            if d < 0.01:
                self.phase, self.counter = 1, 0
            return a
        if self.phase == 1:  # down to the peg
            a, d = self.move(env, peg + [0.0, 0.0, 0.0], 1.0)
            if d < 0.005 or self.counter > 30:
                self.phase, self.counter = 2, 0
            return a
        if self.phase == 2:  # close
            a, _ = self.move(env, peg, -1.0)
            if self.counter >= 8:
                self.phase, self.counter = 3, 0
                self.offset = peg - self.tcp(env)
            return a
        head_x = u.peg_half_length
        if self.phase == 3:  # line the peg up with the cube, behind it
            want = np.array([cube[0] - head_x - u.cube_half_size - 0.03, cube[1], u.peg_half_width + 0.005])
            a, d = self.move(env, want - self.offset, -1.0)
            if d < 0.006 or self.counter > 40:
                self.phase, self.counter = 4, 0
            return a
        if self.phase == 4:  # push until the cube centre reaches the goal centre
            want = np.array([goal[0] - head_x - u.cube_half_size, goal[1], u.peg_half_width + 0.005])
            a, d = self.move(env, want - self.offset, -1.0, speed=0.5)
            if d < 0.004 or self.counter > 50:
                self.phase, self.counter = 5, 0
            return a
        return np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32)  # hold still (success needs a static robot)


# RollBall-v1 geometry and thresholds (metres unless noted)
_FINGERTIP_HALF_DEPTH = 0.00875  # Panda fingertip box half size along the hand's x axis, the striking face's normal
_APPROACH_HEIGHT = 0.03  # first waypoint above the ball centre, before going down to grasp it
_CARRY_LIFT = 0.003  # the carried ball is held this far above the table so that it does not drag
_PLACE_FORWARD = 0.15  # the ball is set down up to this far towards the goal along the strike line...
_PLACE_REACH = 0.5  # ...but no farther than this horizontally from the robot base (room to strike)
_PLACE_TOLERANCE = 0.008  # the ball counts as placed within this distance of its spot...
_PLACE_MAX_SPEED = 0.05  # ...and below this speed (m/s)
_FINGER_GRIPPING = 0.035  # finger joint (m) below which the fingers hold the ball (they stop near 0.032)
_FINGER_OPEN = 0.038  # finger joint (m) above which the gripper counts as open (fully open: 0.04)
_FINGER_CLOSED = 0.003  # finger joint (m) below which the gripper counts as closed
_FINGER_CLEARANCE = 0.004  # the fingers start closing once their front face is this far behind the ball
_STRIKE_GAP = 0.015  # gap between the fingertip face and the ball before the strike starts
_STRIKE_HEIGHT = 0.002  # TCP height above the ball centre during the strike (the face's middle meets it)
_FOLLOW_THROUGH = 0.06  # the strike ends this far past where the fingertip face first touches the ball
_LINE_GAIN = 1.0  # gain that pulls the striking TCP back onto its straight line (per metre of offset)


class RollBallExpert(ManiSkillExpert):
    """RollBall-v1: put the ball on the goal's line along the fingertip face normal, then strike it flat.

    In ``pd_ee_delta_pos`` the hand's orientation is not controlled, and a flat face pushes a ball along the
    face normal wherever it meets it, so the ball is first moved where that normal points at the goal:

    0. above the ball, gripper open; 1. down to the ball centre; 2. close on the ball;
    3. carry it (lifted a little) onto the line through the goal along the closed fingertips' front-face
       normal, as far towards the goal as the arm's reach leaves room for the strike;
    4. open the gripper; 5. back off behind the ball along the normal, closing the fingers once clear;
    6. strike along the normal at full speed, held on a straight line; 7. rise and wait.

    The goal (about 1.4 m away) lies beyond the arm's reach: the ball rolls the rest of the way.
    ``pd_ee_delta_pos`` deltas are in the robot's root frame, which RollBall turns by -90 degrees about z,
    so every world-frame command is rotated into that frame.
    """

    def reset(self, env: Any) -> None:
        """Start a new episode.

        Args:
            env: The ManiSkill env (wrapped or not).
        """
        super().reset(env)
        self.closing = False
        self.normal = np.zeros(3)
        self.line_start = np.zeros(3)
        self.ball_start = np.zeros(3)

    def _root_rotation(self, env: Any) -> np.ndarray:
        """World-from-root rotation matrix of the robot base."""
        q = _np(env.unwrapped.agent.robot.pose.q)  # wxyz
        return _quat_to_mat(np.array([q[1], q[2], q[3], q[0]]))

    def _to_action(self, env: Any, world_delta: np.ndarray, gripper: float, speed: float = 1.0) -> np.ndarray:
        """Action for a world-frame TCP displacement (metres), scaled down uniformly to ``speed``."""
        delta = self._root_rotation(env).T @ world_delta / self.step_size
        m = float(np.abs(delta).max())
        if m > speed:
            delta = delta * (speed / m)
        return np.concatenate([delta, [gripper]]).astype(np.float32)

    def move(self, env: Any, target: np.ndarray, gripper: float, speed: float = 1.0) -> tuple[np.ndarray, float]:
        """[`ManiSkillExpert.move`][fourierpc.sim.experts.ManiSkillExpert.move] in the robot's root frame.

        The delta is rotated from the world into RollBall's turned root frame and scaled down as a whole
        (its direction kept) rather than clipped per axis.
        """
        err = np.asarray(target, dtype=np.float64) - self.tcp(env)
        return self._to_action(env, self.gain * err, gripper, speed), float(np.linalg.norm(err))

    def _finger(self, env: Any) -> float:
        """Opening of one finger joint (metres; 0.04 fully open)."""
        return float(_np(env.unwrapped.agent.robot.get_qpos())[-1])

    def _face_normal(self, env: Any, towards: np.ndarray) -> np.ndarray:
        """Horizontal unit normal of the fingertips' front face (hand x axis), signed to point along ``towards``."""
        q = _np(env.unwrapped.agent.tcp.pose.q)  # wxyz
        n = _quat_to_mat(np.array([q[1], q[2], q[3], q[0]]))[:, 0].copy()
        n[2] = 0.0
        n /= max(float(np.linalg.norm(n)), 1e-9)
        return n if float(n @ towards) >= 0.0 else -n

    def _placement(self, env: Any, ball: np.ndarray, goal: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Where to set the ball down: on the line through ``goal`` along ``normal``, as far forward as reach allows."""
        spot = goal - normal * float(normal @ (goal - ball))  # the ball's projection onto the line
        base = _np(env.unwrapped.agent.robot.pose.p)
        for forward in np.linspace(_PLACE_FORWARD, 0.0, 16):
            p = spot + normal * forward
            if float(np.linalg.norm((p - base)[:2])) <= _PLACE_REACH:
                return p
        return spot

    def act(self, env: Any) -> np.ndarray:
        """Next action from the ball, goal and hand poses."""
        u = env.unwrapped
        r = float(u.ball_radius)
        ball = _np(u.ball.pose.p)
        goal = _np(u.goal_region.pose.p)
        goal[2] = ball[2]
        behind = r + _FINGERTIP_HALF_DEPTH  # TCP to ball centre when the fingertip face touches the ball
        self.counter += 1
        if self.phase == 0:  # above the ball, gripper open
            a, d = self.move(env, np.array([ball[0], ball[1], r + _APPROACH_HEIGHT]), 1.0)
            if d < 0.015 or self.counter > 40:
                self.phase, self.counter = 1, 0
            return a
        if self.phase == 1:  # down to the ball centre
            a, d = self.move(env, np.array([ball[0], ball[1], r]), 1.0)
            if d < 0.004 or self.counter > 20:
                self.phase, self.counter = 2, 0
            return a
        if self.phase == 2:  # close on the ball
            a, _ = self.move(env, np.array([ball[0], ball[1], r]), -1.0)
            if (self.counter >= 3 and self._finger(env) < _FINGER_GRIPPING) or self.counter > 8:
                self.phase, self.counter = 3, 0
            return a
        if self.phase == 3:  # carry the ball onto the goal's line along the face normal (which drifts a little)
            spot = self._placement(env, ball, goal, self._face_normal(env, goal - ball))
            target = self.tcp(env) + spot - ball
            target[2] = r + _CARRY_LIFT
            a, _ = self.move(env, target, -1.0)
            placed = float(np.linalg.norm((spot - ball)[:2])) < _PLACE_TOLERANCE
            still = float(np.linalg.norm(_np(u.ball.linear_velocity))) < _PLACE_MAX_SPEED
            if (placed and still) or self.counter > 40:
                self.phase, self.counter = 4, 0
            return a
        if self.phase == 4:  # let go
            a, _ = self.move(env, np.array([ball[0], ball[1], r + _CARRY_LIFT]), 1.0)
            if self._finger(env) > _FINGER_OPEN or self.counter > 6:
                self.phase, self.counter = 5, 0
            return a
        if self.phase == 5:  # back off behind the ball; close the fingers once their face is clear of it
            normal = self._face_normal(env, goal - ball)
            target = ball - normal * (behind + _STRIKE_GAP)
            target[2] = r + _STRIKE_HEIGHT
            if float((ball - self.tcp(env)) @ normal) > behind + _FINGER_CLEARANCE:
                self.closing = True
            a, d = self.move(env, target, -1.0 if self.closing else 1.0)
            if (d < 0.004 and self._finger(env) < _FINGER_CLOSED) or self.counter > 25:
                self.phase, self.counter = 6, 0
                self.normal, self.line_start, self.ball_start = normal, target, ball.copy()
            return a
        if self.phase == 6:  # strike along the normal at full speed, held on the straight line
            n = self.normal
            err = self.line_start - self.tcp(env)
            off_line = err - n * float(err @ n)
            a = self._to_action(env, n * self.step_size + _LINE_GAIN * off_line, -1.0)
            if float((self.tcp(env) - self.ball_start) @ n) > _FOLLOW_THROUGH - behind or self.counter > 15:
                self.phase, self.counter = 7, 0
            return a
        return self._to_action(env, np.array([0.0, 0.0, 0.05]), -1.0)  # rise clear of the rolling ball


SCRIPTED_MANISKILL: dict[str, type[ManiSkillExpert]] = {
    "PokeCube-v1": PokeCubeExpert,
    "RollBall-v1": RollBallExpert,
}
"""Scripted ManiSkill3 experts by env id."""


def record_scripted_demos(
    env_id: str,
    num: int,
    path: str | os.PathLike[str],
    seed: int = 0,
    max_episode_steps: int = 100,
    max_attempts: int | None = None,
) -> dict[str, Any]:
    """Record ``num`` successful scripted demos of a ManiSkill3 task with ManiSkill's ``RecordEpisode``.

    The file is ManiSkill's own trajectory format (``.h5`` + ``.json``), recorded in ``pd_ee_delta_pos``
    without observations; replay it with ``mani_skill.trajectory.replay_trajectory`` for point clouds.

    Args:
        env_id: A task in [`SCRIPTED_MANISKILL`][fourierpc.sim.experts.SCRIPTED_MANISKILL].
        num: Successful demos wanted.
        path: Output ``.h5`` path.
        seed: First episode seed (seeds increase by one per attempt).
        max_episode_steps: Steps per attempt.
        max_attempts: Give up after this many attempts (default ``10 * num``).

    Returns:
        ``{"successes": int, "attempts": int, "success_rate": float, "path": str}``.

    Raises:
        KeyError: If the task has no scripted expert.
        RuntimeError: If fewer than ``num`` demos succeed within ``max_attempts``.
    """
    if env_id not in SCRIPTED_MANISKILL:
        raise KeyError(f"no scripted expert for {env_id!r} (have: {sorted(SCRIPTED_MANISKILL)})")
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401
    from mani_skill.utils.wrappers.record import RecordEpisode

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    env = gym.make(
        env_id,
        obs_mode="none",
        control_mode="pd_ee_delta_pos",
        sim_backend="physx_cpu",
        render_backend="cpu",
        max_episode_steps=max_episode_steps,
    )
    env = RecordEpisode(
        env,
        output_dir=str(path.parent),
        trajectory_name=path.stem,
        save_video=False,
        source_type="scripted",
        source_desc="fourierpc scripted expert from privileged state",
        record_reward=False,
        save_on_reset=False,
    )
    expert = SCRIPTED_MANISKILL[env_id]()
    max_attempts = max_attempts if max_attempts is not None else 10 * num
    successes = attempts = 0
    try:
        while successes < num and attempts < max_attempts:
            env.reset(seed=seed + attempts)
            expert.reset(env)
            attempts += 1
            ok = False
            for _ in range(max_episode_steps):
                _, _, terminated, truncated, info = env.step(expert.act(env))
                ok = bool(_np(info["success"])[0])
                if bool(_np(terminated)[0]) or bool(_np(truncated)[0]):
                    break
            if ok:
                env.flush_trajectory()
                successes += 1
            else:
                env.flush_trajectory(save=False)
    finally:
        env.close()
    if successes < num:
        raise RuntimeError(f"{env_id}: only {successes}/{attempts} scripted attempts succeeded (wanted {num})")
    return {"successes": successes, "attempts": attempts, "success_rate": successes / attempts, "path": str(path)}


# ------------------------------------------------------------------------------------------------
# robosuite
# ------------------------------------------------------------------------------------------------


def _quat_to_mat(q_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = q_xyzw
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis-angle vector (axis times angle, radians) of a rotation matrix."""
    angle = float(np.arccos(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-6:
        return np.zeros(3)
    if np.sin(angle) < 1e-4:  # near pi: the axis is the eigenvector of eigenvalue 1
        _, vecs = np.linalg.eigh((rot + np.eye(3)) / 2.0)
        return vecs[:, -1] * angle
    v = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return v / (2.0 * np.sin(angle)) * angle


class RobosuiteExpert:
    """Base of the robosuite experts: a waypoint follower for the ``OSC_POSE`` delta controller.

    Args:
        gain: Proportional gain from position error (metres) to the normalised action.
        max_delta: Metres per unit of normalised position action (robosuite's OSC default: 0.05).
    """

    def __init__(self, gain: float = 1.0, max_delta: float = 0.05) -> None:
        self.gain = gain
        self.max_delta = max_delta
        self.phase = 0
        self.counter = 0

    def reset(self, env: Any) -> None:
        """Start a new episode."""
        self.phase = 0
        self.counter = 0

    def eef(self, env: Any) -> np.ndarray:
        """World position of the gripper's grip site."""
        robot = env.robots[0]
        site = robot.eef_site_id["right"] if isinstance(robot.eef_site_id, dict) else robot.eef_site_id
        return np.array(env.sim.data.site_xpos[site], dtype=np.float64)

    def move(
        self, env: Any, target: np.ndarray, gripper: float, speed: float = 1.0, rot: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """Action towards ``target`` (optionally with an axis-angle rotation step) and the distance left.

        Args:
            env: The robosuite env.
            target: World target of the grip site.
            gripper: ``-1`` open, ``1`` closed (robosuite's convention).
            speed: Largest normalised position action per axis.
            rot: Normalised rotation action ``[3]`` (default none).

        Returns:
            ``(action [7], distance)``.
        """
        err = np.asarray(target, dtype=np.float64) - self.eef(env)
        delta = np.clip(self.gain * err / self.max_delta, -speed, speed)
        r = np.zeros(3) if rot is None else np.asarray(rot, dtype=np.float64)
        return np.concatenate([delta, r, [gripper]]).astype(np.float32), float(np.linalg.norm(err))

    def act(self, env: Any) -> np.ndarray:
        """Next action (implemented by each task's expert)."""
        raise RuntimeError(f"{type(self).__name__} does not define act()")


class LiftExpert(RobosuiteExpert):
    """Lift: above the cube, down, close the gripper, lift."""

    def act(self, env: Any) -> np.ndarray:
        """Next action from the cube's pose."""
        cube = np.array(env.sim.data.body_xpos[env.cube_body_id], dtype=np.float64)
        self.counter += 1
        if self.phase == 0:
            a, d = self.move(env, cube + [0, 0, 0.08], -1.0)
            if d < 0.01 or self.counter > 60:
                self.phase, self.counter = 1, 0
            return a
        if self.phase == 1:
            a, d = self.move(env, cube + [0, 0, -0.005], -1.0, speed=0.6)
            if d < 0.008 or self.counter > 40:
                self.phase, self.counter = 2, 0
            return a
        if self.phase == 2:
            a, _ = self.move(env, self.eef(env), 1.0)
            if self.counter >= 10:
                self.phase, self.counter = 3, 0
                self.lift_to = self.eef(env) + [0, 0, 0.15]
            return a
        a, _ = self.move(env, self.lift_to, 1.0, speed=0.6)
        return a


# Door geometry and thresholds (metres, radians)
_PRE_GRASP = 0.07  # first waypoint this far out from the handle along the lever axis
_LEVER_TURN = 1.45  # lever angle to reach; the spring latch lets go above about 1.3
_LEVER_RATE = 0.08  # lever angle commanded per step while turning
_DOOR_OPEN = 0.4  # hinge angle to pull towards (success needs more than 0.3; the hinge stops at 0.4)
_DOOR_LEAD = 0.12  # while pulling, the commanded hinge angle leads the actual one by this much
_ROT_PER_UNIT = 0.5  # radians per unit of OSC_POSE rotation action (robosuite's default output_max)


class DoorExpert(RobosuiteExpert):
    """Door: grasp the lever handle, turn it past the spring latch, swing the door open around its hinge.

    0. face the door with the gripper along the lever's axis and the fingers vertical, in front of the handle;
    1. onto the handle; 2. close; 3. turn the lever (and the hand with it) about its axis along the handle's
    arc to about 1.45 rad; 4. pull the handle around the door's hinge, the hand turning with the door.
    """

    def reset(self, env: Any) -> None:
        """Start a new episode.

        Args:
            env: The robosuite env.
        """
        super().reset(env)
        self.grasp_rot = self.rot_start = np.eye(3)
        self.lever_start = self.lever_cmd = self.hinge_start = 0.0
        self.pivot, self.turn_axis, self.grip_start = np.zeros(3), np.zeros(3), np.zeros(3)
        self.hinge_pos, self.hinge_axis = np.zeros(3), np.array([0.0, 0.0, 1.0])

    def eef_rotation(self, env: Any) -> np.ndarray:
        """World rotation matrix of the gripper's grip site (z: approach, x: finger motion)."""
        robot = env.robots[0]
        site = robot.eef_site_id["right"] if isinstance(robot.eef_site_id, dict) else robot.eef_site_id
        return np.array(env.sim.data.site_xmat[site], dtype=np.float64).reshape(3, 3)

    def _rot_action(self, env: Any, target: np.ndarray) -> np.ndarray:
        """Normalised OSC_POSE rotation action towards the world rotation ``target``."""
        return np.clip(_rotation_vector(target @ self.eef_rotation(env).T) / _ROT_PER_UNIT, -1.0, 1.0)

    def _grasp_rotation(self, env: Any, lever_axis: np.ndarray) -> np.ndarray:
        """Gripper pointing along ``lever_axis`` (into the door), fingers moving vertically: the nearer of two."""
        z = lever_axis / np.linalg.norm(lever_axis)
        current = self.eef_rotation(env)
        options = []
        for sign in (1.0, -1.0):
            x = np.array([0.0, 0.0, sign])
            rot = np.stack([x, np.cross(z, x), z], axis=1)
            options.append((float(np.linalg.norm(_rotation_vector(rot @ current.T))), sign, rot))
        return min(options, key=lambda o: o[:2])[2]

    def act(self, env: Any) -> np.ndarray:
        """Next action from the handle, lever joint and hinge joint state."""
        sim = env.sim
        handle = np.array(sim.data.site_xpos[env.door_handle_site_id], dtype=np.float64)
        lever = float(sim.data.qpos[env.handle_qpos_addr])
        hinge = float(sim.data.qpos[env.hinge_qpos_addr])
        lever_joint = sim.model.joint_name2id(env.door.joints[1])
        lever_axis = np.array(sim.data.xaxis[lever_joint], dtype=np.float64)  # into the door; +angle turns it down
        self.counter += 1
        if self.phase == 0:  # in front of the handle, oriented for the grasp
            if self.counter == 1:
                self.grasp_rot = self._grasp_rotation(env, lever_axis)
            a, d = self.move(env, handle - lever_axis * _PRE_GRASP, -1.0, rot=self._rot_action(env, self.grasp_rot))
            rot_err = float(np.linalg.norm(_rotation_vector(self.grasp_rot @ self.eef_rotation(env).T)))
            if (d < 0.01 and rot_err < 0.05) or self.counter > 100:
                self.phase, self.counter = 1, 0
            return a
        if self.phase == 1:  # onto the handle
            a, d = self.move(env, handle, -1.0, speed=0.5, rot=self._rot_action(env, self.grasp_rot))
            if d < 0.006 or self.counter > 40:
                self.phase, self.counter = 2, 0
            return a
        if self.phase == 2:  # close
            a, _ = self.move(env, handle, 1.0, rot=self._rot_action(env, self.grasp_rot))
            if self.counter >= 10:
                self.phase, self.counter = 3, 0
                self.lever_start, self.lever_cmd = lever, lever
                self.pivot = np.array(sim.data.xanchor[lever_joint], dtype=np.float64)
                self.turn_axis = lever_axis
                self.grip_start, self.rot_start = self.eef(env), self.eef_rotation(env)
            return a
        if self.phase == 3:  # turn the lever: hand position and orientation follow its rotation
            self.lever_cmd = min(self.lever_cmd + _LEVER_RATE, _LEVER_TURN)
            turn = _axis_angle_matrix(self.turn_axis, self.lever_cmd - self.lever_start)
            target = self.pivot + turn @ (self.grip_start - self.pivot)
            a, _ = self.move(env, target, 1.0, rot=self._rot_action(env, turn @ self.rot_start))
            if lever > _LEVER_TURN - 0.1 or self.counter > 60:
                self.phase, self.counter = 4, 0
                hinge_joint = sim.model.joint_name2id(env.door.joints[0])
                self.hinge_start = hinge
                self.hinge_pos = np.array(sim.data.xanchor[hinge_joint], dtype=np.float64)
                self.hinge_axis = np.array(sim.data.xaxis[hinge_joint], dtype=np.float64)
                self.grip_start, self.rot_start = self.eef(env), turn @ self.rot_start
            return a
        # pull the handle around the hinge, the hand turning with the door (keeps the lever turned)
        swing = _axis_angle_matrix(self.hinge_axis, min(hinge + _DOOR_LEAD, _DOOR_OPEN) - self.hinge_start)
        target = self.hinge_pos + swing @ (self.grip_start - self.hinge_pos)
        a, _ = self.move(env, target, 1.0, rot=self._rot_action(env, swing @ self.rot_start))
        return a


class NutAssemblySquareExpert(RobosuiteExpert):
    """NutAssemblySquare: grasp the square nut's handle, carry it over the square peg, lower it."""

    def act(self, env: Any) -> np.ndarray:
        """Next action from the nut handle and peg positions."""
        sim = env.sim
        nut = env.nuts[env.nut_to_id["square"]]
        handle = np.array(sim.data.site_xpos[sim.model.site_name2id(nut.important_sites["handle"])], dtype=np.float64)
        nut_center = np.array(sim.data.body_xpos[env.obj_body_id[nut.name]], dtype=np.float64)
        peg = np.array(sim.data.body_xpos[env.peg1_body_id], dtype=np.float64)
        self.counter += 1
        if self.phase == 0:
            a, d = self.move(env, handle + [0, 0, 0.08], -1.0)
            if d < 0.01 or self.counter > 60:
                self.phase, self.counter = 1, 0
            return a
        if self.phase == 1:
            a, d = self.move(env, handle + [0, 0, -0.005], -1.0, speed=0.5)
            if d < 0.006 or self.counter > 40:
                self.phase, self.counter = 2, 0
            return a
        if self.phase == 2:
            a, _ = self.move(env, self.eef(env), 1.0)
            if self.counter >= 10:
                self.phase, self.counter = 3, 0
                self.offset = nut_center - self.eef(env)
            return a
        if self.phase == 3:  # up
            a, d = self.move(env, self.eef(env) * [1, 1, 0] + [0, 0, peg[2] + 0.2], 1.0)
            if d < 0.01 or self.counter > 40:
                self.phase, self.counter = 4, 0
            return a
        if self.phase == 4:  # over the peg (nut centre above the peg)
            want = np.array([peg[0], peg[1], peg[2] + 0.2]) - self.offset * [1, 1, 0]
            want[2] = peg[2] + 0.2
            a, d = self.move(env, want, 1.0, speed=0.6)
            if d < 0.006 or self.counter > 80:
                self.phase, self.counter = 5, 0
            return a
        if self.phase == 5:  # lower
            want = np.array([peg[0], peg[1], 0.0]) - self.offset * [1, 1, 0]
            want[2] = env.table_offset[2] + 0.04
            a, d = self.move(env, want, 1.0, speed=0.4)
            if d < 0.01 or self.counter > 60:
                self.phase, self.counter = 6, 0
            return a
        a, _ = self.move(env, self.eef(env), -1.0)
        return a


SCRIPTED_ROBOSUITE: dict[str, type[RobosuiteExpert]] = {
    "Lift": LiftExpert,
    "Door": DoorExpert,
    "NutAssemblySquare": NutAssemblySquareExpert,
}
"""Scripted robosuite experts by env name."""
