from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig

__all__ = ["QuestVQBeTConfig"]
