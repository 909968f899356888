"""Every preset under configs/ decodes into its config class (as `--policy="include ..."` does)."""

from __future__ import annotations

from pathlib import Path

import draccus
import pytest
import yaml
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig

import lerobot_quest  # noqa: F401  (registers the types)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("path", sorted((CONFIGS / "policy").glob("*.yaml")), ids=lambda p: p.stem)
def test_policy_preset_decodes(path: Path):
    config = draccus.decode(PreTrainedConfig, yaml.safe_load(path.read_text()))
    assert config.type in ("quest", "quest_vqbet")
    config.tokenizer.validate()


@pytest.mark.parametrize("path", sorted((CONFIGS / "env").glob("*.yaml")), ids=lambda p: p.stem)
def test_env_preset_decodes(path: Path):
    config = draccus.decode(EnvConfig, yaml.safe_load(path.read_text()))
    assert config.type in ("metaworld_state", "kitchen", "ant_multimodal", "maze")
    if config.type == "metaworld_state":
        assert config.tasks
