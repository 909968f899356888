"""Configuration of the QueST policy (Mete et al. 2024): a skill tokenizer (stage 1) and a GPT prior (stage 2).

Defaults are the paper's (appendix B, Tables 3-4) for LIBERO/MetaWorld; `configs/policy/` holds presets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType

from lerobot_quest.policies.two_stage import TwoStageConfig

TASK_ENCODERS = ("embedding", "text", "none")
PRIOR_POSITION_EMBEDDINGS = ("learned", "sinusoidal")
DECODER_L1_CODES = ("sampled", "sampled+encoded")
STAGE2_TRAINS = ("all", "task")


@PreTrainedConfig.register_subclass("quest")
@dataclass
class QuestConfig(TwoStageConfig):
    # ---- inputs / outputs ----
    # Observation frames per prediction (the authors use 1); each frame becomes one observation token.
    n_obs_steps: int = 1
    # n_action_steps, the tokenizer, its steps and the optimiser: TwoStageConfig, whose defaults are QueST's.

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
    # Eq. 7, 10 for LIBERO few-shot). Above 0, the tokenizer's decoder layers are fine-tuned in stage 2. Under
    # AdamW its size hardly matters: the decoder gets no other gradient, the sampled codes pass none to the prior
    # (unless decoder_l1_to_prior), and Adam's steps do not scale with the gradient (100 and 10 gave the same
    # losses, BENCHMARKS.md), unless the total gradient norm reaches optimizer_grad_clip_norm.
    decoder_l1_weight: float = 0.0
    # Which codes that L1 loss decodes: "sampled" (the paper's: codes sampled from the prior's predictions) or
    # "sampled+encoded" (also the tokenizer encoder's own codes of the demonstration, the reconstruction the
    # fine-tuned decoder would give if the prior were exact; the two losses averaged).
    decoder_l1_codes: str = "sampled"
    # Not in the paper: also pass that L1's gradient to the prior through the sampled codes (straight-through:
    # their code vectors get the gradient of the vectors' expectation under the prior's softmax), so the prior
    # learns new tasks from their actions as well as from the code cross-entropy, as quest_vqbet's GPT does from
    # its offset loss. FSQ tokenizers only (a code's vector there does not depend on the other codes).
    decoder_l1_to_prior: bool = False
    # Not in the paper: VQ-BeT's continuous correction given to QueST. An MLP from the prior's output at <start> (the
    # observation and task as the prior sees them) and the decoded chunk of codes sampled from the prior's
    # predictions to an offset added to that chunk (normalised actions), trained in stage 2 (pretraining and
    # fine-tuning) with an L1 loss on the corrected chunk; its gradient also reaches the prior and the observation
    # encoder, as VQ-BeT's offset loss reaches its GPT. The whole chunk is sampled at every replan.
    offset_head: bool = False
    # Weight of that L1 loss (quest_vqbet's offset_loss_weight on the same normalised actions: 100).
    offset_loss_weight: float = 100.0
    # Hidden layers of the offset head (quest_vqbet's heads: two of 1024).
    offset_hidden_dims: list[int] = field(default_factory=lambda: [1024, 1024])
    # What stage 2 trains: "all" (the observation encoder, the task encoder and the prior) or "task" (the task
    # encoder only: few-shot fine-tuning that keeps the pretrained prior and gives the new tasks their own
    # embedding rows; the decoder still trains with decoder_l1_weight > 0).
    stage2_trains: str = "all"

    # ---- optimisation ----
    # False: no weight decay on biases, LayerNorm/GroupNorm weights and embeddings (the authors' optimiser groups).
    optimizer_decay_norms_and_biases: bool = True

    def _validate_policy(self) -> None:
        if self.task_encoder not in TASK_ENCODERS:
            raise ValueError(f"policy.task_encoder must be one of {TASK_ENCODERS}, got {self.task_encoder!r}")
        if self.color_jitter < 0:
            raise ValueError(f"policy.color_jitter must be >= 0, got {self.color_jitter}")
        if self.prior_position_embedding not in PRIOR_POSITION_EMBEDDINGS:
            raise ValueError(f"policy.prior_position_embedding must be one of {PRIOR_POSITION_EMBEDDINGS}, got "
                             f"{self.prior_position_embedding!r}")
        if self.decoder_l1_codes not in DECODER_L1_CODES:
            raise ValueError(f"policy.decoder_l1_codes must be one of {DECODER_L1_CODES}, got "
                             f"{self.decoder_l1_codes!r}")
        if self.decoder_l1_to_prior and (self.decoder_l1_weight <= 0 or self.tokenizer.type != "fsq"):
            raise ValueError("policy.decoder_l1_to_prior needs policy.decoder_l1_weight > 0 and an fsq tokenizer, "
                             f"got weight {self.decoder_l1_weight} and a {self.tokenizer.type!r} tokenizer")
        if self.offset_loss_weight <= 0 or any(d < 1 for d in self.offset_hidden_dims):
            raise ValueError("policy.offset_loss_weight must be > 0 and policy.offset_hidden_dims positive, got "
                             f"{self.offset_loss_weight} and {self.offset_hidden_dims}")
        if self.stage2_trains not in STAGE2_TRAINS:
            raise ValueError(f"policy.stage2_trains must be one of {STAGE2_TRAINS}, got {self.stage2_trains!r}")
        if self.stage2_trains == "task" and self.task_encoder == "none":
            raise ValueError("policy.stage2_trains='task' trains the task encoder only, but policy.task_encoder is "
                             "'none': nothing would train")
        if self.top_k < 1 or self.temperature <= 0:
            raise ValueError("policy.top_k must be >= 1 and policy.temperature > 0")
        if not any(ft.type in (FeatureType.VISUAL, FeatureType.STATE, FeatureType.ENV)
                   for ft in (self.input_features or {}).values()):
            raise ValueError("quest needs at least one observation feature: observation.image, "
                             "observation.images.*, observation.state or observation.environment_state")

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.tokenizer.chunk_size))
