"""Goals of the multi-goal envs (ant_multimodal, maze, kitchen): bookkeeping, VQ-BeT's multimodality metrics, and
the observation space, dataset features and config the goal-visiting envs share.

Each episode records which goals (or tasks) were reached and in which order. `info` carries
`goals_reached` (count), `goal_order` (indices in the env's goal list, first reached first) and `is_success`
(all goals reached). The VQ-BeT paper (§4.3, Table 9) summarises many episodes by p_k, the fraction of
episodes that reached at least k goals, and the pk-entropy, the entropy of the distribution of the first k goals'
order over those episodes.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.configs.types import PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_quest.envs.common import FEATURES_MAP, check_obs_type, env_policy_features, image_feature, make_vector_env



class GoalProgress:
    """Which of `n_goals` goals an episode has reached, and in which order."""

    def __init__(self, n_goals: int):
        if n_goals < 1:
            raise ValueError(f"n_goals must be >= 1, got {n_goals}")
        self.n_goals = n_goals
        self.reset()

    def reset(self) -> None:
        self.order: list[int] = []

    def mark(self, goals: Iterable[int]) -> int:
        """Record `goals` as reached (already-reached ones are ignored); returns how many are new."""
        new = [int(g) for g in goals if int(g) not in self.order]
        for goal in new:
            if not 0 <= goal < self.n_goals:
                raise IndexError(f"goal index {goal} out of range for {self.n_goals} goals")
        self.order.extend(new)
        return len(new)

    @property
    def reached(self) -> np.ndarray:
        """0/1 flags per goal: the `observation.environment_state` of the multi-goal envs."""
        flags = np.zeros(self.n_goals, dtype=np.float64)
        flags[self.order] = 1.0
        return flags

    @property
    def complete(self) -> bool:
        return len(self.order) == self.n_goals

    def info(self) -> dict:
        return {"goals_reached": len(self.order), "goal_order": list(self.order), "is_success": self.complete}


def points_within(position: np.ndarray, goals: np.ndarray, radius: float) -> list[int]:
    """Indices of the goal points (rows of `goals`) within `radius` of `position` (Euclidean, xy)."""
    distances = np.linalg.norm(np.asarray(goals, dtype=np.float64) - np.asarray(position, dtype=np.float64)[:2], axis=1)
    return [int(i) for i in np.flatnonzero(distances <= radius)]


def reach_fractions(orders: Sequence[Sequence[Hashable]], n_goals: int) -> list[float]:
    """VQ-BeT's p1..p_n: the fraction of episodes that reached at least k goals, for k = 1..n_goals."""
    if not orders:
        raise ValueError("reach_fractions needs at least one episode")
    return [sum(len(order) >= k for order in orders) / len(orders) for k in range(1, n_goals + 1)]


def goal_order_entropy(orders: Sequence[Sequence[Hashable]], length: int | None = None) -> float:
    """Shannon entropy, in bits (log base 2), of the empirical distribution of goal orders over episodes.

    With `length=k` this is VQ-BeT's pk-entropy: only episodes that reached at least k goals count, each by the
    order of its first k goals (4 goals in all 24 orders, equally often: log2(24) = 4.585 bits). Without it, each
    episode counts by its whole order. 0.0 when no episode counts (nothing to be diverse about).
    """
    if length is not None and length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    keys = [tuple(order) if length is None else tuple(order[:length]) for order in orders
            if length is None or len(order) >= length]
    if not keys:
        return 0.0
    counts = np.array(list(Counter(keys).values()), dtype=np.float64)
    p = counts / counts.sum()
    return float(max(0.0, -(p * np.log2(p)).sum()))


