"""Scripted robosuite experts from privileged simulator state.

robosuite (default ``OSC_POSE`` controller, 7-D delta action ``[dpos(3), drot(3), gripper]``):

* [`LiftExpert`][fourierpc.integrations.robosuite.experts.LiftExpert]: above the cube, down, close, lift.
* [`DoorExpert`][fourierpc.integrations.robosuite.experts.DoorExpert]: grasp the lever handle head-on, turn it (wrist and
  hand along its arc) past the spring latch, swing the door open along the hinge circle.
* [`NutAssemblySquareExpert`][fourierpc.integrations.robosuite.experts.NutAssemblySquareExpert]: grasp the square nut's
  handle, carry it above the peg, lower it.

Every expert is a small state machine: ``reset(env)`` then ``act(env) -> action`` each step, reading
poses from the simulator (never from observations the policy sees).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DoorExpert", "LiftExpert", "NutAssemblySquareExpert", "RobosuiteExpert", "SCRIPTED_ROBOSUITE"]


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
