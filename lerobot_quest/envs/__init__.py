"""Env configs LeRobot lacks, registered for `--env.type=...` on import."""

from lerobot_quest.envs.ant import AntMultimodalEnvConfig
from lerobot_quest.envs.kitchen import KitchenEnvConfig
from lerobot_quest.envs.maze import MazeEnvConfig
from lerobot_quest.envs.metaworld import MetaWorldStateEnvConfig

__all__ = ["AntMultimodalEnvConfig", "KitchenEnvConfig", "MazeEnvConfig", "MetaWorldStateEnvConfig"]
