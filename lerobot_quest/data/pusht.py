"""PushT demonstrations from a scripted expert that plans its pushes on a private copy of gym-pusht's physics.

At each decision the expert tries pushes from contact points along the T's outline (every 10 px, three
directions around the inward normal), each simulated for up to 25 control steps with the env's PD law; it keeps
the push that brings the T's keypoints closest to the goal (plus a small walking cost), walks to its start around
the T, pushes, and plans again. Pushes get gentler near the goal.

gym-pusht facts it relies on (gym_pusht/envs/pusht.py): the env's pymunk space can be neither copied nor
deep-copied (cffi objects), so the planner rebuilds one with the env's own shape helpers; contacts are
frictionless; `space.damping = 0` zeroes body velocities every substep, so the block stops when it is not pushed.
The expert reads the simulator state (privileged); the recorded observations are what LeRobot's env gives.
"""

from __future__ import annotations

import functools
import heapq
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from types import ModuleType

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.expert import TRAIN_SEED_OFFSET, Attempt, ExpertReport, reward_frame
from lerobot_quest.data.writer import Frame
from lerobot_quest.envs.pusht import PUSHT_TASK, make_pusht_env
from lerobot_quest.extras import require

GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])  # gym-pusht's fixed goal (x, y, angle)
AGENT_RADIUS = 15.0
CLEARANCE = AGENT_RADIUS + 3.0  # how far from the T's outline a push starts and a walk stays
CONTACT_SPACING = 10.0  # px between candidate contact points along the outline
PUSH_ANGLES = (-0.5, 0.0, 0.5)  # push directions around the inward normal (rad)
MAX_PUSH_STEPS = 25
WALK_COST = 0.01  # keypoint px per px walked: prefers near pushes among equally good ones
WALK_LEAD = 40.0  # px ahead of the agent along its path (the PD target)
START_LIMITS = (25.0, 487.0)  # push starts outside this box would put the agent in the walls
PERTURBATION_STD = 20.0  # px: the target offset of a perturbation step
PERTURBATION_LABELS = ("executed", "expert")  # what a perturbation step records as its action (pusht_episodes)


def _rotation(angle: float) -> np.ndarray:
    cos, sin = np.cos(angle), np.sin(angle)
    return np.array([[cos, -sin], [sin, cos]])


def _to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return points @ _rotation(pose[2]).T + pose[:2]


