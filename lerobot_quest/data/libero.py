"""LIBERO pick-and-place demonstrations (libero_spatial, libero_object) from a scripted expert, recorded through the
env `lerobot-eval --env.type=libero` builds.

The expert is privileged: it reads object poses and collision geometry from the MuJoCo model inside LeRobot's
`LiberoEnv` and the goal from the task's BDDL (`On(bowl, plate)`, `In(ketchup, basket_contain_region)`), and
outputs the env's own 7-d action (robosuite OSC_POSE deltas, 20 Hz). Waypoints for the grip site, re-targeted every
step from the live object poses: hover above the grasp point -> descend (the last 3 cm slowly) -> close -> [slide
free of anything overhanging] -> lift (the first 3 cm slowly) -> carry at a clearing height -> lower -> release.
A lift that leaves the object behind or an object slipping in the hand sends the hand up to plan another grasp.

Two passes per attempt: the episode is planned and played on a headless copy of LeRobot's env (the same
`LiberoEnv` class, its robosuite env built without renderer or cameras: 7-9x cheaper on a CPU), and only a
success is replayed, action for action, in the vector env `lerobot-eval` builds, cameras on, where every frame is
what lerobot-eval hands a policy (`preprocess_observation` + `LiberoProcessorStep`). Rendering does not touch the
simulation, so the replay reaches the same MuJoCo states bit for bit; an attempt counts as a success only if the
replay ends in the env's own `is_success`.

Scenes: recording resets with `init_states=False` (a fresh layout sampled from the BDDL's regions) from reset seeds
TRAIN_SEED_OFFSET + seed + i, while `lerobot-eval --env.type=libero` (`init_states=True`) plays LIBERO's 50 shipped
init states (episode k: init state k mod 50, seed --seed + k): the recorded scenes are never the evaluated ones.

hf-libero facts this relies on (measured with a research prototype, 200/200 successes on both suites):

- `reset(seed)` seeds numpy's global RNG, and every hard reset re-samples the layout and the fixtures' positions
  (`model.body_pos` of a cabinet, a stove) from it. A task whose BDDL opens a drawer appends one more
  `OpenCloseSampler` to the env at every hard reset, so its scene would depend on how many resets the env did
  before: such an env is rebuilt before each attempt (`_fresh_scene`), making every scene a function of its seed.
- The env terminates at the first success, which fires before the release (`On`: contact and origins within 3 cm
  in xy; `In`: the origin inside the region): demonstrations end with the object still in the hand.
- The gripper action is sign-only: +1 closes and -1 opens each finger by 1/8 of its travel per step, 0 holds.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from lerobot_quest.data.convert.libero import CAMERAS
from lerobot_quest.data.expert import Attempt, reward_columns
from lerobot_quest.data.kitchen import axis_rotation, rotation_error
from lerobot_quest.data.writer import Frame
# First: lerobot_quest.envs.libero sets hf-libero up for an offline import (or names the missing extra).
from lerobot_quest.envs.libero import benchmark

from lerobot.envs import libero as lerobot_libero  # noqa: E402
from lerobot.envs.configs import LiberoEnv as LiberoEnvConfig  # noqa: E402
from lerobot.envs.factory import make_env  # noqa: E402
from lerobot.envs.utils import preprocess_observation  # noqa: E402
from libero.libero.envs.env_wrapper import ControlEnv  # noqa: E402

# The suites whose tasks are one On/In goal on a bowl or a box-like object, which the grasp search covers.
EXPERT_SUITES = ("libero_spatial", "libero_object")
ARM_NOISE = 0.05  # default std of the Gaussian noise on the 6 arm action dims (diversity; 20/20 with it)
GRASP_JITTER = 1.0  # 0..1: random choice among near-best grasps, jitter of the grasp point and heights

# OSC_POSE: an action of 1 moves the controller's goal 5 cm / 0.5 rad (world-frame axis-angle) from the pose.
ROT_SCALE = 0.5
POS_GAIN = 10.0  # position action = gain x error in m, scaled down to the phase's speed cap
OPEN, CLOSE = -1.0, 1.0
Z_AXIS = np.array([0.0, 0.0, 1.0])
# The Panda's grip site pointing down with the fingers closing along world x; a yaw turns it about world z.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_")
HOVER = 0.10  # m above the grasp point
PALM_MARGIN = 0.010  # the palm stays this far above the grasped object's top (a bowl's rim, a box's top)
CARRY_CLEARANCE = 0.05  # the held object's bottom clears everything near the carry path by this much
REACH = 0.70  # m from the shoulder: farther grasps are penalised (the elbow stops about 0.78 m out)
RETRIES = 2  # new grasps after a failed one
# One +1 gripper step closes each finger by 1/8 of its 3.9 cm travel. A few steps before a grasp shrink the open
# hand's footprint (a bowl in a drawer, whose walls stand above its rim); a 0 command then holds the opening.
FINGER_TRAVEL, GRIPPER_STEP = 0.0387, 0.125
PRECLOSE_STEPS = (0, 4, 6)
BOX_SAMPLES = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)], dtype=float)
CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


def check_task_ids(suite: str, task_ids: list[int] | None) -> list[int]:
    """The task ids to record (all of the suite's when None), or an error naming the flag at fault."""
    if suite not in EXPERT_SUITES:
        raise ValueError(f"--suite must be one of {EXPERT_SUITES} (the pick-and-place suites the expert scripts), "
                         f"got {suite!r}")
    n_tasks = benchmark.get_benchmark_dict()[suite]().n_tasks
    ids = list(range(n_tasks)) if task_ids is None else [int(t) for t in task_ids]
    outside = [t for t in ids if not 0 <= t < n_tasks]
    if not ids or outside or len(set(ids)) != len(ids):
        raise ValueError(f"--task_ids must be distinct task ids of {suite} (0..{n_tasks - 1}), got {task_ids}")
    return ids


# ---- the scene, from the simulator --------------------------------------------------------------------------
@dataclass
class Box:
    """A collision geom as an oriented box: its AABB in its own frame, placed in the world."""

    body: str
    center: np.ndarray
    rot: np.ndarray
    half: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        outside = np.maximum(np.abs((points - self.center) @ self.rot) - self.half, 0.0)
        return np.linalg.norm(outside, axis=-1)

    def top(self) -> float:
        return float(self.center[2] + np.abs(self.rot[2]) @ self.half)

    def xy_distance(self, points: np.ndarray) -> np.ndarray:
        """Horizontal distance from points (N, 2) to the box's footprint (its projection's bounding box)."""
        extent = np.abs(self.rot[:2]) @ self.half
        return np.linalg.norm(np.maximum(np.abs(points - self.center[:2]) - extent, 0.0), axis=-1)


def root_body(model, body_id: int) -> int:
    while model.body_parentid[body_id] != 0:
        body_id = model.body_parentid[body_id]
    return body_id


def _colliding(model, geom: int) -> bool:
    return bool(model.geom_contype[geom] or model.geom_conaffinity[geom])


def _geom_points(data, model, geom: int, samples: np.ndarray) -> np.ndarray:
    """World points of a geom's AABB at `samples` (in units of its half sizes)."""
    rot, aabb = data.geom_xmat[geom].reshape(3, 3), model.geom_aabb[geom]
    return data.geom_xpos[geom] + (aabb[:3] + samples * aabb[3:]) @ rot.T


def collision_boxes(raw, exclude_root: int) -> list[Box]:
    """Every colliding geom but the floor's, the robot's and those of the `exclude_root` subtree."""
    model, data = raw.sim.model, raw.sim.data
    boxes = []
    for geom in range(model.ngeom):
        body = model.geom_bodyid[geom]
        if not _colliding(model, geom) or body == 0:
            continue
        root = root_body(model, body)
        name = model.body_id2name(root) or ""
        if root == exclude_root or name.startswith(ROBOT_PREFIXES):
            continue
        rot, aabb = data.geom_xmat[geom].reshape(3, 3), model.geom_aabb[geom]
        boxes.append(Box(name, data.geom_xpos[geom] + rot @ aabb[:3], rot.copy(), aabb[3:].copy()))
    return boxes


def object_points(raw, name: str, samples: np.ndarray = CORNERS) -> np.ndarray:
    """World points (corners by default) of an object's collision geoms."""
    model, data = raw.sim.model, raw.sim.data
    root = root_body(model, raw.obj_body_id[name])
    return np.concatenate([_geom_points(data, model, geom, samples) for geom in range(model.ngeom)
                           if _colliding(model, geom) and root_body(model, model.geom_bodyid[geom]) == root])


def object_extent(raw, name: str) -> tuple[np.ndarray, np.ndarray]:
    """World-axis bounding box (min, max) of an object's collision geoms."""
    points = object_points(raw, name)
    return points.min(0), points.max(0)


def table_top(raw) -> float:
    """The workspace surface: the table's collision top, or the floor (0) in LIBERO's floor scenes."""
    model, data = raw.sim.model, raw.sim.data
    tops = [float(_geom_points(data, model, geom, CORNERS)[:, 2].max()) for geom in range(model.ngeom)
            if _colliding(model, geom)
            and model.body_id2name(root_body(model, model.geom_bodyid[geom])) in ("table", "main_table")]
    return max(tops, default=0.0)


def gripper_boxes(raw) -> list[tuple[np.ndarray, np.ndarray]]:
    """The gripper's collision geoms as boxes (centre, half size) in the grip-site frame (x: the fingers' closing
    axis, z: toward the fingertips), measured on the model as it is (open)."""
    model, data = raw.sim.model, raw.sim.data
    site = raw.robots[0].eef_site_id
    origin, frame = data.site_xpos[site], data.site_xmat[site].reshape(3, 3)
    boxes = []
    for geom in range(model.ngeom):
        if (model.geom_id2name(geom) or "").startswith("gripper0_") and _colliding(model, geom):
            local = (_geom_points(data, model, geom, CORNERS) - origin) @ frame
            boxes.append((0.5 * (local.min(0) + local.max(0)), 0.5 * (local.max(0) - local.min(0))))
    return boxes


def is_finger(center: np.ndarray, half: np.ndarray) -> bool:
    """A finger's box: narrow along the closing axis and off the site's centre (it moves when the hand closes)."""
    return bool(half[0] < 0.03 and abs(center[0]) > 0.02)


@dataclass
class Goal:
    """The task's single goal: put `obj` on `target`, or into the region `site` of `target`."""

    predicate: str
    obj: str
    target: str
    site: str | None = None


def parse_goal(raw) -> Goal:
    goal = raw.parsed_problem["goal_state"]
    if len(goal) != 1 or goal[0][0] not in ("on", "in"):
        raise NotImplementedError(f"the LIBERO expert scripts one On or In goal, not {goal}")
    predicate, obj, target = goal[0]
    if predicate == "on":
        return Goal(predicate, obj, target)
    body = next(name for name in raw.objects_dict if target.startswith(name + "_"))
    return Goal(predicate, obj, body, site=target)


# ---- the script ----------------------------------------------------------------------------------------------
@dataclass
class Grasp:
    offset: np.ndarray  # grasp point relative to the object's origin
    yaw: float
    preclose: int  # gripper steps closed before the descent


class PickPlaceScript:
    """One episode's closed-loop waypoint follower on the robosuite env `raw`: `act(eef_pos, eef_mat)` -> the
    7-d action. Its randomness (`noise` on the arm dims, grasp `jitter`) comes from `rng`."""

    def __init__(self, raw, rng: np.random.Generator, noise: float = ARM_NOISE, jitter: float = GRASP_JITTER):
        self.raw, self.rng, self.noise, self.jitter = raw, rng, noise, jitter
        self.goal = parse_goal(raw)
        model = raw.sim.model
        self.obj_id = raw.obj_body_id[self.goal.obj]
        self.target_id = raw.obj_body_id[self.goal.target]
        self.table_z = table_top(raw)
        self.shoulder = np.array(raw.sim.data.body_xpos[model.body_name2id("robot0_base")]) + [0, 0, 0.333]
        self.gripper = gripper_boxes(raw)
        # the hand's lowest point above the grip site (not the fingers'): what must stay above the object's top
        hand = [c + h for c, h in self.gripper if (c + h)[2] < 0 and h[0] > 0.05]
        self.palm_above_site = -max(p[2] for p in hand) if hand else 0.026
        self.obstacles = collision_boxes(raw, root_body(model, self.obj_id))
        self.phase, self.phase_steps, self.steps, self.tries = "hover", 0, 0, 0
        self.failed: list[Grasp] = []
        self.log: list[str] = []  # phase changes and why, for a failed attempt's debug log
        self._plan_grasp()

    def pos(self, body_id: int) -> np.ndarray:
        return np.array(self.raw.sim.data.body_xpos[body_id])

    # -- planning
    def _gripper_points(self, point: np.ndarray, rot: np.ndarray, inward: float) -> np.ndarray:
        """Sample points of the gripper at grip-site pose (point, rot), the fingers moved `inward` (m)."""
        points = []
        for center, half in self.gripper:
            if is_finger(center, half):
                center = center - [np.sign(center[0]) * inward, 0, 0]
            points.append(point + (center + BOX_SAMPLES * half) @ rot.T)
        return np.concatenate(points)

    def _clearance(self, point: np.ndarray, rot: np.ndarray, preclose: int) -> float:
        points = self._gripper_points(point, rot, FINGER_TRAVEL * min(preclose * GRIPPER_STEP, 1.0))
        return min((float(box.distance(points).min()) for box in self.obstacles), default=1.0)

    def _candidates(self, lo: np.ndarray, hi: np.ndarray, grasp_z: float) -> list[tuple[np.ndarray, float, int]]:
        """(grasp point, yaw, pre-close steps) to score. A bowl: 24 points on the rim, the fingers closing radially
        on its wall (one inside), open or pre-closed. Anything else: its collision box's centre, 12 yaws."""
        center = self.pos(self.obj_id)
        if "bowl" in self.goal.obj:
            radius = 0.5 * float(np.mean(hi[:2] - lo[:2])) - 0.004  # 4 mm inside the outer radius
            candidates = []
            for phi in np.linspace(-np.pi, np.pi, 24, endpoint=False):
                point = np.array([center[0] + radius * np.cos(phi), center[1] + radius * np.sin(phi), grasp_z])
                candidates += [(point, phi % np.pi - np.pi / 2, steps) for steps in PRECLOSE_STEPS]
            return candidates
        base = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), grasp_z])
        return [(base, yaw, 0) for yaw in np.linspace(-np.pi / 2, np.pi / 2, 12, endpoint=False)]

    def _score(self, point: np.ndarray, yaw: float, preclose: int, size_xy: np.ndarray) -> float:
        """Clearance of the gripper at the grasp and 4 cm above it (capped at 2 cm), minus costs for yaw,
        pre-closing, reach and (not a bowl) closing across a wide side; a grasp like a failed one is penalised."""
        rot = axis_rotation(Z_AXIS, yaw) @ R_DOWN
        clearance = min(self._clearance(point, rot, preclose), self._clearance(point + [0, 0, 0.04], rot, preclose))
        reach = float(np.linalg.norm(point - self.shoulder))
        score = min(clearance, 0.02) - 0.003 * abs(yaw) - 0.5 * max(reach - REACH, 0.0) - 0.0005 * preclose
        if "bowl" not in self.goal.obj:
            span = abs(rot[0, 0]) * size_xy[0] + abs(rot[1, 0]) * size_xy[1]
            score -= 0.05 * span + 0.5 * max(span - 0.07, 0.0)
        offset = point - self.pos(self.obj_id)
        for failed in self.failed:
            if abs((yaw - failed.yaw + np.pi / 2) % np.pi - np.pi / 2) < 0.3 and \
                    np.linalg.norm(offset - failed.offset) < 0.03:
                score -= 0.01
        return score

    def _plan_grasp(self) -> None:
        lo, hi = object_extent(self.raw, self.goal.obj)
        center = self.pos(self.obj_id)
        self.bottom_offset = lo[2] - center[2]
        # world up in the object's frame as it rests now: what the carry keeps up
        self.obj_up = np.array(self.raw.sim.data.body_xmat[self.obj_id]).reshape(3, 3).T @ Z_AXIS
        # the palm above the object's top, the fingertips above the support
        grasp_z = max(hi[2] - self.palm_above_site + PALM_MARGIN, lo[2] + 0.015)
        grasp_z -= 0.004 * self.jitter * self.rng.uniform(0, 1)
        scored = sorted(((self._score(point, yaw, steps, hi[:2] - lo[:2]), i, point, yaw, steps)
                         for i, (point, yaw, steps) in enumerate(self._candidates(lo, hi, grasp_z))),
                        key=lambda item: (-item[0], item[1]))
        near_best = [item for item in scored if item[0] >= scored[0][0] - 0.003 * self.jitter]
        _, _, point, yaw, preclose = near_best[self.rng.integers(len(near_best))] if self.jitter else scored[0]
        offset = point - center
        offset[:2] += self.rng.normal(0, 0.003 * self.jitter, 2)
        self.grasp = Grasp(offset, float(yaw), int(preclose))
        self.preclose_left = self.grasp.preclose
        self.rot_target = axis_rotation(Z_AXIS, self.grasp.yaw) @ R_DOWN
        self.hover = HOVER * (1.0 + 0.3 * self.jitter * self.rng.uniform(-1, 1))
        self.log.append(f"grasp yaw={np.degrees(yaw):.0f} preclose={preclose} offset={np.round(offset, 3).tolist()}")

    def _approach_grip(self) -> float:
        """Open while approaching, or pre-close by a few steps and then hold."""
        if self.grasp.preclose == 0:
            return OPEN
        if self.preclose_left > 0:
            self.preclose_left -= 1
            return CLOSE
        return 0.0

    def _slide_free(self, eef_pos: np.ndarray, eef_mat: np.ndarray) -> np.ndarray:
        """A short horizontal slide after which the grasped object and the closed fingers rise 12 cm straight up
        without touching anything (the cabinet's frame over a half-open drawer); zero if none is needed or found."""
        points = [object_points(self.raw, self.goal.obj, BOX_SAMPLES)]
        for center, half in self.gripper:
            if is_finger(center, half):
                center = center - [np.sign(center[0]) * (FINGER_TRAVEL - 0.004), 0, 0]
                points.append(eef_pos + (center + BOX_SAMPLES * half) @ eef_mat.T)
        points = np.concatenate(points)
        near = [b for b in self.obstacles if b.xy_distance(self.pos(self.obj_id)[None, :2])[0] < 0.25]

        def clear(slide: np.ndarray) -> bool:
            return not any(float(b.distance(points + slide * s + [0, 0, dz]).min()) < 0.002 for b in near
                           for s, dz in ((0.5, 0.004), (1.0, 0.004), (1.0, 0.012), (1.0, 0.025), (1.0, 0.04),
                                         (1.0, 0.06), (1.0, 0.09), (1.0, 0.12)))

        if clear(np.zeros(3)):
            return np.zeros(3)
        for distance in (0.005, 0.01, 0.015, 0.02, 0.03, 0.04):
            for phi in np.linspace(-np.pi, np.pi, 16, endpoint=False):
                slide = distance * np.array([np.cos(phi), np.sin(phi), 0.0])
                if clear(slide):
                    return slide
        return np.zeros(3)

    def _carry_height(self, start: np.ndarray, end: np.ndarray) -> float:
        """Grip-site height at which the held object's bottom clears every obstacle whose footprint is within
        8 cm of the straight carry path (the target's included)."""
        path = np.linspace(start[:2], end, 20)
        top = max([self.table_z] + [box.top() for box in self.obstacles if box.xy_distance(path).min() < 0.08])
        return top + CARRY_CLEARANCE + self.bottom_below_grip

    def _place_xy(self, eef_pos: np.ndarray, obj: np.ndarray) -> np.ndarray:
        """The grip site's xy that puts the held object's origin over the target point."""
        if self.goal.site is not None:
            spot = np.array(self.raw.sim.data.get_site_xpos(self.goal.site))[:2]
        else:
            spot = self.pos(self.target_id)[:2]
        return spot + (eef_pos[:2] - obj[:2])

    def _support_z(self) -> float:
        """The height the object is put down at: the target's top (On), 1 cm above its floor (In)."""
        lo, hi = object_extent(self.raw, self.goal.target)
        return float(hi[2]) if self.goal.predicate == "on" else float(lo[2] + 0.01)

    # -- control
    def _drive(self, target: np.ndarray, eef_pos: np.ndarray, eef_mat: np.ndarray, grip: float,
               speed: float = 1.0, level: bool = False) -> np.ndarray:
        """Clipped P-control toward `target` and the grasp orientation; `level`: while holding, tilt the hand so
        that the object stays as it rested (a rim-held bowl tilts when squeezed), keeping the yaw."""
        move = POS_GAIN * (target - eef_pos)
        if np.abs(move).max() > speed:
            move *= speed / np.abs(move).max()
        turn = rotation_error(self.rot_target, eef_mat)
        if level:
            up = np.array(self.raw.sim.data.body_xmat[self.obj_id]).reshape(3, 3) @ self.obj_up
            axis = np.cross(up, Z_AXIS)
            tilt = np.arcsin(np.clip(np.linalg.norm(axis), 0.0, 1.0))
            turn = (axis / np.linalg.norm(axis) * tilt if tilt > 1e-6 else np.zeros(3)) + [0.0, 0.0, turn[2]]
        action = np.concatenate([move, np.clip(turn / ROT_SCALE, -1.0, 1.0), [grip]])
        action[:6] += self.rng.normal(0, self.noise, 6) if self.noise else 0.0
        return np.clip(action, -1.0, 1.0)

    def _next(self, phase: str) -> None:
        self.log.append(f"{self.steps}:{phase}")
        self.phase, self.phase_steps = phase, 0

    def _touching(self, a: str, b: str) -> bool:
        return bool(self.raw.check_contact(self.raw.get_object(a), self.raw.get_object(b)))

    def _regrasp(self, why: str, eef_pos: np.ndarray, eef_mat: np.ndarray) -> np.ndarray:
        """Open, rise 6 cm, then plan another grasp (at most RETRIES times)."""
        self.log.append(f"{self.steps}:{why}")
        self.failed.append(self.grasp)
        self.tries += 1
        if self.tries > RETRIES:
            self._next("give_up")
            return self._drive(eef_pos, eef_pos, eef_mat, OPEN)
        self.back_off_target = eef_pos + [0, 0, 0.06]
        self._next("back_off")
        return self._drive(self.back_off_target, eef_pos, eef_mat, OPEN, speed=0.5)

    def act(self, eef_pos: np.ndarray, eef_mat: np.ndarray) -> np.ndarray:
        self.steps += 1
        self.phase_steps += 1
        obj = self.pos(self.obj_id)
        grasp = obj + self.grasp.offset
        if self.phase == "hover":
            target = grasp + [0, 0, self.hover]
            aligned = np.linalg.norm(rotation_error(self.rot_target, eef_mat)) < 0.05
            if (np.linalg.norm(target - eef_pos) < 0.01 and aligned) or self.phase_steps > 120:
                self._next("descend")
            return self._drive(target, eef_pos, eef_mat, self._approach_grip())
        if self.phase == "descend":  # fast to 3 cm above the grasp point, then slowly (no overshoot)
            near = eef_pos[2] - grasp[2] < 0.035
            if self.phase_steps > 60 and abs(grasp[2] - eef_pos[2]) > 0.015:
                return self._regrasp(f"descent blocked {grasp[2] - eef_pos[2]:.3f} above the grasp", eef_pos,
                                     eef_mat)
            if (near and np.linalg.norm(grasp - eef_pos) < 0.005) or self.phase_steps > 60:
                self._next("close")
            return self._drive(grasp if near else grasp + [0, 0, 0.03], eef_pos, eef_mat, self._approach_grip(),
                               speed=0.25 if near else 0.6)
        if self.phase == "close":
            if self.phase_steps == 1:
                self.grasp_obj_z = obj[2]
            if self.phase_steps > 10:
                self.bottom_below_grip = eef_pos[2] - (obj[2] + self.bottom_offset)
                self.hold = eef_pos - obj
                slide = self._slide_free(eef_pos, eef_mat)
                self.slide_target = eef_pos + slide + [0, 0, 0.004]
                self.carry_z = self._carry_height(self.slide_target, self._place_xy(self.slide_target, obj))
                self.lift_target = np.array([self.slide_target[0], self.slide_target[1], self.carry_z])
                self._next("slide" if np.linalg.norm(slide) > 0 else "lift")
            return self._drive(grasp, eef_pos, eef_mat, CLOSE, speed=0.3)
        if self.phase == "slide":
            if np.linalg.norm(self.slide_target - eef_pos) < 0.003 or self.phase_steps > 30:
                self._next("lift")
            return self._drive(self.slide_target, eef_pos, eef_mat, CLOSE, speed=0.2, level=True)
        if self.phase == "lift":
            risen = eef_pos[2] - (self.grasp_obj_z + self.hold[2])
            if risen > 0.04 and obj[2] - self.grasp_obj_z < 0.5 * risen:
                return self._regrasp("lift left the object behind", eef_pos, eef_mat)
            if abs(self.carry_z - eef_pos[2]) < 0.02 or self.phase_steps > 80:
                self._next("carry")
            gentle = risen < 0.03  # a slow start: a jerk tilts a rim-held bowl out of the fingers
            return self._drive(self.lift_target, eef_pos, eef_mat, CLOSE, speed=0.25 if gentle else 1.0, level=True)
        if self.phase in ("carry", "lower") and np.linalg.norm(eef_pos - obj - self.hold) > 0.04:
            return self._regrasp(f"{self.phase}: the object slipped", eef_pos, eef_mat)
        if self.phase == "carry":
            place_xy = self._place_xy(eef_pos, obj)
            if np.linalg.norm(place_xy - eef_pos[:2]) < 0.008 or self.phase_steps > 150:
                self._next("lower")
            return self._drive(np.array([*place_xy, self.carry_z]), eef_pos, eef_mat, CLOSE, level=True)
        if self.phase == "lower":
            support = self._support_z()
            bottom = eef_pos[2] - self.bottom_below_grip
            target = np.array([*self._place_xy(eef_pos, obj), support + self.bottom_below_grip - 0.01])
            if self._touching(self.goal.obj, self.goal.target) or bottom < support + 0.01 or self.phase_steps > 100:
                self._next("release")
            speed = 1.0 if bottom > support + 0.06 else 0.3  # fast, then slowly for the last 6 cm
            return self._drive(target, eef_pos, eef_mat, CLOSE, speed=speed, level=True)
        if self.phase == "back_off":
            if self.phase_steps > 12:
                self._plan_grasp()
                self._next("hover")
            return self._drive(self.back_off_target, eef_pos, eef_mat, OPEN, speed=0.5)
        if self.phase == "release":
            if self.phase_steps > 10:
                self._next("retreat")
            return self._drive(eef_pos, eef_pos, eef_mat, OPEN)
        if self.phase == "give_up":
            return self._drive(eef_pos, eef_pos, eef_mat, OPEN)
        return self._drive(eef_pos + [0, 0, 0.05], eef_pos, eef_mat, OPEN, speed=0.5)  # retreat


