"""Action tokenizers: stage-1 models that turn action chunks into discrete codes and back."""

from lerobot_quest.tokenizers.base import ActionTokenizer, ActionTokenizerConfig, make_tokenizer
from lerobot_quest.tokenizers.fsq import FSQSkillTokenizer, FSQTokenizerConfig
from lerobot_quest.tokenizers.residual_vq import ResidualVQTokenizer, ResidualVQTokenizerConfig

__all__ = ["ActionTokenizer", "ActionTokenizerConfig", "FSQSkillTokenizer", "FSQTokenizerConfig",
           "ResidualVQTokenizer", "ResidualVQTokenizerConfig", "make_tokenizer"]
