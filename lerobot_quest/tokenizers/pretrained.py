"""Loading a trained tokenizer into a policy (`--policy.tokenizer_path`)."""

from __future__ import annotations

from lerobot_quest.tokenizers.base import ActionTokenizer, ActionTokenizerConfig


def load_frozen_tokenizer(name_or_path: str, expected: ActionTokenizerConfig,
                          action_stats: dict | None = None) -> ActionTokenizer:
    """Load a tokenizer and refuse it when it cannot read this policy's action chunks.

    `expected` is the policy's tokenizer config: its chunk_size already decided which actions the dataset
    returns, and its action_dim comes from the dataset; `action_stats` are the dataset's action statistics.
    """
    tokenizer = ActionTokenizer.from_pretrained(name_or_path)
    if tokenizer.action_dim != expected.action_dim:
        raise ValueError(f"tokenizer {name_or_path} encodes {tokenizer.action_dim}-dimensional actions but the "
                         f"dataset's actions are {expected.action_dim}-dimensional")
    if tokenizer.chunk_size != expected.chunk_size:
        raise ValueError(f"tokenizer {name_or_path} encodes chunks of {tokenizer.chunk_size} actions but "
                         f"policy.tokenizer.chunk_size is {expected.chunk_size}; pass "
                         f"--policy.tokenizer.chunk_size={tokenizer.chunk_size}")
    if action_stats is not None and tokenizer.config.normalization is not None:
        tokenizer.config.normalization.check_fits(action_stats, f"tokenizer {name_or_path}")
    return tokenizer.requires_grad_(False).eval()
