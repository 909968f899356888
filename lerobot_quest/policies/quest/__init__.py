from lerobot_quest.policies.quest.configuration_quest import QuestConfig

__all__ = ["QuestConfig"]