# ---- the envs ------------------------------------------------------------------------------------------------
class HeadlessLiberoEnv(lerobot_libero.LiberoEnv):
    """LeRobot's `LiberoEnv` with its robosuite env built without renderer or camera observables; everything else
    (seeding, layouts, the settle steps, relative control, `is_success`) is LeRobot's code. The cameras read as
    1x1 black images."""

    def _ensure_env(self) -> None:
        if self._env is None:
            self._env = ControlEnv(bddl_file_name=self._task_bddl_file, use_camera_obs=False,
                                   has_offscreen_renderer=False, control_freq=self.control_freq,
                                   hard_reset=self.hard_reset)
            self._env.reset()

    def _format_raw_obs(self, raw_obs: dict) -> dict:
        blank = np.zeros((1, 1, 3), np.uint8)
        return super()._format_raw_obs({**raw_obs, **{camera: blank for camera in self.camera_name}})


def _fresh_scene(env: lerobot_libero.LiberoEnv) -> None:
    """Rebuild the robosuite env at the next reset where its layout would depend on the resets it did before
    (property samplers accumulate, one per hard reset: see the module's notes)."""
    if env._env is not None and env._env.env.object_property_initializers:
        env.close()


@dataclass
class PlannedEpisode:
    """A headless episode: its actions (up to the step the env ended it), whether the env reported success, its
    CPU seconds and the script's phase log."""

    reset_seed: int
    actions: list[np.ndarray] = field(default_factory=list)
    success: bool = False
    cpu_s: float = 0.0
    log: list[str] = field(default_factory=list)


