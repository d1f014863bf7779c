"""Scripted experts from privileged simulator state, for tasks without a motion-planning solver.

ManiSkill3 (``pd_ee_delta_pos``, 4-D action ``[dx, dy, dz, gripper]`` normalised to ``[-1, 1]`` = 0.1 m):

* [`PokeCubeExpert`][fourierpc.integrations.maniskill.experts.PokeCubeExpert]: grasp the peg at its middle, line it up with
  the cube, push the cube into the target with the peg's head, hold still.
* [`RollBallExpert`][fourierpc.integrations.maniskill.experts.RollBallExpert]: grasp the ball, set it down where the
  fingertips' flat front face points at the target, strike it flat at full speed.

Every expert is a small state machine: ``reset(env)`` then ``act(env) -> action`` each step, reading
poses from the simulator (never from observations the policy sees).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fourierpc.geometry import quat_to_matrix

__all__ = ["ManiSkillExpert", "PokeCubeExpert", "RollBallExpert", "SCRIPTED_MANISKILL"]


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "cpu"):
        x = x.cpu().numpy()
    return np.asarray(x, dtype=np.float64).reshape(-1)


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
        return quat_to_matrix(np.array([q[1], q[2], q[3], q[0]]))

    def _to_action(self, env: Any, world_delta: np.ndarray, gripper: float, speed: float = 1.0) -> np.ndarray:
        """Action for a world-frame TCP displacement (metres), scaled down uniformly to ``speed``."""
        delta = self._root_rotation(env).T @ world_delta / self.step_size
        m = float(np.abs(delta).max())
        if m > speed:
            delta = delta * (speed / m)
        return np.concatenate([delta, [gripper]]).astype(np.float32)

    def move(self, env: Any, target: np.ndarray, gripper: float, speed: float = 1.0) -> tuple[np.ndarray, float]:
        """[`ManiSkillExpert.move`][fourierpc.integrations.maniskill.experts.ManiSkillExpert.move] in the robot's root frame.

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
        n = quat_to_matrix(np.array([q[1], q[2], q[3], q[0]]))[:, 0].copy()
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
