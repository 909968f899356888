"""LeRobot's own `pusht` env (gym-pusht), as our PushT recordings and converters see it.

Nothing here replaces `--env.type=pusht`: the generator builds its env from LeRobot's `PushtEnv` config, so the
recorded observations are the ones `lerobot-eval --env.type=pusht` gives a policy, and the dataset features
below are the layout of the Hub's `lerobot/pusht` (`pixels_agent_pos`) and of gym-pusht's keypoint variant.
"""

from __future__ import annotations

import gymnasium as gym

from lerobot_quest.envs.common import REWARD_FEATURES, check_obs_type, image_feature
from lerobot_quest.extras import require

PUSHT_FPS = 10
# LeRobot's pusht observation pairs: a 96x96 camera + the agent's position, or the T's 16-d keypoints + it.
PUSHT_OBS_TYPES = ("pixels_agent_pos", "environment_state_agent_pos")
# What the env reports as the task (it has none of its own); the Hub's lerobot/pusht stores the same string.
PUSHT_TASK = "Push the T-shaped block onto the T-shaped target."
# The Hub dataset names both 2-d vectors this way.
MOTOR_NAMES = {"motors": ["motor_0", "motor_1"]}


def pusht_features(obs_type: str, image_shape: tuple[int, ...] = (96, 96, 3), rewards: bool = False) -> dict:
    """LeRobotDataset features of PushT data. `image_shape`: the stored frame (96x96x3 as the env renders it);
    `rewards`: also the env's per-step `next.reward` / `next.done` / `next.success`, as lerobot/pusht has them."""
    features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": MOTOR_NAMES},
                "action": {"dtype": "float32", "shape": (2,), "names": MOTOR_NAMES}}
    if check_obs_type(obs_type, PUSHT_OBS_TYPES, "--obs_type") == "pixels_agent_pos":
        features["observation.image"] = image_feature(*image_shape[:2])
    else:
        features["observation.environment_state"] = {
            "dtype": "float32", "shape": (16,), "names": [f"keypoint_{i}_{axis}" for i in range(8) for axis in "xy"]}
    if rewards:
        features.update(REWARD_FEATURES)
    return features


def make_pusht_env(obs_type: str, episode_length: int = 300) -> gym.Env:
    """One gym-pusht env built exactly as LeRobot's `--env.type=pusht` builds each of its vector envs."""
    from lerobot.envs.configs import PushtEnv

    require("gym_pusht", "pusht", "PushT (gym-pusht)")  # registers gym_pusht/PushT-v0

    config = PushtEnv(obs_type=check_obs_type(obs_type, PUSHT_OBS_TYPES, "--obs_type"), episode_length=episode_length)
    return gym.make(config.gym_id, disable_env_checker=config.disable_env_checker, **config.gym_kwargs)