def orders_from_flags(flags: np.ndarray, episode_index: np.ndarray, reached: Sequence[int],
                      distances: np.ndarray | None = None) -> list[list[int]]:
    """Per episode, the goals in the order their 'reached' flag (a (T, n_goals) array over the frames' observations)
    first turned on (ties by goal index); `episode_index` (T,) names each frame's episode, in sorted order.

    The goal that ends an episode never shows in a flag (the step that reaches it returns no observation that is
    recorded), so when `reached[i]` (the episode's goal count, e.g. its summed reward) says one more goal was
    reached than the flags show, the goal left is appended: the only one, or by `distances` ((T, n_goals), each
    goal's distance to being reached) the one that came nearest over the episode as a fraction of its distance at
    the first frame; without them the order stops short. (Not the nearest at the last frame: a Kitchen microwave
    door swings most of its way in the last step, and a slide cabinet never touched starts nearer its threshold.)
    """
    flags, episode_index = np.asarray(flags) > 0.5, np.asarray(episode_index)
    n_goals = flags.shape[1]
    orders = []
    for episode, count in zip(np.unique(episode_index), reached, strict=True):
        rows = np.flatnonzero(episode_index == episode)
        steps = flags[rows]
        first = {g: int(np.flatnonzero(steps[:, g])[0]) for g in range(n_goals) if steps[:, g].any()}
        order = sorted(first, key=lambda g: (first[g], g))[:count]
        missing = [g for g in range(n_goals) if g not in order]
        if count == len(order) + 1 and len(missing) == 1:
            order.append(missing[0])
        elif count == len(order) + 1 and distances is not None:
            start, end = np.asarray(distances[rows[0]]), np.asarray(distances[rows[-1]])
            progress = (start - end) / np.maximum(start, 1e-9)
            order.append(max(missing, key=lambda g: progress[g]))
        orders.append(order)
    return orders


def goal_observation_space(state_dim: int, n_goals: int, obs_type: str, image_size: int) -> spaces.Dict:
    """agent_pos, the reached-goal flags (environment_state) and, with `pixels_state`, the camera."""
    spaces_dict = {
        "agent_pos": spaces.Box(-np.inf, np.inf, (state_dim,), np.float64),
        "environment_state": spaces.Box(0.0, 1.0, (n_goals,), np.float64),
    }
    if check_obs_type(obs_type) == "pixels_state":
        spaces_dict["pixels"] = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
    return spaces.Dict(spaces_dict)


def goal_dataset_features(state_names: Sequence[str], goal_names: Sequence[str], action_names: Sequence[str],
                          obs_type: str = "state", image_size: int = 64) -> dict:
    """LeRobotDataset features of a goal-visiting env's recordings (`obs_type` "state" or "pixels_state")."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (len(state_names),), "names": list(state_names)},
        "observation.environment_state": {"dtype": "float32", "shape": (len(goal_names),), "names": list(goal_names)},
        "action": {"dtype": "float32", "shape": (len(action_names),), "names": list(action_names)},
    }
    if check_obs_type(obs_type) == "pixels_state":
        features["observation.image"] = image_feature(image_size, image_size)
    return features


@dataclass
class MultiGoalEnvConfig(EnvConfig):
    """What `--env.type=ant_multimodal` and `--env.type=maze` share; each subclass names its env and sizes."""

    env_class: ClassVar[Callable[..., gym.Env]]
    action_dim: ClassVar[int]
    state_dim: ClassVar[int]
    n_goals: ClassVar[int]

    # Steps (0.1 s each) before an episode is cut off.
    episode_length: int = 100
    # "state": agent_pos + environment_state (goals reached); "pixels_state": also a top-down camera image.
    obs_type: str = "state"
    # Size of the rendered frames (eval videos, and the camera with obs_type: pixels_state).
    image_size: int = 64
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: dict(FEATURES_MAP))

    def __post_init__(self) -> None:
        self.features = env_policy_features(self.action_dim, self.state_dim, self.n_goals, self.obs_type,
                                            self.image_size)

    @property
    def gym_kwargs(self) -> dict:
        return {"obs_type": self.obs_type, "episode_length": self.episode_length, "image_size": self.image_size}

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        return {self.type: {0: make_vector_env(lambda: self.env_class(**self.gym_kwargs), n_envs, use_async_envs)}}
