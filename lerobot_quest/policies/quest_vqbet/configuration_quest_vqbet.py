"""Configuration of the VQ-BeT policy (Lee et al. 2024) as `--policy.type=quest_vqbet`.

Stage 1 trains a residual-VQ action tokenizer (`tokenizer`, type "rvq"); stage 2 a GPT over a window of
`n_obs_steps` observation tokens (optionally preceded by goal tokens) whose code heads are trained with focal
loss and whose offset head corrects the decoded code centres. Both stages run in one `lerobot-train` run.

Defaults: the window / chunk / codebook sizes VQ-BeT uses on PushT (window 5, chunk 5, 2 x 16 codes), which are
also the defaults of LeRobot's built-in `vqbet`, with the authors' GPT (6 layers, 6 heads, 120 wide, output
256) and heads (two hidden layers of 1024). `configs/policy/quest_vqbet_{pusht,kitchen,ant}.yaml` hold the
per-benchmark settings of the paper's Table 13 and the authors' configs.

Loss weights: the authors' code computes 5 * focal(primary) + secondary_code_multiplier * focal(secondary)
(0.5, Ant 3); the paper's Table 13 writes the same as beta = secondary / 5 (0.1, Ant 0.6). Here
`code_loss_weight` is the 5 and `beta` the paper's beta, so the secondary weight is code_loss_weight * beta.

Command-line note: the tokenizer type defaults to "fsq" for draccus, so overriding a field of the rvq tokenizer
needs the type as well: `--policy.tokenizer.type=rvq --policy.tokenizer.codebook_size=10`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType

from lerobot_quest.policies.two_stage import TwoStageConfig
from lerobot_quest.tokenizers import ActionTokenizerConfig, ResidualVQTokenizerConfig

OBSERVATION_TYPES = (FeatureType.VISUAL, FeatureType.STATE, FeatureType.ENV)
STAGE2_TRAINS = ("all", "heads")


@PreTrainedConfig.register_subclass("quest_vqbet")
@dataclass
class QuestVQBeTConfig(TwoStageConfig):
    # ---- inputs / outputs ----
    # Observation window: frames t-n+1..t, one token each. Every window position predicts the chunk that
    # starts there (the authors' sequence-to-sequence training); acting uses the last position's chunk.
    n_obs_steps: int = 5
    # Actions taken from each predicted chunk before predicting again (1 = every step, as the authors).
    n_action_steps: int = 1
    # With n_action_steps=1 and chunks longer than 1: execute the uniform average of what the last
    # chunk_size predictions said about the current step (the authors' rollout).
    temporal_ensemble: bool = True
    # Input features (dataset keys) read as goal observations instead of as part of the observation window;
    # see `modeling_quest_vqbet` for their shapes. Empty: unconditional.
    goal_features: list[str] = field(default_factory=list)

    # ---- stage 1: action tokenizer (fields documented in TwoStageConfig) ----
    tokenizer: ActionTokenizerConfig = field(default_factory=ResidualVQTokenizerConfig)
    tokenizer_steps: int = 20000

    # ---- stage 2: GPT and heads ----
    embed_dim: int = 120
    n_layers: int = 6
    n_heads: int = 6
    dropout: float = 0.1
    # Width of the GPT's output projection the heads read (the authors' `output_dim`).
    gpt_output_dim: int = 256
    # Hidden layers of the code and offset heads.
    head_hidden_dims: list[int] = field(default_factory=lambda: [1024, 1024])
    # Predict each secondary code from the GPT output and the one-hot codes before it (the authors'
    # `sequentially_select`), instead of all codes independently.
    autoregressive_codes: bool = False
    # Observation encoder: per-camera ResNet-18 stages kept, spatial-softmax keypoints, feature widths.
    resnet_layers: int = 2
    num_keypoints: int = 32
    image_feature_dim: int = 128
    low_dim_feature_dim: int = 64
    # Image augmentation: crops of crop_ratio x height and width (84 of 96 px, LeRobot's vqbet default), at a
    # random position in training (one per camera and step, shared by the batch, as LeRobot does) and centred
    # at inference; 1 = no crop. random_shift: per-image random translation by up to this many pixels.
    crop_ratio: float = 0.875
    random_shift: int = 0

    # ---- losses ----
    focal_gamma: float = 2.0
    code_loss_weight: float = 5.0
    beta: float = 0.1
    # Weight of the L1 loss of the offset-corrected action chunk (normalised units; see the presets).
    offset_loss_weight: float = 100.0

    # ---- sampling ----
    # Softmax temperature of the code sampling, also for the codes the offset loss is computed on during
    # training (the authors: 1; LeRobot's vqbet: 0.1). 0 takes the most likely code.
    temperature: float = 1.0

    # ---- few-shot fine-tuning ----
    # What stage 2 trains: "all" (observation and goal encoders, GPT and heads) or "heads" (the code and offset
    # heads only: fine-tuning that keeps the pretrained GPT's features, and so tells whether the heads' new
    # corrections or the GPT's adaptation carry a transfer).
    stage2_trains: str = "all"

    # ---- optimisation ----
    # AdamW for the GPT and heads (the authors: 5.5e-5, weight decay 2e-4) and for the tokenizer in stage 1
    # (the authors' VQ-VAE: 1e-3, 1e-4); both follow the two-stage schedule, constant at min_lr_ratio 1.
    optimizer_lr: float = 5.5e-5
    optimizer_weight_decay: float = 2e-4
    optimizer_tokenizer_lr: float = 1e-3
    optimizer_tokenizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_min_lr_ratio: float = 1.0

    def _validate_policy(self) -> None:
        if self.temporal_ensemble and self.n_action_steps != 1:
            raise ValueError(f"policy.temporal_ensemble averages predictions made at every step, so it needs "
                             f"policy.n_action_steps=1 (got {self.n_action_steps}); pass "
                             f"--policy.temporal_ensemble=false to execute {self.n_action_steps} actions open loop")
        if self.embed_dim % self.n_heads:
            raise ValueError(f"policy.embed_dim ({self.embed_dim}) must be divisible by policy.n_heads "
                             f"({self.n_heads})")
        if self.n_layers < 1 or self.gpt_output_dim < 1 or any(d < 1 for d in self.head_hidden_dims):
            raise ValueError("policy.n_layers, policy.gpt_output_dim and policy.head_hidden_dims must be positive")
        if not 0 < self.crop_ratio <= 1:
            raise ValueError(f"policy.crop_ratio must be in (0, 1], got {self.crop_ratio}")
        if self.temperature < 0:
            raise ValueError(f"policy.temperature must be >= 0 (0 = most likely code), got {self.temperature}")
        if self.stage2_trains not in STAGE2_TRAINS:
            raise ValueError(f"policy.stage2_trains must be one of {STAGE2_TRAINS}, got {self.stage2_trains!r}")
        for name in ("focal_gamma", "code_loss_weight", "beta", "offset_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"policy.{name} must be >= 0, got {getattr(self, name)}")
        inputs = self.input_features or {}
        for key in self.goal_features:
            if key not in inputs:
                raise ValueError(f"policy.goal_features: {key!r} is not an input feature of the dataset "
                                 f"(input features: {sorted(inputs)})")
            feature = inputs[key]
            if feature.type not in OBSERVATION_TYPES:
                raise ValueError(f"policy.goal_features: {key!r} is a {feature.type.value} feature; goals must "
                                 "be images or low-dimensional observations")
            if feature.type is not FeatureType.VISUAL and len(feature.shape) not in (1, 2):
                raise ValueError(f"policy.goal_features: {key!r} has shape {tuple(feature.shape)}; a "
                                 "low-dimensional goal is (dim,) or (goal_frames, dim)")
        low_dim_goals = [k for k in self.goal_features if inputs[k].type is not FeatureType.VISUAL]
        if len(low_dim_goals) > 2:
            raise ValueError(f"policy.goal_features: at most two low-dimensional goal features, got {low_dim_goals}")
        if not any(ft.type in OBSERVATION_TYPES for k, ft in inputs.items() if k not in self.goal_features):
            raise ValueError("quest_vqbet needs at least one observation feature besides the goal features: "
                             "observation.image, observation.images.*, observation.state or "
                             "observation.environment_state")

    @property
    def chunk_size(self) -> int:
        return self.tokenizer.chunk_size

    @property
    def action_delta_indices(self) -> list[int]:
        """The chunk of every window position: actions t-n+1 .. t+chunk_size-1."""
        return list(range(1 - self.n_obs_steps, self.tokenizer.chunk_size))

