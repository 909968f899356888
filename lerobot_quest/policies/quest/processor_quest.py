"""Pre/post-processing for QueST: LeRobot's standard rename -> batch -> device -> normalise steps."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from lerobot_quest.policies.quest.configuration_quest import QuestConfig


def make_quest_pre_post_processors(
    config: QuestConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats)