class LiberoExpert:
    """The `EpisodeExpert` of `--env=libero`: one task of a suite, planned on a `HeadlessLiberoEnv` and replayed
    in the vector env `lerobot-eval --env.type=libero --env.task=SUITE --env.task_ids=[TASK_ID]
    --env.observation_height/width=IMAGE_SIZE --env.init_states=false` builds (made at the first success)."""

    def __init__(self, suite: str, task_id: int, image_size: int = 128, episode_length: int | None = None,
                 noise: float = ARM_NOISE, jitter: float = GRASP_JITTER):
        check_task_ids(suite, [task_id])
        if noise < 0 or not 0 <= jitter <= 1:
            raise ValueError(f"need noise >= 0 and 0 <= jitter <= 1, got noise={noise}, jitter={jitter}")
        self.suite, self.task_id, self.noise, self.jitter = suite, task_id, noise, jitter
        self.env_config = LiberoEnvConfig(task=suite, task_ids=[task_id], observation_height=image_size,
                                          observation_width=image_size, init_states=False,
                                          episode_length=episode_length)
        self.planning_env = HeadlessLiberoEnv(benchmark.get_benchmark_dict()[suite](), task_id, suite,
                                              episode_length=episode_length, obs_type="pixels_agent_pos",
                                              observation_height=1, observation_width=1, init_states=False)
        self.task = self.planning_env.task_description
        self.camera_env: gym.vector.SyncVectorEnv | None = None
        self.processor = self.env_config.get_env_processors()[0]

    def plan(self, reset_seed: int) -> PlannedEpisode:
        """Play an episode headless from `reset(seed=reset_seed)`; the script's randomness comes from
        `default_rng([task_id, reset_seed])`, so an attempt is reproducible on its own."""
        start = time.process_time()
        env = self.planning_env
        _fresh_scene(env)
        obs, _ = env.reset(seed=reset_seed)
        script = PickPlaceScript(env._env.env, np.random.default_rng([self.task_id, reset_seed]), self.noise,
                                 self.jitter)
        episode = PlannedEpisode(reset_seed)
        for _ in range(env._max_episode_steps):  # the limit lerobot-eval reads from the env
            eef = obs["robot_state"]["eef"]
            action = script.act(np.asarray(eef["pos"]), np.asarray(eef["mat"])).astype(np.float32)
            episode.actions.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                episode.success = bool(info["is_success"])
                break
        episode.cpu_s, episode.log = time.process_time() - start, script.log
        return episode

    def render(self, episode: PlannedEpisode) -> tuple[list[Frame], bool]:
        """Replay a planned episode in lerobot-eval's env, cameras on: its frames (what lerobot-eval's policy sees
        before each action, the action, the env's answer) and whether the env reported success at its last step."""
        if self.camera_env is None:
            self.camera_env = make_env(self.env_config, n_envs=1, use_async_envs=False)[self.suite][self.task_id]
        _fresh_scene(self.camera_env.envs[0])
        obs, _ = self.camera_env.reset(seed=[episode.reset_seed])
        frames, success = [], False
        for action in episode.actions:
            observation = self._policy_observation(obs)
            obs, reward, terminated, truncated, info = self.camera_env.step(action[None])
            success = bool(info["is_success"][0])
            frames.append({**observation, "action": action, "task": self.task,
                           **reward_columns(float(reward[0]), success)})
            if terminated[0] or truncated[0]:
                break
        return frames, success and len(frames) == len(episode.actions)

    def _policy_observation(self, obs: dict) -> dict[str, np.ndarray]:
        """The dataset features of what lerobot-eval hands the policy: cameras as uint8 HxWx3 (rotated by
        LeRobot's processor), the 8-d state."""
        processed = self.processor(preprocess_observation(obs))
        frame = {"observation.state": processed["observation.state"][0].numpy().astype(np.float32)}
        for feature in CAMERAS.values():
            image = processed[feature][0].permute(1, 2, 0).numpy()
            frame[feature] = (image * 255).round().astype(np.uint8)
        return frame

    def attempt(self, reset_seed: int) -> Attempt:
        """`plan`, and `render` a success; `Attempt.score` is the episode's length in steps."""
        episode = self.plan(reset_seed)
        frames, success, render_s = None, False, 0.0
        if episode.success:
            start = time.process_time()
            frames, success = self.render(episode)
            render_s = time.process_time() - start
            if not success:
                logging.warning("%s task %d, reset seed %d: the replay with cameras did not end in success",
                                self.suite, self.task_id, reset_seed)
        logging.info("%s task %d, reset seed %d: %s in %d steps (planning %.1f CPU s, rendering %.1f CPU s)",
                     self.suite, self.task_id, reset_seed, "success" if success else "failure", len(episode.actions),
                     episode.cpu_s, render_s)
        if not episode.success:
            logging.debug("phases: %s", " | ".join(episode.log))
        return Attempt(success=success, score=float(len(episode.actions)), frames=frames if success else None)

    def close(self) -> None:
        self.planning_env.close()
        if self.camera_env is not None:
            self.camera_env.close()
