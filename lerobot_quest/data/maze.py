"""Four-goal maze demonstrations: a PD controller that drives the ball to the corners in a random order.

Each episode draws one of the 24 visiting orders uniformly, so the data are multimodal in the way VQ-BeT's
multimodal Ant data are; `goal_order_entropy` of uniform orders over many episodes approaches log2(24) bits.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.writer import Frame, env_frame
from lerobot_quest.envs.maze import MAZE_ACTION_DIM, MAZE_GOALS, FourGoalMazeEnv

# PD gains on position error (per unit) and velocity; tuned for 0.1 s control steps to stop inside the reach radius.
KP, KD = 2.0, 0.6


def expert_action(state: np.ndarray, target: np.ndarray) -> np.ndarray:
    """PD force towards `target` from `state` = [x, y, vx, vy], clipped to the action range."""
    return np.clip(KP * (target - state[:2]) - KD * state[2:], -1.0, 1.0)


def maze_episodes(n_episodes: int, seed: int, noise: float, episode_length: int, obs_type: str = "state",
                  image_size: int = 64) -> Iterator[list[Frame]]:
    """Expert episodes that visit the four corners in a random order each; failed attempts are dropped.

    Episodes use reset seeds seed, seed+1, ... (at most 3x `n_episodes` attempts); `noise` is the std of the
    Gaussian noise added to each action before clipping.
    """
    rng = np.random.default_rng(seed)
    env = FourGoalMazeEnv(obs_type=obs_type, episode_length=episode_length, image_size=image_size)
    progress = tqdm(total=n_episodes, desc="maze demos", unit="ep")
    kept, tried = 0, 0
    while kept < n_episodes and tried < 3 * n_episodes:
        obs, info = env.reset(seed=seed + tried)
        tried += 1
        plan = [int(g) for g in rng.permutation(len(MAZE_GOALS))]
        frames: list[Frame] = []
        success = False
        for _ in range(episode_length):
            target = np.array(MAZE_GOALS[next(g for g in plan if g not in info["goal_order"])])
            action = expert_action(env.state, target) + noise * rng.standard_normal(MAZE_ACTION_DIM)
            action = np.clip(action, -1.0, 1.0).astype(np.float32)
            frames.append(env_frame(obs, action, env.task_description))
            obs, _, success, truncated, info = env.step(action)
            if success or truncated:
                break
        if success and info["goal_order"] == plan:
            kept += 1
            progress.update(1)
            yield frames
    progress.close()
    env.close()
    if kept < n_episodes:
        logging.warning("maze: only %d of %d expert episodes succeeded in %d attempts", kept, n_episodes, tried)
    else:
        logging.info("maze: %d expert episodes succeeded in %d attempts", kept, tried)