def _closest_point(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of segment a-b nearest to p (in scalars: the planner calls it ~10^4 times a plan)."""
    abx, aby = b[0] - a[0], b[1] - a[1]
    t = min(max(((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / (abx * abx + aby * aby), 0.0), 1.0)
    return np.array([a[0] + t * abx, a[1] + t * aby])


def _segment_point_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    c = _closest_point(p, a, b)
    return math.hypot(p[0] - c[0], p[1] - c[1])


def _segments_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d1, d2 = q - p, b - a
    denominator = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(denominator) > 1e-12:
        s = ((a - p)[0] * d2[1] - (a - p)[1] * d2[0]) / denominator
        t = ((a - p)[0] * d1[1] - (a - p)[1] * d1[0]) / denominator
        if 0 <= s <= 1 and 0 <= t <= 1:
            return 0.0
    return min(_segment_point_distance(p, a, b), _segment_point_distance(q, a, b),
               _segment_point_distance(a, p, q), _segment_point_distance(b, p, q))


def _inside(p: np.ndarray, polygon: np.ndarray) -> bool:
    inside = False
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        if (a[1] > p[1]) != (b[1] > p[1]):
            inside ^= p[0] < a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
    return inside


def _edges(polygon: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    return list(zip(polygon, np.roll(polygon, -1, axis=0)))


def pusht_physics() -> tuple[ModuleType, type]:
    """(pymunk, gym-pusht's PushTEnv), both of the pusht extra: the T's shapes and the env's walls are built by
    PushTEnv's own helpers in a pymunk space of ours."""
    pymunk = require("pymunk", "pusht", "PushT (gym-pusht)")
    return pymunk, require("gym_pusht.envs.pusht", "pusht", "PushT (gym-pusht)").PushTEnv


@dataclass(frozen=True)
class Tee:
    """The T's geometry in its body frame, read from gym-pusht's own shapes."""

    keypoints: np.ndarray  # (8, 2): what the env's environment_state and our pose error use
    outline: np.ndarray  # (8, 2): the T's boundary, counter-clockwise
    convex_corners: tuple[int, ...]  # outline corners a walk goes around
    contacts: np.ndarray  # (C, 2) candidate contact points on the outline ...
    normals: np.ndarray  # (C, 2) ... and their outward normals

    @classmethod
    def from_gym_pusht(cls) -> Tee:
        pymunk, PushTEnv = pusht_physics()
        _, shapes = PushTEnv.add_tee(pymunk.Space(), (0, 0), 0)
        bar, stem = ([tuple(v) for v in shape.get_vertices()] for shape in shapes)
        keypoints = PushTEnv.get_keypoints(shapes)
        # The union of the bar [(-60, 0)..(60, 30)] and the stem [(-15, 30)..(15, 120)], walked counter-clockwise.
        (x0, y0), (x1, y1) = np.min(bar, axis=0), np.max(bar, axis=0)
        (sx0, _), (sx1, sy1) = np.min(stem, axis=0), np.max(stem, axis=0)
        outline = np.array([(x0, y0), (x1, y0), (x1, y1), (sx1, y1), (sx1, sy1), (sx0, sy1), (sx0, y1), (x0, y1)],
                           dtype=np.float64)
        contacts, normals = [], []
        for a, b in _edges(outline):
            edge = b - a
            length = float(np.linalg.norm(edge))
            normal = np.array([edge[1], -edge[0]]) / length  # outward for a counter-clockwise outline
            count = max(1, int(length // CONTACT_SPACING))
            for t in (np.arange(count) + 0.5) / count:
                contacts.append(a + t * edge)
                normals.append(normal)
        return cls(keypoints=keypoints, outline=outline, convex_corners=(0, 1, 2, 4, 5, 7),
                   contacts=np.array(contacts), normals=np.array(normals))

    def keypoints_at(self, poses: np.ndarray) -> np.ndarray:
        """(N, 3) block poses [x, y, angle] -> (N, 16) keypoints, as gym-pusht's `environment_state` gives them."""
        return np.stack([_to_world(self.keypoints, pose) for pose in poses]).reshape(len(poses), 16)

    def pose_error(self, pose: np.ndarray, target: np.ndarray | None = None) -> float:
        """Mean keypoint distance (px) between the T at `pose` and at `target` (default: the goal)."""
        at_target = self.goal_keypoints if target is None else _to_world(self.keypoints, target)
        return float(np.linalg.norm(_to_world(self.keypoints, pose) - at_target, axis=1).mean())

    @functools.cached_property
    def goal_keypoints(self) -> np.ndarray:
        return _to_world(self.keypoints, GOAL_POSE)


class PushSimulator:
    """A private pymunk world with the env's walls, agent, T, mass, inertia, centre of gravity, damping and PD law
    (the env's own space cannot be copied)."""

    def __init__(self, env):
        pymunk, PushTEnv = pusht_physics()
        space = pymunk.Space()
        space.gravity = (0, 0)
        space.damping = env.space.damping
        space.add(*(PushTEnv.add_segment(space, a, b, 2) for a, b in
                    [((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506))]))
        self.agent = PushTEnv.add_circle(space, (256, 400), AGENT_RADIUS)
        self.block, _ = PushTEnv.add_tee(space, (256, 300), 0)
        self.block.center_of_gravity = env.block.center_of_gravity
        self.space = space
        self.kp, self.kv, self.dt = env.k_p, env.k_v, env.dt
        self.substeps = int(1 / (env.dt * env.control_hz))

    def set_state(self, agent_position: np.ndarray, block_pose: np.ndarray) -> None:
        self.agent.position = tuple(agent_position)
        self.agent.velocity = (0.0, 0.0)
        self.block.angle = float(block_pose[2])  # the angle first: setting the position then puts the origin there
        self.block.position = (float(block_pose[0]), float(block_pose[1]))
        self.block.velocity = (0.0, 0.0)
        self.block.angular_velocity = 0.0

    def step(self, target: np.ndarray) -> None:
        """One control step towards `target`, as gym-pusht's `step` does it."""
        for _ in range(self.substeps):
            px, py = self.agent.position
            vx, vy = self.agent.velocity
            vx += (self.kp * (target[0] - px) - self.kv * vx) * self.dt
            vy += (self.kp * (target[1] - py) - self.kv * vy) * self.dt
            self.agent.velocity = (vx, vy)
            self.space.step(self.dt)

    @property
    def block_pose(self) -> np.ndarray:
        return np.array([*self.block.position, self.block.angle])


@dataclass
class Push:
    start: np.ndarray  # where the agent must stand before pushing
    direction: np.ndarray  # unit vector
    lead: float  # px between the agent and its PD target while pushing
    steps: int  # control steps the push lasts
    planned_pose: np.ndarray  # the block pose it was planned for
    done_steps: int = 0


class PushTExpert:
    """Scripted expert for one gym-pusht env (the unwrapped `PushTEnv`): `act()` gives the next target position."""

    def __init__(self, env, tee: Tee):
        self.env = env
        self.tee = tee
        self.simulator = PushSimulator(env)
        self.push: Push | None = None
        self._legs_outline, self._legs_edges, self._legs_clear = b"", [], {}

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        block = self.env.block
        return (np.array(self.env.agent.position), np.array(self.env.agent.velocity),
                np.array([*block.position, block.angle]))

    def act(self) -> np.ndarray:
        position, velocity, pose = self.state()
        if self.push is not None and self.push.done_steps == 0 and \
                self.tee.pose_error(pose, self.push.planned_pose) > 3.0:
            self.push = None  # the block moved while walking to the start: plan again
        if self.push is None:
            self.push = self._plan(position, pose)
            if self.push is None:
                return position
        push = self.push
        if push.done_steps == 0 and (np.linalg.norm(push.start - position) > 1.5 or np.linalg.norm(velocity) > 30):
            return self._walk_target(position, push.start, pose)
        push.done_steps += 1
        if push.done_steps >= push.steps:
            self.push = None
        return position + push.lead * push.direction

    def replan(self) -> None:
        self.push = None

    def _plan(self, position: np.ndarray, pose: np.ndarray) -> Push | None:
        error = self.tee.pose_error(pose)
        lead = 40.0 * float(np.clip(error / 30.0, 0.1, 0.8))  # gentler pushes near the goal
        rotation = _rotation(pose[2])
        outline = _to_world(self.tee.outline, pose)
        candidates = []
        for contact, normal in zip(self.tee.contacts, self.tee.normals):
            start = rotation @ (contact + normal * CLEARANCE) + pose[:2]
            if np.any(start < START_LIMITS[0]) or np.any(start > START_LIMITS[1]):
                continue
            if self._signed_distance(start, outline) < CLEARANCE - 0.5:
                continue
            for angle in PUSH_ANGLES:
                direction = rotation @ (_rotation(angle) @ -normal)
                steps, reached = self._simulate_push(start, direction, lead, pose, error)
                if steps:
                    candidates.append((reached, steps, start, direction))
        best = None
        for reached, steps, start, direction in sorted(candidates, key=lambda c: c[0])[:12]:
            path = self._path(position, start, outline)
            if path is None:
                continue
            score = reached + WALK_COST * sum(np.linalg.norm(b - a) for a, b in zip(path, path[1:]))
            if best is None or score < best[0]:
                best = (score, Push(start, direction, lead, steps, pose.copy()))
        return None if best is None else best[1]

    def _simulate_push(self, start: np.ndarray, direction: np.ndarray, lead: float, pose: np.ndarray,
                       error: float) -> tuple[int, float]:
        """The number of steps of this push that leaves the T closest to the goal (0: it never gets closer)."""
        self.simulator.set_state(start, pose)
        best_steps, best_error = 0, error
        for step in range(1, MAX_PUSH_STEPS + 1):
            self.simulator.step(np.array(self.simulator.agent.position) + lead * direction)
            reached = self.tee.pose_error(self.simulator.block_pose)
            if reached < best_error:
                best_steps, best_error = step, reached
            elif step - best_steps >= 3:
                break
        return best_steps, best_error

    @staticmethod
    def _signed_distance(point: np.ndarray, outline: np.ndarray) -> float:
        distance = min(_segment_point_distance(point, a, b) for a, b in _edges(outline))
        return -distance if _inside(point, outline) else distance

    def _path(self, start: np.ndarray, goal: np.ndarray, outline: np.ndarray) -> list[np.ndarray] | None:
        """Shortest path from `start` to `goal` that keeps the agent clear of the T, over its inflated corners."""
        origin = self._backed_off(start, outline)
        nodes = [origin, np.asarray(goal, float)]
        for i in self.tee.convex_corners:
            before, after = outline[i - 1], outline[(i + 1) % len(outline)]
            outward = (outline[i] - before) / np.linalg.norm(outline[i] - before) + \
                (outline[i] - after) / np.linalg.norm(outline[i] - after)
            nodes.append(outline[i] + outward / np.linalg.norm(outward) * (CLEARANCE + 3) * np.sqrt(2))
        distance, previous, queue = {0: 0.0}, {}, [(0.0, 0)]
        while queue:
            so_far, i = heapq.heappop(queue)
            if i == 1:
                route = [1]
                while route[-1] != 0:
                    route.append(previous[route[-1]])
                points = [nodes[j] for j in reversed(route)]
                return points if origin is start else [np.asarray(start, float), *points]
            if so_far > distance[i]:
                continue
            for j in range(1, len(nodes)):
                step = float(np.linalg.norm(nodes[j] - nodes[i]))
                if j != i and so_far + step < distance.get(j, np.inf) and self._clear(nodes[i], nodes[j], outline):
                    distance[j], previous[j] = so_far + step, i
                    heapq.heappush(queue, (so_far + step, j))
        return None

    def _clear(self, p: np.ndarray, q: np.ndarray, outline: np.ndarray) -> bool:
        """Whether the agent walking p-q stays clear of the T at `outline`. Remembered per outline: a plan's 12
        candidate walks, and the steps of a walk while the T rests, share their legs between the T's corners."""
        key = outline.tobytes()
        if key != self._legs_outline:
            self._legs_outline, self._legs_edges, self._legs_clear = key, _edges(outline), {}
        leg = p.tobytes() + q.tobytes()
        if leg not in self._legs_clear:
            self._legs_clear[leg] = all(_segments_distance(p, q, a, b) >= CLEARANCE - 1.0 for a, b in self._legs_edges)
        return self._legs_clear[leg]

    @staticmethod
    def _backed_off(point: np.ndarray, outline: np.ndarray) -> np.ndarray:
        """`point` itself if it is clear of the T, else the nearest point outside it at the clearance."""
        q = np.asarray(point, float)
        for _ in range(10):
            distance, closest = min(((np.linalg.norm(q - c), c) for c in
                                     (_closest_point(q, a, b) for a, b in _edges(outline))), key=lambda dc: dc[0])
            inside = _inside(q, outline)
            if distance >= CLEARANCE - 1.0 and not inside:
                break
            away = (q - closest) / max(distance, 1e-6)
            q = closest + (-away if inside else away) * (CLEARANCE + 1)
        return point if np.allclose(q, point) else q

    def _walk_target(self, position: np.ndarray, goal: np.ndarray, pose: np.ndarray) -> np.ndarray:
        outline = _to_world(self.tee.outline, pose)
        backed_off = self._backed_off(position, outline)
        if backed_off is not position:
            return backed_off
        path = self._path(position, goal, outline) or [position, goal]
        remaining = WALK_LEAD
        for a, b in zip(path, path[1:]):
            length = float(np.linalg.norm(b - a))
            if remaining <= length:
                return a + (b - a) * remaining / max(length, 1e-9)
            remaining -= length
        return np.asarray(path[-1], float)


def pusht_episodes(n_episodes: int, seed: int, noise: float, episode_length: int, obs_type: str,
                   report: ExpertReport | None = None, perturbation_labels: str = "executed") -> Iterator[list[Frame]]:
    """Successful expert episodes from reset seeds TRAIN_SEED_OFFSET + seed, +1, ... (at most 3x `n_episodes`
    attempts). `noise`: the fraction of steps replaced by a perturbation (a target `PERTURBATION_STD` px around the
    agent, after which the expert plans again), for recovery diversity. A perturbation step records the push it
    executed (`perturbation_labels="executed"`: the actions replay the episode) or the expert's own action in that
    state ("expert", DART-style: the states a perturbation leads to, without its random labels). Each episode ends
    where the env's own success check (coverage > 0.95) ends it; attempts that time out are dropped and counted in
    `report`."""
    if not 0.0 <= noise < 1.0:
        raise ValueError(f"--noise for pusht is the fraction of perturbation steps, in [0, 1); got {noise}")
    if perturbation_labels not in PERTURBATION_LABELS:
        raise ValueError(f"--perturbation_labels must be one of {PERTURBATION_LABELS}, got {perturbation_labels!r}")
    report = report if report is not None else ExpertReport(score="final coverage")
    rng = np.random.default_rng(seed)
    env = make_pusht_env(obs_type, episode_length)
    tee = Tee.from_gym_pusht()
    progress = tqdm(total=n_episodes, desc="pusht demos", unit="ep")
    kept = 0
    while kept < n_episodes and report.attempts < 3 * n_episodes:
        obs, _ = env.reset(seed=TRAIN_SEED_OFFSET + seed + report.attempts)
        expert = PushTExpert(env.unwrapped, tee)
        frames: list[Frame] = []
        success, coverage = False, 0.0
        while True:
            planned = action = np.clip(expert.act(), 0.0, 512.0).astype(np.float32)
            if noise > 0 and rng.random() < noise:
                push = expert.state()[0] + rng.normal(0.0, PERTURBATION_STD, 2)
                action = np.clip(push, 0.0, 512.0).astype(np.float32)
                expert.replan()
            label = planned if perturbation_labels == "expert" else action
            next_obs, reward, success, truncated, info = env.step(action)
            frames.append(reward_frame(obs, label, float(reward), bool(success), PUSHT_TASK))
            obs, coverage = next_obs, float(info["coverage"])
            if success or truncated:
                break
        report.add(Attempt(bool(success), coverage), kept=bool(success))
        if success:
            kept += 1
            progress.update(1)
            yield frames
    progress.close()
    env.close()
    logging.info("%s", report)
    if kept < n_episodes:
        logging.warning("pusht: only %d of %d expert episodes succeeded in %d attempts", kept, n_episodes,
                        report.attempts)
