"""What both policies share: a tokenizer trained (stage 1) or loaded frozen, then a prior (stage 2), in one
`lerobot-train` run whose stage is a checkpointed step counter."""

from __future__ import annotations

from pathlib import Path

import torch
from lerobot.optim.optimizers import AdamWConfig
from torch import Tensor

from lerobot_quest.modules.distributed import check_replicas, world_size
from lerobot_quest.modules.features import ACTION_KEY
from lerobot_quest.modules.rng import new_seed, seeded_step
from lerobot_quest.optim import TwoStageCosineSchedulerConfig
from lerobot_quest.tokenizers import ActionTokenizer, make_tokenizer
from lerobot_quest.tokenizers.normalization import ActionNormalization
from lerobot_quest.tokenizers.pretrained import load_frozen_tokenizer


class TwoStageConfigMixin:
    """Mix into a PreTrainedConfig (before it in the bases) with fields `tokenizer`, `tokenizer_path`,
    `tokenizer_steps`, `n_obs_steps`, `replica_check_freq` and the `optimizer_*` / `scheduler_min_lr_ratio`
    presets."""

    @property
    def trains_tokenizer(self) -> bool:
        """Whether this run starts with stage 1: not when the tokenizer comes from a path or a checkpoint."""
        return self.tokenizer_path is None and self.pretrained_path is None and self.tokenizer_steps > 0

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, betas=self.optimizer_betas,
                           weight_decay=self.optimizer_weight_decay, grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> TwoStageCosineSchedulerConfig:
        return TwoStageCosineSchedulerConfig(stage1_steps=self.tokenizer_steps if self.trains_tokenizer else 0,
                                             min_lr_ratio=self.scheduler_min_lr_ratio)

    def _validate_actions(self) -> None:
        """The step counts are not negative, the dataset has an action feature, and the tokenizer's action_dim
        is (or is set to) its size."""
        for name in ("tokenizer_steps", "replica_check_freq"):
            if getattr(self, name) < 0:
                raise ValueError(f"policy.{name} must be >= 0, got {getattr(self, name)}")
        if self.output_features is None or ACTION_KEY not in self.output_features:
            raise ValueError(f"{self.type} needs an 'action' feature in the dataset (none found among its features)")
        action_dim = self.output_features[ACTION_KEY].shape[0]
        if self.tokenizer.action_dim is None:
            self.tokenizer.action_dim = action_dim
        elif self.tokenizer.action_dim != action_dim:
            raise ValueError(f"policy.tokenizer.action_dim ({self.tokenizer.action_dim}) does not match the "
                             f"dataset's action dimension ({action_dim})")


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
        """Called by lerobot-train after every optimizer step, on every process. With several processes, the
        replicas are compared at the stage switch and every `replica_check_freq` steps (`check_replicas`)."""
        self.training_step += 1
        if world_size() == 1:
            return
        step, freq = int(self.training_step), self.config.replica_check_freq
        stage_switch = self.config.tokenizer_path is None and step == self.config.tokenizer_steps
        if stage_switch or (freq > 0 and step % freq == 0):
            check_replicas(self, f"step {step}" + (" (end of the tokenizer stage)" if stage_switch else ""))

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        if not self.training:
            return self._loss(batch)
        with seeded_step(self.rng_seed, self.training_step):
            return self._loss(batch)

    def _save_pretrained(self, save_directory, *args, **kwargs) -> None:
        """Also write the tokenizer on its own (`tokenizer/`), reusable with `--policy.tokenizer_path`."""
        super()._save_pretrained(save_directory, *args, **kwargs)
        self.tokenizer.save_pretrained(Path(save_directory) / "tokenizer")
