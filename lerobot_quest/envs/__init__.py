"""Env configs LeRobot lacks, registered for `--env.type=...` on import."""

from lerobot_quest.envs.metaworld import MetaWorldStateEnvConfig

__all__ = ["MetaWorldStateEnvConfig"]
