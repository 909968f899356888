"""Configuration of the QueST policy (Mete et al. 2024): a skill tokenizer (stage 1) and a GPT prior (stage 2).

Defaults are the paper's (appendix B, Tables 3-4) for LIBERO/MetaWorld; `configs/policy/` holds presets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode

from lerobot_quest.modules.observation import check_observation_normalization
from lerobot_quest.policies.two_stage import TwoStageConfigMixin
from lerobot_quest.tokenizers import ActionTokenizerConfig, FSQTokenizerConfig

TASK_ENCODERS = ("embedding", "text", "none")
PRIOR_POSITION_EMBEDDINGS = ("learned", "sinusoidal")


@PreTrainedConfig.register_subclass("quest")
@dataclass
class QuestConfig(TwoStageConfigMixin, PreTrainedConfig):
    # ---- inputs / outputs ----
    # Observation frames per prediction (the authors use 1); each frame becomes one observation token.
    n_obs_steps: int = 1
    # Actions executed from each predicted chunk before replanning (8 of 32 in the paper).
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
    # Tokenizer architecture; `--policy.tokenizer.type=fsq|...` picks one, `--policy.tokenizer.<field>` sizes it.
    tokenizer: ActionTokenizerConfig = field(default_factory=FSQTokenizerConfig)
    # Directory or Hub id of a trained tokenizer: it is loaded frozen and stage 1 is skipped.
    tokenizer_path: str | None = None
    # Optimizer steps spent on stage 1 at the start of a run (ignored with tokenizer_path or --policy.path).
    tokenizer_steps: int = 5000

    # ---- stage 2: skill prior ----
    embed_dim: int = 384
    n_layers: int = 6
    n_heads: int = 6
    dropout: float = 0.1
    # "learned": a learned embedding per position, context tokens included; "sinusoidal": the authors' fixed
    # sin/cos table on <start> and the codes only (benchmarks/metaworld_ml45.py has the ablation).
    prior_position_embedding: str = "learned"
    # Observation encoder: per-camera ResNet-18 stages kept, spatial-softmax keypoints, feature widths.
    resnet_layers: int = 2
    num_keypoints: int = 128
    image_feature_dim: int = 256
    low_dim_feature_dim: int = 128
    # Random image translation (pixels) during training, the authors' +-2 px shift augmentation.
    random_shift: int = 2
    # Colour jitter during training (brightness, contrast, saturation and hue up to this much; hue at most 0.5),
    # one random change per camera and batch, 10 % of the images kept as they are: the authors' 0.3. 0 = off (the
    # paper presets turn it on).
    color_jitter: float = 0.0
    # "embedding": a learned vector per dataset task string (`task_names`); "text": frozen features of a text
    # model (`text_encoder`) through a learned projection; "none": no task token.
    task_encoder: str = "embedding"
    # Task strings the task token was built from, in order; filled from the dataset on first training.
    task_names: list[str] = field(default_factory=list)
    # Hugging Face text model (hub id or local folder) for task_encoder="text"; CLIP ViT-B/32 in the paper.
    text_encoder: str = "openai/clip-vit-base-patch32"
    # Width of the text features; filled in when the policy is first built.
    text_feature_dim: int | None = None

    # ---- sampling ----
    # Top-k sampling of each code (k=5 at temperature 1 in the paper); top_k=1 is greedy.
    top_k: int = 5
    temperature: float = 1.0

    # ---- few-shot fine-tuning ----
    # Weight of the L1 loss between actions decoded from sampled predicted codes and the demonstration (paper
    # Eq. 7, 10 for LIBERO few-shot). Above 0, the tokenizer's decoder layers are fine-tuned in stage 2.
    decoder_l1_weight: float = 0.0

    # ---- optimisation (AdamW, cosine to lr * min_lr_ratio within each stage) ----
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.999)
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 100.0
    scheduler_min_lr_ratio: float = 0.1
    # False: no weight decay on biases, LayerNorm/GroupNorm weights and embeddings (the authors' optimiser groups).
    optimizer_decay_norms_and_biases: bool = True

    # ---- multi-process training (torchrun / accelerate) ----
    # With several processes, compare a digest of every parameter and buffer across processes every this many
    # optimizer steps (and always at the end of the tokenizer stage); a difference stops training naming the
    # tensor. 0: only at the stage switch. One check costs about one pass over the weights.
    replica_check_freq: int = 1000

    def validate_features(self) -> None:
        """Check the config and the dataset's features; lerobot calls this when the policy is built."""
        self.tokenizer.validate()
        if self.task_encoder not in TASK_ENCODERS:
            raise ValueError(f"policy.task_encoder must be one of {TASK_ENCODERS}, got {self.task_encoder!r}")
        if not 1 <= self.n_action_steps <= self.tokenizer.chunk_size:
            raise ValueError(f"policy.n_action_steps ({self.n_action_steps}) must be between 1 and "
                             f"policy.tokenizer.chunk_size ({self.tokenizer.chunk_size})")
        if self.n_obs_steps < 1:
            raise ValueError(f"policy.n_obs_steps must be >= 1, got {self.n_obs_steps}")
        if self.color_jitter < 0:
            raise ValueError(f"policy.color_jitter must be >= 0, got {self.color_jitter}")
        if self.prior_position_embedding not in PRIOR_POSITION_EMBEDDINGS:
            raise ValueError(f"policy.prior_position_embedding must be one of {PRIOR_POSITION_EMBEDDINGS}, got "
                             f"{self.prior_position_embedding!r}")
        if self.top_k < 1 or self.temperature <= 0:
            raise ValueError("policy.top_k must be >= 1 and policy.temperature > 0")
        self._validate_actions()
        self._validate_observations()

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.tokenizer.chunk_size))

    def _validate_observations(self) -> None:
        check_observation_normalization(self.type, self.normalization_mapping)
        if not any(ft.type in (FeatureType.VISUAL, FeatureType.STATE, FeatureType.ENV)
                   for ft in (self.input_features or {}).values()):
            raise ValueError("quest needs at least one observation feature: observation.image, "
                             "observation.images.*, observation.state or observation.environment_state")
