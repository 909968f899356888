"""What both policies share: a tokenizer trained (stage 1) or loaded frozen, then a prior (stage 2), in one
`lerobot-train` run whose stage is a checkpointed step counter."""

from __future__ import annotations

from pathlib import Path

import torch
from lerobot.optim.optimizers import AdamWConfig
from torch import Tensor

from lerobot_quest.modules.distributed import check_replicas, world_size
from lerobot_quest.modules.features import ACTION_KEY, check_finite_stats, with_time_axis
from lerobot_quest.modules.rng import new_seed, seeded_step
from lerobot_quest.optim import TwoStageCosineSchedulerConfig
from lerobot_quest.tokenizers import ActionTokenizer, make_tokenizer
from lerobot_quest.tokenizers.base import check_finite_weights, load_weights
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
                             f"action dimension of the dataset or environment: 'action' has shape "
                             f"{tuple(self.output_features[ACTION_KEY].shape)}, the policy expects "
                             f"({self.tokenizer.action_dim},)")


class TwoStageMixin:
    """Mix into a PreTrainedPolicy (before it in the bases) whose config has `tokenizer`, `tokenizer_path` and
    `tokenizer_steps`; the policy implements `_loss(batch)`."""

    def _init_two_stage(self, dataset_meta) -> ActionTokenizer:
        """Build `self.tokenizer` and the stage buffers. A fresh policy with `tokenizer_path` loads that tokenizer
        frozen (refused if it does not fit the dataset); otherwise the tokenizer is new and normalises actions
        with the dataset's statistics. A checkpoint restores both from its weights."""
        config = self.config
        stats = getattr(dataset_meta, "stats", None)
        check_finite_stats(stats, [*(config.input_features or {}), *(config.output_features or {})])
        _check_dataset_shapes(config, getattr(dataset_meta, "features", None))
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
        batch = with_time_axis(batch, self.config.input_features, self.config.n_obs_steps)
        if not self.training:
            loss, metrics = self._loss(batch)
        else:
            with seeded_step(self.rng_seed, self.training_step):
                loss, metrics = self._loss(batch)
        if not torch.isfinite(loss):
            # lerobot-train would log loss:nan and step on: every later step, and the checkpoints, would be NaN.
            stage = "stage 1 (tokenizer)" if self.in_tokenizer_stage else "stage 2 (prior)"
            shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if k != "stage")
            raise FloatingPointError(
                f"{self.config.type}: the loss is {loss.item()} at training step {int(self.training_step) + 1}, "
                f"{stage} ({shown}); stopping rather than training on it (the last saved checkpoint is unaffected). "
                f"Check the data for extreme values, or lower the learning rate")
        return loss, metrics

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """LeRobot's loader, with a missing, empty, truncated or damaged `model.safetensors` (or NaN/inf weights)
        reported as a sentence naming the file."""
        path = Path(model_file)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint weights not found: {path}")
        try:
            model = super()._load_as_safetensor(model, model_file, map_location, strict)
        except Exception as err:
            load_weights(model, path, "checkpoint weights", strict=strict)  # raises the readable error
            raise
        check_finite_weights(model, path)
        return model

    def _save_pretrained(self, save_directory, *args, **kwargs) -> None:
        """Also write the tokenizer on its own (`tokenizer/`), reusable with `--policy.tokenizer_path`."""
        super()._save_pretrained(save_directory, *args, **kwargs)
        self.tokenizer.save_pretrained(Path(save_directory) / "tokenizer")


def _check_dataset_shapes(config, dataset_features: dict | None) -> None:
    """A policy whose input features were set elsewhere (a checkpoint being fine-tuned) and a dataset whose same
    features have another shape (another camera resolution, another state size) are refused, naming both: the
    image encoders would run at any size and silently see other images than they learned on."""
    if not dataset_features:
        return
    from lerobot.utils.feature_utils import dataset_to_policy_features

    provided = dataset_to_policy_features(dataset_features)
    for key, feature in (config.input_features or {}).items():
        if key in provided and tuple(provided[key].shape) != tuple(feature.shape):
            origin = "was trained on" if config.pretrained_path is not None else "is configured for"
            raise ValueError(f"the dataset's {key!r} has shape {tuple(provided[key].shape)} but the policy "
                             f"{origin} {tuple(feature.shape)}; record or convert the dataset at that size (images "
                             f"are not resized)")
