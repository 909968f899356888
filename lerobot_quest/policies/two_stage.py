"""What both policies share: a tokenizer trained (stage 1) or loaded frozen, then a prior (stage 2), in one
`lerobot-train` run whose stage is a checkpointed step counter.

`TwoStageConfig` declares and checks the tokenizer, stage and optimiser fields; `TwoStageMixin` runs the stages:
the tokenizer's own loss in stage 1, then the frozen tokenizer's codes as the targets of the policy's
`_prior_loss`. A new policy subclasses both and writes its prior, nothing else.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from torch import Tensor, nn

from lerobot_quest.modules.distributed import check_replicas, world_size
from lerobot_quest.modules.features import ACTION_KEY, check_finite_stats, with_time_axis
from lerobot_quest.modules.observation import check_observation_normalization
from lerobot_quest.modules.rng import new_seed, seeded_step
from lerobot_quest.optim import TwoStageCosineSchedulerConfig
from lerobot_quest.tokenizers import ActionTokenizer, ActionTokenizerConfig, FSQTokenizerConfig, make_tokenizer
from lerobot_quest.tokenizers.base import check_finite_weights, load_weights
from lerobot_quest.tokenizers.normalization import ActionNormalization
from lerobot_quest.tokenizers.pretrained import load_frozen_tokenizer


@dataclass
class TwoStageConfig(PreTrainedConfig):
    """The fields, presets and checks both policies share; a policy config subclasses it, declares its prior's
    fields, redeclares the defaults it changes (these are QueST's) and implements `_validate_policy`."""

    # Actions executed from each predicted chunk before predicting again (QueST: 8 of 32, as in the paper).
    n_action_steps: int = 8
    # LeRobot's normaliser leaves everything raw: the tokenizer normalises actions with the statistics it was
    # trained with (`tokenizer.normalization`), and the observation encoder min-maxes observation.state /
    # environment_state with the statistics of the dataset the policy was first trained on, kept in its
    # weights, so fine-tuning on another dataset (`--policy.path`, which swaps LeRobot's statistics for the new
    # dataset's) feeds the pretrained model what it learned on. STATE and ENV must stay IDENTITY.
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=lambda: {
        "VISUAL": NormalizationMode.IDENTITY,
        "STATE": NormalizationMode.IDENTITY,
        "ENV": NormalizationMode.IDENTITY,
        "ACTION": NormalizationMode.IDENTITY,
    })

    # ---- stage 1: action tokenizer ----
    # Tokenizer architecture; `--policy.tokenizer.type=fsq|rvq` picks one, `--policy.tokenizer.<field>` sizes it.
    tokenizer: ActionTokenizerConfig = field(default_factory=FSQTokenizerConfig)
    # Directory or Hub id of a trained tokenizer: it is loaded frozen and stage 1 is skipped.
    tokenizer_path: str | None = None
    # Optimizer steps spent on stage 1 at the start of a run (ignored with tokenizer_path or --policy.path).
    tokenizer_steps: int = 5000

    # ---- optimisation (AdamW; cosine to lr * min_lr_ratio within each stage, `two_stage_cosine`) ----
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.999)
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 100.0
    scheduler_min_lr_ratio: float = 0.1

    # ---- multi-process training (torchrun / accelerate) ----
    # With several processes, compare a digest of every parameter and buffer across processes every this many
    # optimizer steps (and always at the end of the tokenizer stage); a difference stops training naming the
    # tensor. 0: only at the stage switch. One check costs about one pass over the weights.
    replica_check_freq: int = 1000

    @property
    def tokenizer_stage_steps(self) -> int:
        """Optimizer steps of stage 1 in a policy's life (counted by its `training_step`): none when the tokenizer
        comes trained from `tokenizer_path`."""
        return 0 if self.tokenizer_path is not None else self.tokenizer_steps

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
        # A run that starts from a checkpoint (--policy.path) schedules no tokenizer stage.
        stage1_steps = 0 if self.pretrained_path is not None else self.tokenizer_stage_steps
        return TwoStageCosineSchedulerConfig(stage1_steps=stage1_steps, min_lr_ratio=self.scheduler_min_lr_ratio)

    def validate_features(self) -> None:
        """Check the config and the dataset's features; the policy calls this when it is built."""
        self.tokenizer.validate()
        if self.n_obs_steps < 1:
            raise ValueError(f"policy.n_obs_steps must be >= 1, got {self.n_obs_steps}")
        if not 1 <= self.n_action_steps <= self.tokenizer.chunk_size:
            raise ValueError(f"policy.n_action_steps ({self.n_action_steps}) must be between 1 and "
                             f"policy.tokenizer.chunk_size ({self.tokenizer.chunk_size})")
        self._validate_actions()
        check_observation_normalization(self.type, self.normalization_mapping)
        self._validate_policy()

    @abc.abstractmethod
    def _validate_policy(self) -> None:
        """Check the policy's own fields and which observation features it needs; raise ValueError naming one."""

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


