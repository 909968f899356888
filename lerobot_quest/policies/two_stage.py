"""What both policies share: a tokenizer trained (stage 1) or loaded frozen, then a prior (stage 2), in one
`lerobot-train` run whose stage is a checkpointed step counter."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from lerobot_quest.modules.features import ACTION_KEY
from lerobot_quest.modules.rng import new_seed, seeded_step
from lerobot_quest.tokenizers import ActionTokenizer, make_tokenizer
from lerobot_quest.tokenizers.normalization import ActionNormalization
from lerobot_quest.tokenizers.pretrained import load_frozen_tokenizer


class TwoStageMixin:
    """Mix into a PreTrainedPolicy (before it in the bases) whose config has `tokenizer`, `tokenizer_path` and
    `tokenizer_steps`; the policy implements `_loss(batch)`."""

    def _init_two_stage(self, dataset_meta) -> ActionTokenizer:
        """Build `self.tokenizer` and the stage buffers. A fresh policy with `tokenizer_path` loads that tokenizer
        frozen (refused if it does not fit the dataset); otherwise the tokenizer is new and normalises actions
        with the dataset's statistics. A checkpoint restores both from its weights."""
        config = self.config
        stats = getattr(dataset_meta, "stats", None)
        action_stats = stats.get(ACTION_KEY) if stats else None
        frozen = None
        if config.tokenizer_path is not None and config.pretrained_path is None:
            frozen = load_frozen_tokenizer(config.tokenizer_path, config.tokenizer, action_stats)
            config.tokenizer = frozen.config
        elif config.tokenizer.normalization is None and action_stats is not None:
            config.tokenizer.normalization = ActionNormalization.from_stats(action_stats)
        self.tokenizer = make_tokenizer(config.tokenizer)
        if frozen is not None:
            self.tokenizer.load_state_dict(frozen.state_dict())
        # Optimizer steps taken so far in this policy's life; decides the training stage and is checkpointed.
        self.register_buffer("training_step", torch.zeros((), dtype=torch.long))
        self.register_buffer("rng_seed", new_seed())
        return self.tokenizer

    @property
    def in_tokenizer_stage(self) -> bool:
        return self.config.tokenizer_path is None and int(self.training_step) < self.config.tokenizer_steps

    def update(self) -> None:
        """Called by lerobot-train after every optimizer step."""
        self.training_step += 1

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        if not self.training:
            return self._loss(batch)
        with seeded_step(self.rng_seed, self.training_step):
            return self._loss(batch)

    def _save_pretrained(self, save_directory, *args, **kwargs) -> None:
        """Also write the tokenizer on its own (`tokenizer/`), reusable with `--policy.tokenizer_path`."""
        super()._save_pretrained(save_directory, *args, **kwargs)
        self.tokenizer.save_pretrained(Path(save_directory) / "tokenizer")
