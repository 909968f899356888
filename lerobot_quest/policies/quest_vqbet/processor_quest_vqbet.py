"""Pre/post-processing for quest_vqbet: LeRobot's standard rename -> batch -> device -> normalise steps.

Actions pass through unnormalised (ACTION: IDENTITY): the tokenizer normalises them itself with the statistics
it was trained with, so a reused tokenizer always sees what it learned.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig


def make_quest_vqbet_pre_post_processors(
    config: QuestVQBeTConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats)
