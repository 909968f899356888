"""MetaWorld demonstrations from the scripted experts that ship with metaworld (the QueST paper's protocol)."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.writer import Frame, env_frame
from lerobot_quest.envs.metaworld import ACTION_DIM, MetaWorldStateEnv, expert_policy


def metaworld_episodes(tasks: list[str], episodes_per_task: int, seed: int, noise: float, episode_length: int,
                       obs_type: str = "state", image_size: int = 128) -> Iterator[list[Frame]]:
    """Expert rollouts with Gaussian action noise (sigma `noise`, clipped), kept only when they succeed.

    Each task is tried with seeds seed, seed+1, ... until `episodes_per_task` successes (at most 3x tries).
    """
    rng = np.random.default_rng(seed)
    progress = tqdm(total=len(tasks) * episodes_per_task, desc="metaworld demos", unit="ep")
    for task in tasks:
        env = MetaWorldStateEnv(task, obs_type=obs_type, episode_length=episode_length, image_size=image_size)
        expert = expert_policy(task)
        kept, tried = 0, 0
        while kept < episodes_per_task and tried < 3 * episodes_per_task:
            obs, _ = env.reset(seed=seed + tried)
            tried += 1
            frames: list[Frame] = []
            success = False
            for _ in range(episode_length):
                action = expert.get_action(env.state) + noise * rng.standard_normal(ACTION_DIM)
                action = np.clip(action, -1.0, 1.0).astype(np.float32)
                frames.append(env_frame(obs, action, env.task_description))
                obs, _, success, truncated, _ = env.step(action)
                if success or truncated:
                    break
            if success:
                kept += 1
                progress.update(1)
                yield frames
        if kept < episodes_per_task:
            logging.warning("%s: only %d of %d expert episodes succeeded", task, kept, episodes_per_task)
        env.close()
    progress.close()
