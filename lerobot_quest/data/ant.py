"""Multimodal-Ant demonstrations from a sampling-based model-predictive controller on the env's own MuJoCo model.

Each attempt draws an order of the four corners from its reset seed and walks the ant to them one after the other:
the current goal is the first corner of the order the env has not flagged reached. At every env step the planner
samples `samples` torque sequences of `horizon` env steps around its warm-started plan (Gaussian noise of
`NOISE_STD` x 30 N m on `KNOTS` knots, linearly interpolated, clipped to +-30; the unperturbed plan is one of
them), rolls all of them out with `mujoco.rollout` from the env's exact current state, scores them (distance to
the goal over the horizon, an upright torso, torso height, torque), takes the MPPI average of the candidates (or
the best one), executes its first action through the env's real `step`, shifts the plan by a step and plans again.

Env facts it relies on (`lerobot_quest/envs/ant.py` on gymnasium's ant.xml, measured with a research prototype
of this expert): the env integrates with RK4 (from ant.xml), 0.02 s x 5 substeps an env step,
each substep holding the action; `mj_getState(mjSTATE_FULLPHYSICS)` is [time, qpos (15), qvel (14)], and rolling
out from it with the env's `qacc_warmstart` reproduces `env.step` bit for bit, so the planner's model is an
unchanged copy of the env's. The corners sit 4 m inside the wall ring and no straight leg between them comes
near a wall, so the cost ignores the walls. The expert reads the simulator state (privileged), never the image:
recordings of either observation type from the same seeds are the same episodes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from lerobot_quest.data.expert import Attempt, reward_frame
from lerobot_quest.data.writer import Frame
from lerobot_quest.envs.ant import ANT_EPISODE_LENGTH, ANT_GOALS, ANT_TORQUE_LIMIT, MultimodalAntEnv

# The planner's budget: 16 sequences x 10 steps (predictive sampling) visited all four corners in 30/30 episodes,
# in ~540 of the 1200 steps at ~38 CPU-s an episode. Fewer samples walk slower (K=8: 0.8 m/s, K=4: 2/10 episodes
# ran out of steps); a shorter horizon flips the ant (H=5: 7/10), and a flipped ant never gets up again.
ANT_SAMPLES = 16
ANT_HORIZON = 10  # env steps (1 s)
KNOTS = 6  # knot vectors per torque sequence (6 beat 3-4)
NOISE_STD = 1.0  # of the torque limit (smaller walks slower: 0.5 -> ~0.7 m/s, 0.3 -> 0.5 m/s)
# "mppi" executes the exponentially weighted average of the candidates, "best" the cheapest one (predictive
# sampling). MPPI is the default: the best sample's torques are near bang-bang (36 % of the entries at +-30,
# 18 N m between consecutive actions) and follow the planner's random draws, a noisy target for behaviour
# cloning; the average has no entry at the bounds and a quarter smaller steps (13.7 N m), for ~15 % slower
# episodes at about the same CPU cost: 22/22 episodes reached all four corners (prototype 10, this module 12 from
# reset seeds 10^6..), 642 steps on average (max 767 of 1200), 40 CPU-s an episode (63 ms a step).
ANT_PLANNERS = ("mppi", "best")
MPPI_TEMPERATURE = 0.1  # of the candidates' cost spread
# Cost of a candidate, from the torso after each of its env steps: mean and final distance to the goal (m);
# UPRIGHT_WEIGHT x mean squared shortfall of the torso's z axis (its z component) below UPRIGHT_MIN; HEIGHT_WEIGHT
# x mean squared shortfall of the torso height below HEIGHT_MIN (m; the ant stands at ~0.57); TORQUE_WEIGHT x mean
# squared torque / limit. A laxer upright term (0.5 / 20) flipped the ant in 6 of 20 short runs, this one in none
# of 60 episodes.
UPRIGHT_MIN, UPRIGHT_WEIGHT = 0.8, 50.0
HEIGHT_MIN, HEIGHT_WEIGHT = 0.3, 50.0
TORQUE_WEIGHT = 0.05

_FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
# Indices into a full-physics state [time, qpos, qvel]: the torso's x, y, z and the quaternion's qx, qy.
_X, _Y, _Z, _QX, _QY = 1, 2, 3, 5, 6


class SamplingPlanner:
    """Sampling-based MPC over open-loop torque sequences on a private copy of the env's model (RK4 as the env
    integrates); `act` plans from an env's current state and advances the plan by the step it returns."""

    def __init__(self, model: mujoco.MjModel, frame_skip: int, samples: int = ANT_SAMPLES,
                 horizon: int = ANT_HORIZON, method: str = "mppi", knots: int = KNOTS, noise_std: float = NOISE_STD):
        if method not in ANT_PLANNERS:
            raise ValueError(f"planner must be one of {ANT_PLANNERS}, got {method!r}")
        if samples < 1 or horizon < 2 or not 2 <= knots <= horizon:
            raise ValueError(f"need samples >= 1 and 2 <= knots <= horizon, got samples={samples}, "
                             f"horizon={horizon}, knots={knots}")
        self.model = copy.deepcopy(model)
        self.data = mujoco.MjData(self.model)  # the rollouts' scratch data
        self.runner = rollout.Rollout(nthread=0)  # rolls out in the calling thread
        self.frame_skip, self.samples, self.horizon, self.knots = frame_skip, samples, horizon, knots
        self.method, self.noise_std, self.limit = method, noise_std, ANT_TORQUE_LIMIT
        # Linear interpolation from the knots (at evenly spaced steps) to the per-step torques: (horizon, knots).
        self.knot_steps = np.linspace(0, horizon - 1, knots)
        self.interpolation = np.stack([np.interp(np.arange(horizon), self.knot_steps, np.eye(knots)[j])
                                       for j in range(knots)], axis=1)
        self.state = np.empty(mujoco.mj_stateSize(self.model, _FULL_PHYSICS))
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode: a plan of zero torques, and the noise drawn from `rng`."""
        self.rng = rng
        self.plan = np.zeros((self.knots, self.model.nu))  # knot values

    def torques(self, knots: np.ndarray) -> np.ndarray:
        """(..., knots, nu) knot values -> (..., horizon, nu) per-step torques within the limit."""
        return np.clip(np.einsum("hk,...ku->...hu", self.interpolation, knots), -self.limit, self.limit)

    def rollout(self, data: mujoco.MjData, torques: np.ndarray) -> np.ndarray:
        """The full-physics states after each env step of every sequence in `torques` (n, steps, nu), each torque
        held for the env's substeps, from `data`'s state: (n, steps, state size). With `data`'s warm start each
        sequence's states are those `env.step` would reach with its torques, bit for bit."""
        mujoco.mj_getState(self.model, data, self.state, _FULL_PHYSICS)
        states, _ = self.runner.rollout(self.model, self.data, self.state[None],
                                        np.repeat(torques, self.frame_skip, axis=1),
                                        initial_warmstart=data.qacc_warmstart[None].copy())
        return states[:, self.frame_skip - 1::self.frame_skip]

    def cost(self, states: np.ndarray, torques: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(n,) costs of n candidates from their states (n, horizon, state size) and torques (n, horizon, nu)."""
        distance = np.linalg.norm(states[..., [_X, _Y]] - goal, axis=-1)
        upright = 1.0 - 2.0 * (states[..., _QX] ** 2 + states[..., _QY] ** 2)  # z of the torso's z axis
        return (distance.mean(axis=1) + distance[:, -1]
                + UPRIGHT_WEIGHT * (np.maximum(0.0, UPRIGHT_MIN - upright) ** 2).mean(axis=1)
                + HEIGHT_WEIGHT * (np.maximum(0.0, HEIGHT_MIN - states[..., _Z]) ** 2).mean(axis=1)
                + TORQUE_WEIGHT * ((torques / self.limit) ** 2).mean(axis=(1, 2)))

    def act(self, data: mujoco.MjData, goal: np.ndarray) -> np.ndarray:
        """Plan from `data`'s state toward the xy `goal`; the plan's first torques, rounded to float32 (what a
        dataset stores: the dynamics are chaotic, so replaying rounded float64 actions would diverge)."""
        noise = self.rng.standard_normal((self.samples, self.knots, self.model.nu)) * (self.noise_std * self.limit)
        candidates = np.clip(self.plan + noise, -self.limit, self.limit)
        candidates[0] = self.plan  # the unperturbed plan is always a candidate
        torques = self.torques(candidates)
        cost = self.cost(self.rollout(data, torques), torques, goal)
        best = int(np.argmin(cost))
        if self.method == "best":
            self.plan = candidates[best]
        else:
            weights = np.exp(-(cost - cost[best]) / (MPPI_TEMPERATURE * max(float(np.ptp(cost)), 1e-9)))
            self.plan = np.einsum("k,kju->ju", weights / weights.sum(), candidates)
        planned = self.torques(self.plan)
        # Advance by one step: the knot curve re-sampled one step later, its last torques held.
        shifted = np.minimum(self.knot_steps + 1, self.horizon - 1)
        self.plan = np.stack([np.interp(shifted, np.arange(self.horizon), planned[:, u])
                              for u in range(self.model.nu)], axis=1)
        return planned[0].astype(np.float32)


@dataclass
class AntEpisode:
    """One played episode: the corner order it was planned to visit, its frames and the env's last `info`."""

    reset_seed: int
    planned_order: list[int]
    frames: list[Frame]
    info: dict

    @property
    def success(self) -> bool:
        """All four corners reached, in the planned order."""
        return bool(self.info["is_success"]) and list(self.info["goal_order"]) == self.planned_order

    def attempt(self) -> Attempt:
        return Attempt(success=self.success, score=float(self.info["goals_reached"]),
                       frames=self.frames if self.success else None, order=list(self.info["goal_order"]))


class AntExpert:
    """The `EpisodeExpert` of `--env.type=ant_multimodal`: one `MultimodalAntEnv` and a planner on its model
    (`planner`: one of ANT_PLANNERS; `samples` sequences of `horizon` env steps)."""

    def __init__(self, obs_type: str = "state", episode_length: int = ANT_EPISODE_LENGTH, image_size: int = 64,
                 samples: int = ANT_SAMPLES, horizon: int = ANT_HORIZON, planner: str = "mppi"):
        self.env = MultimodalAntEnv(obs_type=obs_type, episode_length=episode_length, image_size=image_size)
        self.planner = SamplingPlanner(self.env.model, self.env.frame_skip, samples, horizon, planner)
        self.goals = np.array(ANT_GOALS)

    def play(self, reset_seed: int) -> AntEpisode:
        """One episode from `env.reset(seed=reset_seed)`, its corner order drawn uniformly from
        `default_rng([reset_seed, 0])` and the planner's noise from `default_rng([reset_seed, 1])`, so it is
        reproducible on its own. It ends where the env ends it: at the fourth corner or the step limit."""
        obs, info = self.env.reset(seed=reset_seed)
        order = [int(g) for g in np.random.default_rng([reset_seed, 0]).permutation(len(self.goals))]
        self.planner.reset(np.random.default_rng([reset_seed, 1]))
        frames: list[Frame] = []
        while True:
            goal = self.goals[next(g for g in order if not obs["environment_state"][g])]
            action = self.planner.act(self.env.data, goal)
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            success = bool(terminated and info["is_success"])
            frames.append(reward_frame(obs, action, reward, success, self.env.task_description))
            obs = next_obs
            if terminated or truncated:
                return AntEpisode(reset_seed, order, frames, info)

    def attempt(self, reset_seed: int) -> Attempt:
        """`play` as the recording loop keeps it: the frames only of a success."""
        return self.play(reset_seed).attempt()

    def close(self) -> None:
        self.planner.runner.close()
        self.env.close()