class TwoStageMixin(abc.ABC):
    """Mix into a PreTrainedPolicy (before it in the bases) whose config is a `TwoStageConfig`. The core owns
    the stages: the tokenizer's loss in stage 1, its target codes and its freezing in stage 2. A policy
    implements `_training_chunks` (check a training batch, return its action chunks) and `_prior_loss`."""

    # Whether the tokenizer trains (stage 1) or is frozen (stage 2), as last applied; None until the first forward.
    _tokenizer_trains: bool | None = None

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
        """The one stage predicate: stage 1 for the first `config.tokenizer_stage_steps` optimizer steps."""
        return int(self.training_step) < self.config.tokenizer_stage_steps

    def _tokenizer_modules_tuned_in_stage2(self) -> list[nn.Module]:
        """Parts of the frozen tokenizer that the prior's loss trains (none by default)."""
        return []

    def _apply_stage(self) -> None:
        """Unfreeze the tokenizer for stage 1 or freeze it for stage 2, once per stage (also when a checkpoint
        or a resumed run starts in stage 2)."""
        trains = self.in_tokenizer_stage
        if trains == self._tokenizer_trains:
            return
        self._tokenizer_trains = trains
        self.tokenizer.requires_grad_(trains)
        for module in self._tokenizer_modules_tuned_in_stage2():
            module.requires_grad_(True)
        self.train(self.training)

    def train(self, mode: bool = True):
        """`nn.Module.train`, except that a frozen tokenizer stays in eval mode (no dropout in its target codes,
        no codebook updates) but for the parts stage 2 tunes (lerobot-train calls this before every step)."""
        super().train(mode)
        if mode and self._tokenizer_trains is False:
            self.tokenizer.eval()
            for module in self._tokenizer_modules_tuned_in_stage2():
                module.train()
        return self

    def update(self) -> None:
        """Called by lerobot-train after every optimizer step, on every process. With several processes, the
        replicas are compared at the stage switch and every `replica_check_freq` steps (`check_replicas`)."""
        self.training_step += 1
        if world_size() == 1:
            return
        step, freq = int(self.training_step), self.config.replica_check_freq
        stage_switch = step == self.config.tokenizer_stage_steps
        if stage_switch or (freq > 0 and step % freq == 0):
            check_replicas(self, f"step {step}" + (" (end of the tokenizer stage)" if stage_switch else ""))

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        self._apply_stage()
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

    def _loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        chunks, pad = self._training_chunks(batch)
        if self.in_tokenizer_stage:
            flat_pad = None if pad is None else pad.flatten(0, -2)
            loss, metrics = self.tokenizer.compute_loss(chunks.flatten(0, -3), flat_pad)
            return loss, {"stage": 1, **metrics}
        loss, metrics = self._prior_loss(batch, chunks, pad)
        return loss, {"stage": 2, **metrics}

    @abc.abstractmethod
    def _training_chunks(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """Check a training batch; return the action chunks its loss reads, (..., chunk_size, action_dim), and
        their `action_is_pad` (..., chunk_size) or None."""

    @abc.abstractmethod
    def _prior_loss(self, batch: dict[str, Tensor], chunks: Tensor, pad: Tensor | None) -> tuple[Tensor, dict]:
        """Stage-2 loss and metrics; the targets are `self._target_codes(chunks)`."""

    def _target_codes(self, chunks: Tensor) -> Tensor:
        """The frozen tokenizer's codes of action chunks (..., chunk_size, action_dim): (..., tokens_per_chunk)."""
        with torch.no_grad():
            return self.tokenizer.encode(chunks.flatten(0, -3)).unflatten(0, chunks.shape[:-2])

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
