"""Action tokenizers: stage-1 models that turn action chunks into discrete codes and back."""

from lerobot_quest.tokenizers.base import ActionTokenizer, ActionTokenizerConfig, make_tokenizer
from lerobot_quest.tokenizers.fsq import FSQSkillTokenizer, FSQTokenizerConfig

__all__ = ["ActionTokenizer", "ActionTokenizerConfig", "FSQSkillTokenizer", "FSQTokenizerConfig", "make_tokenizer"]
