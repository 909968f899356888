"""QueST and VQ-BeT skill-token policies for LeRobot. Importing this package registers them."""

from lerobot_quest import envs, optim, robots  # noqa: F401  (registers env, scheduler and robot types)
from lerobot_quest.policies.quest import QuestConfig
from lerobot_quest.policies.quest_vqbet import QuestVQBeTConfig

__all__ = ["QuestConfig", "QuestVQBeTConfig"]
