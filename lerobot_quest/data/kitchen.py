"""Franka Kitchen demonstrations from a scripted expert that plans on a private copy of FrankaKitchen-v1's model.

Each episode plans an ordered sequence of distinct subtasks (4 of the 7 by default, uniformly over the 840 ordered
sequences) and plays a script per subtask: a joint-space transit to an inverse-kinematics solution of a pre-grasp
pose (straight when it is clear of the scene, else through a via posture), then resolved-rate (damped least
squares) end-effector motions toward waypoints recomputed every step from the current object joint angles, and
gripper commands. Doors and the slide are grasped and pulled along their arc or rail, the knobs and the light
switch are pushed with the closed fingers, the kettle is carried to its goal. An episode ends at the step the env
reports the last planned subtask done; it is kept only if the env completed exactly the planned subtasks, in the
planned order, and each is still within the env's threshold then.

The expert reads the 30-d state the env returns (the recorded `observation.state`, for every obs_type), never the
image, so the state and the image datasets recorded from the same reset seeds hold the same episodes. Its
randomness (pre-grasp waypoint jitter, random via postures) comes from the reset seed alone.

FrankaKitchen-v1 facts it relies on (gymnasium_robotics/envs/franka_kitchen, and measurements of a research
prototype of this expert):

- `reset` puts robot and objects at the same `init_qpos` every time; the seed only draws the observation noise
  (robot joints +-1e-3 rad, objects +-5e-5), so the variety of the demonstrations is the expert's own.
- An action sets each arm actuator's target to the *observed* (noisy) joint position + 2 rad/s x action x 0.08 s.
  The position actuators' force kp (ctrl - q) is limited to 87 N m (joints 1-4) and 12 N m (joints 5-7), against
  joint damping 100 and 10, so the action is used as a velocity servo (`_joint_action`, `STEP_OFFSET_PER_SPEED`).
  A zero action lets the arm sag under gravity.
- A subtask counts as done when its joints (`OBS_ELEMENT_INDICES`, which index this state) are within
  `BONUS_THRESH` = 0.3 of `OBS_ELEMENT_GOALS`; completions latch (`remove_task_when_completed`).
- The fingertips reach 5 cm past the `end_effector` site; the finger actuators squeeze with only 7-15 N.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator, Sequence

import mujoco
import numpy as np

from lerobot_quest.data.expert import Attempt, reward_frame
from lerobot_quest.data.writer import Frame
from lerobot_quest.envs.kitchen import (KITCHEN_DEFAULT_IMAGE_SIZE, KITCHEN_TASKS, KitchenStateEnv, check_tasks,
                                       joint_positions, task_distances)

# Steps a recorded (and evaluated: the benchmark passes the same --env.episode_length) kitchen episode may last.
# FrankaKitchen-v1's and VQ-BeT's 280 would cut off 5 % of this expert's 4-task episodes (over 200 attempts its 4th
# completion came at step 218 on average, 90th percentile 254, max 332), every one of them a set with both the
# microwave and the hinge door, so the kept episodes' task orders would no longer be uniform. The joints cannot move
# faster than 0.7-1.1 rad/s against their damping and force limits; the first transit out of the start posture alone
# takes 30-50 steps.
KITCHEN_EPISODE_LENGTH = 360
TASKS_PER_EPISODE = 4  # as in the relay-kitchen demonstrations of BeT / VQ-BeT
WAYPOINT_JITTER = 0.01  # m, std of the random offset of pre-grasp waypoints (variety within one task order)

# ---- facts about the env -------------------------------------------------------------------------------------
CONTROL_DT = 0.08  # s: frame_skip 40 x timestep 2 ms
ACTION_TO_OFFSET = 2.0 * CONTROL_DT  # actuator target = observed qpos + action x 2 rad/s x dt
ARM_KP = np.array([870.0] * 4 + [120.0] * 3)  # position-actuator gains of the 7 arm joints
ARM_DAMPING = np.array([100.0] * 4 + [10.0] * 3)
# Joint speeds (rad/s) the actuators reach against their force limits and the damping (measured with full action
# plus gravity compensation); the hand moves at 0.15-0.5 m/s at most.
JOINT_SPEED = np.array([0.85, 0.7, 0.7, 0.75, 1.05, 1.05, 1.1])
# The actuator target is held for the whole step while the joint moves toward it: with the joint's inertia
# neglected, damping x qd = kp (target - q) - gravity is a first-order lag of time constant damping / kp (0.115 s,
# 0.083 s), comparable to the step. A joint moves by qd x dt in one step when the target leads it by
# qd x STEP_OFFSET_PER_SPEED + gravity / kp. (Offsetting by damping x qd / kp only, the steady-state answer, moves
# the joints at ~70 % of the commanded speed: 30 4-task episodes took 278 steps on average instead of 213.)
STEP_OFFSET_PER_SPEED = CONTROL_DT / (1 - np.exp(-CONTROL_DT * ARM_KP / ARM_DAMPING))
Q_LOW = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -1.6573, -2.8973])
Q_HIGH = np.array([2.8973, 1.7628, 2.8973, -0.4, 2.8973, 2.1127, 2.8973])
# Addresses in the 30-d state (= MuJoCo qpos) of the joints the scripts follow.
Q_LIGHT, Q_SLIDE, Q_HINGE, Q_MICROWAVE = 17, 19, 21, 22
KNOB = {"bottom burner": (11, "knob2_site", "knob_Joint_2"), "top burner": (15, "knob4_site", "knob_Joint_4")}

# ---- expert constants ----------------------------------------------------------------------------------------
# The elbow-up posture every IK solve starts from and is pulled toward, so that every subtask is done in the same
# arm-configuration family. (The start posture is elbow sideways with joint 2 past its limit; from that family the
# microwave is reached only with the elbow straight.)
Q_NOMINAL = np.array([0.3, -0.2, 0.0, -2.0, -2.2, 1.0, -0.7])
OPEN, CLOSE = 1.0, -1.0  # finger actions
ROBOT_CLEARANCE = 0.006  # m the robot's collision geoms are grown by for transit checks
PATH_CHECK_STEP = 0.04  # rad between the collision-checked postures of a joint-space path
# Where the gripper waits while a path is planned around an obstacle: pulled back toward the robot, pointing
# forward (+y), at a few heights (both finger orders are tried).
HUB_POSITIONS = ((-0.15, 0.32, 2.25), (-0.35, 0.30, 2.05), (0.05, 0.35, 2.40), (-0.3, 0.35, 2.35), (0.1, 0.30, 2.10))
RANDOM_VIAS = 30  # random via postures per spread (0.25 and 0.5 rad) around the joint-space midpoint
MAX_REGRASPS = 3  # grasps of a door or the slide handle
SLIDE_YAW_BESIDE_OPEN_HINGE = 0.4  # rad: the slide handle's approach beside an open hinge door (`slide_cabinet`)
X_AXIS, Y_AXIS, Z_AXIS = np.eye(3)

Action = np.ndarray
Script = Iterator[Action]


def sample_task_order(reset_seed: int, tasks: Sequence[str] = KITCHEN_TASKS,
                      n_tasks: int = TASKS_PER_EPISODE) -> tuple[str, ...]:
    """The episode's planned subtasks: `n_tasks` distinct ones of `tasks` (all, if fewer) in a uniformly random
    order (one of 840 for 4 of the 7), drawn from the reset seed."""
    rng = np.random.default_rng([reset_seed, 0])
    return tuple(tasks[i] for i in rng.permutation(len(tasks))[:n_tasks])


# ---- rotations -----------------------------------------------------------------------------------------------
def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """The rotation vector (world frame) that takes `current` to `target`."""
    quat, vel = np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(quat, (target @ current.T).flatten())
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    quat, matrix = np.zeros(4), np.zeros(9)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, float), float(angle))
    mujoco.mju_quat2Mat(matrix, quat)
    return matrix.reshape(3, 3)


def gripper_frame(pointing: np.ndarray, opening: np.ndarray) -> np.ndarray:
    """The gripper orientation with its pointing axis (site z) along `pointing` and the fingers opening along
    `opening` (site y), made orthogonal to it."""
    z = np.asarray(pointing, float) / np.linalg.norm(pointing)
    y = np.asarray(opening, float) - z * (np.asarray(opening, float) @ z)
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def swap_fingers(rotation: np.ndarray) -> np.ndarray:
    """The same grasp with the two fingers swapped (half a turn about the pointing axis): the gripper is
    symmetric, so both are solved and the one with more reach is kept."""
    return rotation @ np.diag([-1.0, -1.0, 1.0])


def same_fingers(rotation: np.ndarray) -> np.ndarray:
    return rotation


# ---- the private model ---------------------------------------------------------------------------------------
class ArmKinematics:
    """Kinematics on a private MjData of the env's model, set from the 30-d state (which is the full qpos): the
    end-effector pose and Jacobian, gravity torques, sites (also where a site would be at another joint angle)."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = model.site("end_effector").id
        self._jac_pos = np.zeros((3, model.nv))
        self._jac_rot = np.zeros((3, model.nv))
        self._bias = np.zeros(model.nv)
        self.qpos = np.zeros(model.nq)

    def update(self, qpos: np.ndarray) -> None:
        self.qpos = np.array(qpos, float)
        self.data.qpos[:] = self.qpos
        self.data.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def jacobian(self) -> np.ndarray:
        """(6, 7): end-effector linear and angular velocity per arm joint velocity."""
        mujoco.mj_jacSite(self.model, self.data, self._jac_pos, self._jac_rot, self.site_id)
        return np.vstack([self._jac_pos[:, :7], self._jac_rot[:, :7]])

    def gravity(self) -> np.ndarray:
        mujoco.mj_rne(self.model, self.data, 0, self._bias)  # qvel = 0: gravity only
        return self._bias[:7].copy()

    def site(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        site = self.data.site(name)
        return site.xpos.copy(), site.xmat.reshape(3, 3).copy()

    def site_at(self, name: str, qpos_address: int, value: float) -> tuple[np.ndarray, np.ndarray]:
        """The pose of a site if the joint at `qpos_address` had `value` (where a handle will be)."""
        saved = self.qpos
        moved = saved.copy()
        moved[qpos_address] = value
        self.data.qpos[:] = moved
        mujoco.mj_kinematics(self.model, self.data)
        pose = self.site(name)
        self.update(saved)
        return pose

    def joint_axis(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        joint = self.data.joint(name)
        return joint.xanchor.copy(), joint.xaxis.copy()

    def solve(self, position: np.ndarray, rotation: np.ndarray, q_seed: np.ndarray, q_pull: np.ndarray,
              iterations: int = 100, null_gain: float = 0.3, margin: float = 0.1) -> tuple[np.ndarray, float, float]:
        """IK by damped least squares, with an active set for joints held at their limits (less `margin`) and a
        null-space pull toward `q_pull`. Returns (arm joints, position error, rotation error)."""
        saved = self.qpos
        qpos = saved.copy()
        q = np.array(q_seed[:7], float)
        low, high = Q_LOW + margin, Q_HIGH - margin
        for _ in range(iterations):
            qpos[:7] = q
            self.update(qpos)
            p, rot = self.pose()
            error = np.concatenate([position - p, rotation_error(rotation, rot)])
            jac = self.jacobian()
            free = np.ones(7, bool)
            for _ in range(3):
                jac_free = jac * free
                inverse = jac_free.T @ np.linalg.inv(jac_free @ jac_free.T + 1e-4 * np.eye(6))
                dq = inverse @ error + ((np.eye(7) - inverse @ jac_free) @ (null_gain * (q_pull - q))) * free
                pinned = ((q <= low + 1e-6) & (dq < 0)) | ((q >= high - 1e-6) & (dq > 0))
                if not (pinned & free).any():
                    break
                free &= ~pinned
            largest = np.max(np.abs(dq))
            if largest > 0.3:
                dq *= 0.3 / largest
            q = np.clip(q + dq, low, high)
        qpos[:7] = q
        self.update(qpos)
        p, rot = self.pose()
        result = q.copy(), float(np.linalg.norm(position - p)), float(np.linalg.norm(rotation_error(rotation, rot)))
        self.update(saved)
        return result


class SceneCollisions:
    """Robot-versus-scene collision checks on a private copy of the model whose robot geoms are grown by
    `ROBOT_CLEARANCE`, at the current object state. (Scene geoms are contype 0 / conaffinity 1; the robot's
    collide with them.)"""

    def __init__(self, model: mujoco.MjModel):
        self.model = copy.deepcopy(model)
        self.data = mujoco.MjData(self.model)
        robot = {int(self.model.body_parentid[self.model.body("panda0_link0").id])}
        for body in range(self.model.nbody):  # bodies are numbered parents first
            if self.model.body_parentid[body] in robot:
                robot.add(body)
        self.robot_geom = np.isin(self.model.geom_bodyid, sorted(robot))
        self.model.geom_margin[self.robot_geom] += ROBOT_CLEARANCE

    def hit(self, qpos: np.ndarray) -> bool:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)
        return any(self.robot_geom[c.geom1] != self.robot_geom[c.geom2] and c.dist < ROBOT_CLEARANCE
                   for c in self.data.contact[:self.data.ncon])

    def path_clear(self, qpos: np.ndarray, q_from: np.ndarray, q_to: np.ndarray, ends: float = 0.06) -> bool:
        """Whether the straight joint path q_from -> q_to keeps the arm clear of the scene. Its first and last
        `ends` fractions (a gripper just leaving a handle, or arriving at a pre-grasp pose) are not checked."""
        n = max(2, int(np.ceil(np.abs(q_to - q_from).max() / PATH_CHECK_STEP)))
        q = np.array(qpos, float)
        for s in np.linspace(0.0, 1.0, n + 1):
            if ends <= s <= 1 - ends:
                q[:7] = q_from + s * (q_to - q_from)
                if self.hit(q):
                    return False
        return True


# ---- the scripts ---------------------------------------------------------------------------------------------
class KitchenScripts:
    """The scripts of one episode, as generators of actions: call `observe(state)` before each `next(script)`.
    Built per attempt; the private model (`kinematics`, `collisions`, `hubs`) is shared between attempts."""

    def __init__(self, kinematics: ArmKinematics, collisions: SceneCollisions, hubs: list[np.ndarray],
                 rng: np.random.Generator, jitter: float):
        self.kin = kinematics
        self.collisions = collisions
        self.hubs = hubs
        self.rng = rng
        self.jitter_std = jitter
        self.state = np.zeros(kinematics.model.nq)
        self.q_pull: np.ndarray | None = None  # the posture the resolved-rate motions pull toward (the last IK's)

    def observe(self, state: np.ndarray) -> None:
        self.state = np.asarray(state, float)
        self.kin.update(self.state)

    def episode(self, tasks: Sequence[str]) -> Script:
        scripts: dict[str, Callable[[], Script]] = {
            "microwave": self.microwave, "kettle": self.kettle, "light switch": self.light_switch,
            "slide cabinet": self.slide_cabinet, "hinge cabinet": self.hinge_cabinet,
            "bottom burner": lambda: self.burner("bottom burner"), "top burner": lambda: self.burner("top burner")}
        for task in tasks:
            yield from scripts[task]()

    # -- controllers
    def _joint_action(self, qd: np.ndarray, grip: float) -> Action:
        """The env action that moves the arm at joint velocities `qd` over the next step (the actuator target
        leads the joint by `STEP_OFFSET_PER_SPEED` x qd, plus what holds it against gravity). Velocities are
        scaled together to the reachable speeds, and joints within 0.08 rad of a limit are pushed back."""
        q = self.state[:7]
        near = 0.08
        qd = qd + np.where(q < Q_LOW + near, 3.0 * (Q_LOW + near - q), 0.0) \
            + np.where(q > Q_HIGH - near, 3.0 * (Q_HIGH - near - q), 0.0)
        scale = np.max(np.abs(qd) / JOINT_SPEED)
        if scale > 1:
            qd = qd / scale
        offset = qd * STEP_OFFSET_PER_SPEED + self.kin.gravity() / ARM_KP
        action = np.empty(9)
        action[:7] = offset / ACTION_TO_OFFSET
        action[7:] = grip
        return np.clip(action, -1.0, 1.0)

    def _cartesian(self, p_target: np.ndarray, r_target: np.ndarray, grip: float, gain: float = 9.0,
                   max_speed: float = 0.8, max_turn: float = 2.5,
                   null_gain: float = 0.5) -> tuple[Action, np.ndarray, np.ndarray]:
        """One resolved-rate step toward the end-effector pose; also returns the position and rotation errors."""
        p, rot = self.kin.pose()
        p_error, r_error = p_target - p, rotation_error(r_target, rot)
        velocity = gain * p_error
        speed = np.linalg.norm(velocity)
        if speed > max_speed:
            velocity *= max_speed / speed
        turn = 0.8 * gain * r_error
        rate = np.linalg.norm(turn)
        if rate > max_turn:
            turn *= max_turn / rate
        jac = self.kin.jacobian()
        inverse = jac.T @ np.linalg.inv(jac @ jac.T + 0.03 ** 2 * np.eye(6))
        qd = inverse @ np.concatenate([velocity, turn])
        if self.q_pull is not None:
            qd += (np.eye(7) - inverse @ jac) @ (null_gain * (self.q_pull - self.state[:7]))
        return self._joint_action(qd, grip), p_error, r_error

    # -- primitives
    def move(self, p: np.ndarray, rot: np.ndarray, grip: float, tol: float = 0.01, rot_tol: float = 0.08,
             max_steps: int = 40) -> Script:
        for _ in range(max_steps):
            action, p_error, r_error = self._cartesian(p, rot, grip)
            if np.linalg.norm(p_error) < tol and np.linalg.norm(r_error) < rot_tol:
                return
            yield action

    def hold(self, p: np.ndarray, rot: np.ndarray, grip: float, steps: int) -> Script:
        for _ in range(steps):
            yield self._cartesian(p, rot, grip)[0]

    def transit(self, q_target: np.ndarray, grip: float, tol: float = 0.05, max_steps: int = 80,
                gain: float = 8.0) -> Script:
        for _ in range(max_steps):
            error = q_target - self.state[:7]
            if np.abs(error).max() < tol:
                return
            yield self._joint_action(gain * error, grip)

    def _plan(self, p: np.ndarray, rot: np.ndarray, later: Sequence[tuple[np.ndarray, np.ndarray]]):
        """The IK posture for the pose (p, rot), from the nominal posture, for both finger orders. `later` lists
        the poses the subtask moves through afterwards (for the first finger order), solved in sequence to check
        that they stay clear of the joint limits. Keeps the finger order with the best reach, margin and transit
        time; returns (finger map, posture)."""
        best = None
        q_now = self.state[:7]
        for fingers in (same_fingers, swap_fingers):
            q, p_error, r_error = self.kin.solve(p, fingers(rot), Q_NOMINAL, Q_NOMINAL)
            q_first = q
            margin = np.min(np.minimum(q - Q_LOW, Q_HIGH - q))
            for p_later, r_later in later:
                q, p_later_error, r_later_error = self.kin.solve(p_later, fingers(r_later), q, q, iterations=60,
                                                                 null_gain=0.05)
                p_error, r_error = max(p_error, p_later_error), max(r_error, r_later_error)
                margin = min(margin, np.min(np.minimum(q - Q_LOW, Q_HIGH - q)))
            transit_steps = np.max(np.abs(q_first - q_now) / JOINT_SPEED) / CONTROL_DT
            score = (100 * p_error + 10 * r_error + transit_steps - 10 * min(margin, 0.3)
                     + (50 if margin < 0.15 else 0))
            if best is None or score < best[0]:
                best = (score, fingers, q_first)
        return best[1], best[2]

    def go(self, p: np.ndarray, rot: np.ndarray, grip: float = OPEN,
           later: Sequence[tuple[np.ndarray, np.ndarray]] = (), retry: bool = True):
        """Joint-space transit to an IK posture for (p, rot). When the straight path would hit the scene, go
        through the fastest clear via posture: the gripper 12 cm further out along the approach axis at either
        end, random postures around the path's midpoint, or the hub postures. When none is clear, back straight
        out toward the robot and plan again. Returns the finger map the subtask goes on with."""
        fingers, q_goal = self._plan(p, rot, later)
        self.q_pull = q_goal
        q_now = self.state[:7].copy()
        if not self.collisions.path_clear(self.state, q_now, q_goal):
            p_now, r_now = self.kin.pose()
            candidates = []
            for p_via, r_via, seed in ((p - 0.12 * rot[:, 2], fingers(rot), q_goal),
                                       (p_now - 0.12 * r_now[:, 2], r_now, q_now)):
                q_via, p_error, r_error = self.kin.solve(p_via, r_via, seed, seed, null_gain=0.1)
                if p_error < 0.02 and r_error < 0.1:
                    candidates.append(q_via)
            middle = 0.5 * (q_now + q_goal)
            candidates += [np.clip(middle + self.rng.normal(0.0, spread, 7), Q_LOW + 0.1, Q_HIGH - 0.1)
                           for spread in (0.25, 0.5) for _ in range(RANDOM_VIAS)]
            best = None
            for q_via in candidates + self.hubs:
                duration = np.max(np.abs(q_via - q_now) / JOINT_SPEED) + np.max(np.abs(q_goal - q_via) / JOINT_SPEED)
                if best is not None and duration >= best[0]:
                    continue
                if self.collisions.path_clear(self.state, q_now, q_via) and \
                        self.collisions.path_clear(self.state, q_via, q_goal):
                    best = (duration, q_via)
            if best is not None:
                # Blend through the via (tolerance 0.25 rad) only where the shortcut from there to the goal is clear
                # too: cutting the corner blindly pushed open doors back.
                yield from self.transit(best[1], grip, tol=0.25)
                if not self.collisions.path_clear(self.state, self.state[:7], q_goal):
                    yield from self.transit(best[1], grip)
            elif retry:
                p_now, r_now = self.kin.pose()
                yield from self.move(np.array([p_now[0], 0.33, np.clip(p_now[2], 2.0, 2.3)]), r_now, grip, tol=0.03,
                                     max_steps=20)
                return (yield from self.go(p, rot, grip, later, retry=False))
        yield from self.transit(q_goal, grip)
        return fingers

    def retreat(self, pointing: np.ndarray, distance: float = 0.10, grip: float = OPEN, max_steps: int = 12,
                y_max: float | None = None) -> Script:
        """Back the gripper off along -`pointing` by `distance` (keeping its orientation), then, given `y_max`,
        on toward the robot until the end effector is in front of the plane y = y_max."""
        p_start, rot = self.kin.pose()
        target = p_start - distance * np.asarray(pointing)
        for _ in range(max_steps):
            action, p_error, _ = self._cartesian(target, rot, grip)
            if np.linalg.norm(p_error) < 0.02:
                break
            yield action
        if y_max is not None:
            p, _ = self.kin.pose()
            if p[1] > y_max:
                yield from self.move(np.array([p[0], y_max - 0.01, p[2]]), rot, grip, tol=0.02, max_steps=12)

    def approach(self, p: np.ndarray, rot: np.ndarray, grip: float, tol: float = 0.006, max_steps: int = 25,
                 axial_step: float = 0.06) -> Script:
        """Move to (p, rot) along the gripper's pointing axis, as through a funnel: the lateral offset from the
        approach line is removed before the gripper advances, so a transit that ends a little off does not push
        the fingers into the handle."""
        pointing = rot[:, 2]
        for _ in range(max_steps):
            p_now, _ = self.kin.pose()
            offset = p - p_now
            axial = offset @ pointing
            lateral = offset - axial * pointing
            advance = axial if np.linalg.norm(lateral) < 0.01 else min(axial, 0.0)
            target = p_now + lateral + np.sign(advance) * min(abs(advance), axial_step) * pointing
            action, _, r_error = self._cartesian(target, rot, grip)
            if np.linalg.norm(offset) < tol and np.linalg.norm(r_error) < 0.1:
                return
            yield action

    def grasp(self, p: np.ndarray, rot: np.ndarray, max_steps: int = 25, close_within: float = 0.015,
              settle: int = 2) -> Script:
        """Approach a grasp pose with open fingers, closing them over the last 1.5 cm (they take 3-5 steps)."""
        yield from self.approach(p, rot, OPEN, tol=close_within, max_steps=max_steps)
        yield from self.hold(p, rot, CLOSE, settle + 2)

    def jitter(self, scale: float = 1.0) -> np.ndarray:
        return self.rng.normal(0.0, self.jitter_std * scale, 3)

    def _lost(self, p_handle: np.ndarray) -> bool:
        """The handle has slipped out of the fingers: it is away from the grasp point, or the fingers have shut."""
        p, _ = self.kin.pose()
        return np.linalg.norm(p - p_handle) > 0.05 or self.state[7:9].max() < 0.004

    # -- subtasks
    def _door(self, site: str, qpos_address: int, z: float, yaw: float, follow: float, goal: float, sign: int,
              lead: float, back: float = 0.10, max_arc: int = 45) -> Script:
        """Grasp a door's vertical handle bar and pull it along the door's arc (target `lead` rad ahead of the
        current angle) until the joint passes `goal`. The gripper is yawed by `yaw` from the door's normal at the
        grasp and then turns by only `follow` x the door angle, so the round bar turns between the fingers:
        following the door rigidly drives the arm into its joint limits. Re-grasps when the handle slips."""
        angle0 = self.state[qpos_address]
        normal0 = self.kin.site_at(site, qpos_address, angle0)[1] @ Y_AXIS  # handle frame y: into the door

        def pose(angle: float, off: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
            p, _ = self.kin.site_at(site, qpos_address, angle)
            normal = axis_rotation(Z_AXIS, yaw + follow * (angle - angle0)) @ normal0
            p = p - off * normal
            p[2] = z
            return p, gripper_frame(normal, np.cross(normal, Z_AXIS))

        p_pre, r_pre = pose(angle0, back)
        fingers = yield from self.go(p_pre + self.jitter(), r_pre,
                                     later=[pose(angle0), pose(angle0 + 0.5 * (goal - angle0)), pose(goal)])
        for _ in range(MAX_REGRASPS):
            p, rot = pose(self.state[qpos_address])
            yield from self.grasp(p, fingers(rot))
            lost = False
            for _ in range(max_arc):
                angle = self.state[qpos_address]
                if sign * (angle - goal) >= 0:
                    break
                if self._lost(pose(angle)[0]):
                    lost = True
                    break
                p, rot = pose(angle + sign * lead)
                yield self._cartesian(p, fingers(rot), CLOSE, null_gain=0.1)[0]
            p, rot = pose(self.state[qpos_address])
            yield from self.hold(p, fingers(rot), OPEN, 1)
            yield from self.retreat(fingers(rot)[:, 2], back)
            if not lost:
                break

    def microwave(self) -> Script:
        # Stops at -0.66 rad (threshold -0.45, goal -0.75): at -0.75 the elbow would be fully straight.
        yield from self._door("microhandle_site", Q_MICROWAVE, z=1.85, yaw=0.3, follow=0.5, goal=-0.66, sign=-1,
                              lead=0.3)
        # The open door's free edge is to the right of the gripper: pass below it (toward the robot) and up.
        p, rot = self.kin.pose()
        yield from self.move(np.array([p[0] + 0.12, min(p[1], 0.15), p[2] + 0.08]), rot, OPEN, tol=0.03,
                             max_steps=12)

    def hinge_cabinet(self) -> Script:
        # The right door (`hinge_site2`, nearer the robot) is scored, threshold 1.15 rad. It stops at 1.27: at the
        # goal 1.45 its handle would stand against the slide cabinet's and block it.
        yield from self._door("hinge_site2", Q_HINGE, z=2.55, yaw=0.3, follow=0.0, goal=1.27, sign=1, lead=0.3)

    def slide_cabinet(self) -> Script:
        """Grasp the handle (a vertical bar) and pull it along the rail (+x) to 0.30 m (threshold 0.07, goal 0.37).
        Beside an open hinge door (to the left of the handle) the gripper comes in yawed from the right: pointing
        straight in, the wrist would stand in the door."""
        yaw = SLIDE_YAW_BESIDE_OPEN_HINGE if self.state[Q_HINGE] > 0.5 else 0.0
        pointing = axis_rotation(Z_AXIS, yaw) @ Y_AXIS
        rot = gripper_frame(pointing, axis_rotation(Z_AXIS, yaw) @ X_AXIS)

        def pose(x: float, off: float = 0.0) -> np.ndarray:
            p, _ = self.kin.site_at("slide_site", Q_SLIDE, x)
            p = p - off * pointing
            p[2] = 2.55
            return p

        x0, goal = self.state[Q_SLIDE], 0.30
        fingers = yield from self.go(pose(x0, 0.10) + self.jitter(), rot, later=[(pose(x0), rot), (pose(goal), rot)])
        rot = fingers(rot)
        for _ in range(MAX_REGRASPS):
            yield from self.grasp(pose(self.state[Q_SLIDE]), rot)
            lost = False
            for _ in range(40):
                x = self.state[Q_SLIDE]
                if x >= goal:
                    break
                if self._lost(pose(x)):
                    lost = True
                    break
                yield self._cartesian(pose(x + 0.10), rot, CLOSE)[0]
            yield from self.hold(pose(self.state[Q_SLIDE]), rot, OPEN, 1)
            if not lost:
                break
            yield from self.retreat(pointing, 0.10)
        yield from self.retreat(pointing, 0.07, y_max=0.42)

    def burner(self, task: str) -> Script:
        """Push the lower end of the knob's bar around the knob axis with the closed fingers, to -0.82 rad
        (thresholds -0.58 bottom, -0.62 top). A grasp-and-twist slips: the knob's damping needs ~33 N at the
        bar's 3 cm lever, far above the finger squeeze, while closed fingers at their limit are rigid."""
        qpos_address, site, joint = KNOB[task]
        anchor, axis = self.kin.joint_axis(joint)
        p_knob, r_knob = self.kin.site(site)
        into_panel = -r_knob[:, 2]
        rot = gripper_frame(into_panel, r_knob[:, 0])
        # The knob turns toward negative angles, so the bar's lower end (knob frame -y) moves along -x: the fingers
        # sit on its +x side, 4 cm in front of the knob site (the bar stands only 3.6 cm proud of the disk).
        contact0 = p_knob + r_knob @ np.array([0.034, -0.030, 0.0]) - 0.041 * into_panel

        def contact(phi: float, off: float = 0.0) -> np.ndarray:
            return anchor + axis_rotation(axis, phi) @ (contact0 - anchor) - off * into_panel

        fingers = yield from self.go(contact(0.0, 0.08) + self.jitter(0.5), rot, grip=CLOSE,
                                     later=[(contact(0.0), rot), (contact(-1.1), axis_rotation(axis, -1.1) @ rot)])
        rot = fingers(rot)
        yield from self.approach(contact(0.0), rot, CLOSE, tol=0.004, max_steps=20)
        angle0 = self.state[qpos_address]
        best, stalled, retries = angle0, 0, 0
        for _ in range(40):
            angle = self.state[qpos_address]
            if angle <= -0.82:
                break
            best, stalled = (angle, 0) if angle < best - 0.005 else (best, stalled + 1)
            if stalled >= 6 and retries < 2:  # the fingers slid off the bar: set them on it again
                retries, stalled = retries + 1, 0
                phi = angle - angle0
                yield from self.retreat(into_panel, 0.04, grip=CLOSE, max_steps=6)
                yield from self.approach(contact(phi), axis_rotation(axis, phi) @ rot, CLOSE, tol=0.005, max_steps=12)
                continue
            # the contact point leads the knob by 1.2 rad; the gripper's roll follows the knob
            yield self._cartesian(contact(angle - angle0 - 1.2), axis_rotation(axis, angle - angle0 - 0.2) @ rot,
                                  CLOSE)[0]
        yield from self.retreat(into_panel, 0.07, grip=CLOSE, y_max=0.45)

    def light_switch(self) -> Script:
        """Push the switch lever (it turns about a vertical axis) to the left from its right side with the closed
        fingers, the fingertips kept in front of the hood, to -0.68 rad (threshold -0.40)."""
        rot = gripper_frame(Y_AXIS, X_AXIS)
        p_switch = self.kin.site("light_site")[0]
        y, z = p_switch[1] - 0.036, p_switch[2]
        start = np.array([p_switch[0] + 0.045, y, z])
        fingers = yield from self.go(start + self.jitter(0.5) - 0.08 * Y_AXIS, rot, grip=CLOSE,
                                     later=[(start, rot), (start - 0.13 * X_AXIS, rot)])
        rot = fingers(rot)
        yield from self.approach(start, rot, CLOSE, tol=0.006, max_steps=20)
        for _ in range(30):
            angle = self.state[Q_LIGHT]
            if angle <= -0.68:
                break
            x = self.kin.site_at("light_site", Q_LIGHT, angle)[0][0]
            yield self._cartesian(np.array([x + 0.038 - 0.06, y, z]), rot, CLOSE)[0]
        yield from self.retreat(Y_AXIS, 0.07, grip=CLOSE, y_max=0.45)

    def kettle(self) -> Script:
        """Grasp the handle bar with the gripper pitched 40 deg from vertical (a top-down grasp would put the
        forearm into the knob panel above the goal), lift 5 cm, carry to the goal position and yaw of
        `OBS_ELEMENT_GOALS`, set down, release, back off. (Moving it ~0.11 m toward the goal already counts.)"""
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS

        pitch = np.deg2rad(40)
        goal = np.array(OBS_ELEMENT_GOALS["kettle"][:3])
        goal_quat = OBS_ELEMENT_GOALS["kettle"][3:]
        goal_yaw = 2 * math.atan2(goal_quat[3], goal_quat[0])

        def frame(yaw: float) -> tuple[np.ndarray, np.ndarray]:
            pointing = axis_rotation(Z_AXIS, yaw) @ np.array([0.0, math.sin(pitch), -math.cos(pitch)])
            return pointing, gripper_frame(pointing, np.cross(pointing, axis_rotation(Z_AXIS, yaw) @ X_AXIS))

        p_handle, r_kettle = self.kin.site("kettle_site")
        pointing, rot = frame(math.atan2(r_kettle[1, 0], r_kettle[0, 0]))
        handle_goal = goal + (0.259 + 0.004) * Z_AXIS  # the handle site stands 0.259 m above the kettle's origin
        goal_pointing, goal_rot = frame(goal_yaw)
        fingers = yield from self.go(p_handle - 0.10 * pointing + self.jitter(0.5), rot,
                                     later=[(p_handle, rot), (p_handle + 0.06 * Z_AXIS, rot),
                                            (handle_goal + 0.05 * Z_AXIS, goal_rot)])
        rot, goal_rot = fingers(rot), fingers(goal_rot)
        yield from self.grasp(p_handle, rot, settle=3)
        yield from self.move(p_handle + 0.05 * Z_AXIS, rot, CLOSE, tol=0.02, max_steps=12)
        yield from self.move(handle_goal + 0.05 * Z_AXIS, goal_rot, CLOSE, tol=0.025, max_steps=40)
        yield from self.move(handle_goal, goal_rot, CLOSE, tol=0.01, max_steps=12)
        yield from self.hold(handle_goal, goal_rot, OPEN, 2)
        yield from self.retreat(goal_pointing, 0.12)  # fingertips reach 5 cm past the site: clear the 3 cm bar


# ---- the expert ----------------------------------------------------------------------------------------------
class KitchenExpert:
    """An `EpisodeExpert` for `--env.type=kitchen`: owns one `KitchenStateEnv` that scores all seven tasks, as
    `lerobot-eval --env.type=kitchen` does, and plays planned task sequences in it: each episode does
    `tasks_per_episode` of `tasks` (all of them, if fewer) in a random order."""

    def __init__(self, obs_type: str = "state", episode_length: int = KITCHEN_EPISODE_LENGTH,
                 image_size: int = KITCHEN_DEFAULT_IMAGE_SIZE, tasks: Sequence[str] = KITCHEN_TASKS,
                 tasks_per_episode: int = TASKS_PER_EPISODE, jitter: float = WAYPOINT_JITTER):
        if tasks_per_episode < 1:
            raise ValueError(f"tasks_per_episode must be >= 1, got {tasks_per_episode}")
        if jitter < 0:
            raise ValueError(f"jitter (the std of the grasp waypoints' offsets, m) must be >= 0, got {jitter}")
        self.obs_type = obs_type
        self.episode_length = episode_length
        self.tasks = check_tasks(tasks)
        self.tasks_per_episode = tasks_per_episode
        self.jitter = jitter
        self.env = KitchenStateEnv(tasks=KITCHEN_TASKS, obs_type=obs_type, episode_length=episode_length,
                                   image_size=image_size)
        model = self.env._env.model
        self.kinematics = ArmKinematics(model)
        self.collisions = SceneCollisions(model)
        self.hubs = self._hub_postures()

    def _hub_postures(self) -> list[np.ndarray]:
        """IK postures for `HUB_POSITIONS` (they depend on the arm's kinematics only, not on the state)."""
        self.kinematics.update(self.env._env.data.qpos)
        hubs = []
        for position in HUB_POSITIONS:
            for rot in (gripper_frame(Y_AXIS, X_AXIS), swap_fingers(gripper_frame(Y_AXIS, X_AXIS))):
                q, p_error, r_error = self.kinematics.solve(np.array(position), rot, Q_NOMINAL, Q_NOMINAL)
                if p_error < 0.01 and r_error < 0.05:
                    hubs.append(q)
        return hubs

    def attempt(self, reset_seed: int, order: Sequence[str] | None = None) -> Attempt:
        """One episode from `env.reset(seed=reset_seed)` doing the subtasks `order` in that order (default:
        `sample_task_order(reset_seed, tasks, tasks_per_episode)`). The expert's randomness comes from
        `default_rng([reset_seed, 1])`, so an attempt is reproducible on its own."""
        planned = check_tasks(order) if order is not None else \
            sample_task_order(reset_seed, self.tasks, self.tasks_per_episode)
        planned_indices = [KITCHEN_TASKS.index(task) for task in planned]
        obs, info = self.env.reset(seed=reset_seed)
        scripts = KitchenScripts(self.kinematics, self.collisions, self.hubs, np.random.default_rng([reset_seed, 1]),
                                 self.jitter)
        script = scripts.episode(planned)
        frames: list[Frame] = []
        for _ in range(self.episode_length):
            scripts.observe(joint_positions(obs["agent_pos"], obs.get("environment_state")))
            try:
                action = next(script).astype(np.float32)
            except StopIteration:  # the scripts ended without the env reporting every planned task done
                break
            next_obs, reward, _, _, info = self.env.step(action)
            done = all(index in info["goal_order"] for index in planned_indices)
            frames.append(reward_frame(obs, action, reward, done, self.env.task_description))
            obs = next_obs
            if done:
                break
        achieved = list(info["goal_order"])
        # the env's completions latch: also ask that no planned task was undone (a door pushed back) by the end
        still_done = bool(np.all(task_distances(self.env._env.data.qpos[None], planned) < 1.0))
        success = achieved == planned_indices and still_done
        return Attempt(success=success, score=float(sum(index in achieved for index in planned_indices)),
                       frames=frames if success else None, order=achieved)

    def close(self) -> None:
        self.env.close()
