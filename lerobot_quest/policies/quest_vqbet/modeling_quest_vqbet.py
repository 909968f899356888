"""VQ-BeT policy (Lee et al. 2024): a residual-VQ action tokenizer (stage 1) and a GPT with code and offset
heads over a window of observations (stage 2), in one `lerobot-train` run.

Sequence seen by the GPT (causal): [goal tokens?, o_(t-n+1), ..., o_t], one token per observation step from
`ObservationEncoder` (any cameras, observation.state, observation.environment_state). The output at window
position i predicts the codes of the action chunk a_(i : i+chunk_size) (the authors' sequence-to-sequence
training); at inference only the last position's chunk is used.

Per window position the heads give, for every code of the tokenizer's flat code sequence (for VQ-BeT: the
primary and the secondary residual-VQ code), logits over the codebook and, for every (code position, code
value), an offset of the whole chunk. Loss (the authors' `_calc_loss`):

    code_loss_weight * (focal(primary codes) + beta * focal(secondary codes))
    + offset_loss_weight * L1(decode(sampled codes) + sum of the sampled codes' offsets, action chunk)

with the target codes from the frozen tokenizer (in eval mode) and the offset loss on codes *sampled* from the
predicted distribution (as the authors do, so the offsets learn to correct the codes the policy will pick).
Which codes are "primary" comes from the tokenizer's `token_layers` (layer 0 of each block); a tokenizer
without layers (FSQ) has only primary codes. A window position counts in the losses only if its chunk starts
inside the episode (`action_is_pad`), and padded steps of a chunk are left out of the offset loss.

Goal conditioning (`goal_features`): goal observations are dataset features of their own, e.g.
`observation.goal` (a low-dimensional goal such as the final state of the demonstration, shape (dim,) for one
goal token or (goal_frames, dim) for several) or `observation.images.goal` (one goal image). A converter writes
them into every frame of an episode; LeRobot hands them over like any other observation and only the
current step's value is used. They are encoded by a second `ObservationEncoder` into goal tokens placed before
the observation window (the authors' time-concatenated goal path). At evaluation the environment has to
provide the same keys.

Departures from the authors' code: any number of cameras plus state/environment-state tokens instead of one
precomputed feature vector; the tokenizer is part of the policy and trained in the same run (the phase is the
checkpointed `training_step`); padded steps are masked; one AdamW (two parameter groups) instead of Adam for
the VQ-VAE and two AdamWs for the GPT/offset head, and no freezing of the GPT for the second half of training;
dropout stays active in training (their `eval()` bug switched it off); k-means init and dead-code revival in
the tokenizer. From LeRobot's port: no action-query tokens and no future-chunk prediction (the authors'
one-chunk-per-observation layout), goal conditioning, several cameras, `action_is_pad` masking, temperature 1
and replanning every step with temporal ensembling by default (LeRobot: temperature 0.1, open loop over the
chunk), and observation tokens are cached during a rollout so each step encodes only the newest frame.

Speed (CPU, LeRobot's PushT-sized image setting, batch 64, same machine and data): the first two ResNet-18
stages on 84 x 84 crops, laid out channels-last for the training step, instead of LeRobot's four stages, make a
stage-2 step ~2.5-3x faster than LeRobot's vqbet, and `select_action` encodes one frame instead of
n_obs_steps, so its p95 latency is ~5x lower even though it replans at every step (see benchmarks/speed.py).
"""

from collections import deque

import torch
import torch.nn.functional as F
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_quest.modules.features import ACTION_KEY, ENV_STATE_KEY, STATE_KEY, check_finite, check_present
from lerobot_quest.modules.mlp import mlp
from lerobot_quest.modules.observation import ObservationEncoder
from lerobot_quest.modules.transformer import Transformer
from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig
from lerobot_quest.policies.two_stage import TwoStageMixin


def focal_loss(logits: Tensor, targets: Tensor, gamma: float) -> Tensor:
    """Per-element focal loss -(1 - p_t)^gamma log p_t (Lin et al. 2017); logits (..., C), targets (...)."""
    log_p = F.log_softmax(logits.float(), dim=-1).gather(-1, targets.unsqueeze(-1)).squeeze(-1)
    return -((1 - log_p.exp()) ** gamma) * log_p


def sample_codes(logits: Tensor, temperature: float) -> Tensor:
    """One code per distribution (..., C) -> (...): softmax(logits / T) sampling, argmax at T = 0."""
    if temperature == 0:
        return logits.argmax(-1)
    probs = (logits.float() / temperature).softmax(-1)
    return torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1).view(probs.shape[:-1])


class CodeHeads(nn.Module):
    """Code logits for each of `n_tokens` code positions and an offset chunk per (position, code value)."""

    def __init__(self, in_dim: int, n_tokens: int, codebook_size: int, chunk_numel: int, hidden: list[int],
                 autoregressive: bool):
        super().__init__()
        self.n_tokens, self.codebook_size, self.chunk_numel = n_tokens, codebook_size, chunk_numel
        self.autoregressive = autoregressive
        if autoregressive:  # head i reads the features and the one-hot codes 0..i-1
            self.code_heads = nn.ModuleList(mlp(in_dim + i * codebook_size, hidden, codebook_size)
                                            for i in range(n_tokens))
        else:
            self.code_head = mlp(in_dim, hidden, n_tokens * codebook_size)
        self.offset_head = mlp(in_dim, hidden, n_tokens * codebook_size * chunk_numel)

    def _head_input(self, h: Tensor, previous: Tensor) -> Tensor:
        if previous.shape[-1] == 0:
            return h
        one_hot = F.one_hot(previous, self.codebook_size).to(h.dtype).flatten(-2)
        return torch.cat([h, one_hot], dim=-1)

    def logits(self, h: Tensor, codes: Tensor | None = None) -> Tensor:
        """(..., in_dim) -> (..., n_tokens, C); autoregressive heads are teacher-forced with `codes`."""
        if not self.autoregressive:
            return self.code_head(h).unflatten(-1, (self.n_tokens, self.codebook_size))
        return torch.stack([head(self._head_input(h, codes[..., :i])) for i, head in enumerate(self.code_heads)],
                           dim=-2)

    def sample(self, h: Tensor, temperature: float, logits: Tensor | None = None) -> Tensor:
        """(..., in_dim) -> codes (..., n_tokens); autoregressive heads condition on the sampled codes."""
        if not self.autoregressive:
            return sample_codes(self.logits(h) if logits is None else logits, temperature)
        codes = h.new_zeros((*h.shape[:-1], 0), dtype=torch.long)
        for head in self.code_heads:
            code = sample_codes(head(self._head_input(h, codes)), temperature)
            codes = torch.cat([codes, code.unsqueeze(-1)], dim=-1)
        return codes

    def offsets(self, h: Tensor, codes: Tensor) -> Tensor:
        """Sum over code positions of the offset chunk of each chosen code: (..., chunk_numel)."""
        table = self.offset_head(h).unflatten(-1, (self.n_tokens, self.codebook_size, self.chunk_numel))
        index = codes[..., None, None].expand(*codes.shape, 1, self.chunk_numel)
        return table.gather(-2, index).squeeze(-2).sum(-2)


class QuestVQBeTPolicy(TwoStageMixin, PreTrainedPolicy):
    config_class = QuestVQBeTConfig
    name = "quest_vqbet"

    def __init__(self, config: QuestVQBeTConfig, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self._init_two_stage(dataset_meta)

        encoder_sizes = (config.embed_dim, config.image_feature_dim, config.low_dim_feature_dim,
                         config.resnet_layers, config.num_keypoints, config.random_shift)
        stats = getattr(dataset_meta, "stats", None) or {}
        observations = {k: f for k, f in config.input_features.items() if k not in config.goal_features}
        self.observation_encoder = ObservationEncoder(observations, *encoder_sizes, stats=stats)
        # Goal features -> the roles ObservationEncoder knows (cameras keep their keys; the first low-dim goal
        # plays observation.state, the second observation.environment_state).
        self.goal_roles: dict[str, str] = {}
        self.n_goal_tokens = 0
        self.goal_encoder = None
        if config.goal_features:
            goal_inputs, self.n_goal_tokens = self._goal_inputs(config)
            goal_stats = {role: stats[key] for key, role in self.goal_roles.items() if key in stats}
            self.goal_encoder = ObservationEncoder(goal_inputs, *encoder_sizes, stats=goal_stats)

        n_tokens, codebook_size = self.tokenizer.tokens_per_chunk, self.tokenizer.codebook_size
        self.position = nn.Parameter(torch.randn(1, self.n_goal_tokens + config.n_obs_steps, config.embed_dim) * 0.02)
        self.embedding_dropout = nn.Dropout(config.dropout)
        self.gpt = Transformer(config.embed_dim, config.n_heads, config.n_layers, config.dropout, final_norm=True)
        self.gpt_out = nn.Linear(config.embed_dim, config.gpt_output_dim, bias=False)
        self.heads = CodeHeads(config.gpt_output_dim, n_tokens, codebook_size,
                               config.chunk_size * self.tokenizer.action_dim, config.head_hidden_dims,
                               config.autoregressive_codes)
        if config.stage2_trains == "heads":  # everything before the heads keeps its pretrained weights
            self.requires_grad_(False)
            self.heads.requires_grad_(True)
        layers = self.tokenizer.token_layers
        self.register_buffer("primary_tokens", torch.tensor(layers) == 0, persistent=False)
        self.reset()

    def _goal_inputs(self, config: QuestVQBeTConfig) -> tuple[dict[str, PolicyFeature], int]:
        goal_inputs, frames = {}, {}
        low_dim_roles = iter((STATE_KEY, ENV_STATE_KEY))
        for key in config.goal_features:
            feature = config.input_features[key]
            if feature.type is FeatureType.VISUAL:
                role, frames[key] = key, 1
                goal_inputs[role] = feature
            else:
                role = next(low_dim_roles)
                frames[key] = feature.shape[0] if len(feature.shape) == 2 else 1
                goal_inputs[role] = PolicyFeature(FeatureType.STATE if role == STATE_KEY else FeatureType.ENV,
                                                  (feature.shape[-1],))
            self.goal_roles[key] = role
        if len(set(frames.values())) > 1:
            raise ValueError(f"policy.goal_features must all hold the same number of goal frames, got {frames}")
        return goal_inputs, next(iter(frames.values()))

    # ---- inputs --------------------------------------------------------------------------------------

    @property
    def goal_keys(self) -> list[str]:
        return list(self.config.goal_features)

    def _check_inputs(self, batch: dict[str, Tensor], time_axis: bool) -> None:
        """Refuse missing keys and wrong shapes, naming the key (shapes after the batch and time axes)."""
        keys = self.observation_encoder.keys + self.goal_keys
        check_present(batch, keys, "quest_vqbet")
        for key in keys:
            expected, value = tuple(self.config.input_features[key].shape), batch[key]
            if key in self.goal_keys:  # goals may come with or without the observation time axis
                lead = (value.dim() - len(expected)) if value.dim() - len(expected) in (1, 2) else 1
            else:
                lead = 2 if time_axis else 1
            if value.dim() != lead + len(expected) or tuple(value.shape[lead:]) != expected:
                axes = "(B, n_obs_steps, *shape)" if lead == 2 else "(B, *shape)"
                raise ValueError(f"batch['{key}'] has shape {tuple(value.shape)}; expected {axes} with "
                                 f"shape = {expected}")
        check_finite(batch, keys)

    def _crop(self, batch: dict[str, Tensor], channels_last: bool = False) -> dict[str, Tensor]:
        """Crop every image input to crop_ratio of its size: randomly in training, centred otherwise.

        `channels_last` also lays the images out channels-last, which makes the ResNet trunk's training step on
        a CPU about a third faster (same values up to float rounding); single frames gain nothing from it.
        """
        ratio = self.config.crop_ratio
        keys = [k for k, f in self.config.input_features.items() if f.type is FeatureType.VISUAL and k in batch]
        if not keys or (ratio >= 1 and not channels_last):
            return batch
        batch = dict(batch)
        for key in keys:
            images = batch[key]
            h, w = images.shape[-2:]
            ch, cw = max(1, round(h * ratio)), max(1, round(w * ratio))
            if self.training:
                top, left = (int(torch.randint(0, size + 1, ())) for size in (h - ch, w - cw))
            else:
                top, left = (h - ch) // 2, (w - cw) // 2
            images = images[..., top: top + ch, left: left + cw]
            if channels_last:
                lead = images.shape[:-3]
                images = images.flatten(0, -4).contiguous(memory_format=torch.channels_last).unflatten(0, lead)
            batch[key] = images
        return batch

    def _goal_tokens(self, batch: dict[str, Tensor]) -> Tensor | None:
        if self.goal_encoder is None:
            return None
        goals = {}
        for key, role in self.goal_roles.items():
            value, shape = batch[key], self.config.input_features[key].shape
            if value.dim() == len(shape) + 2:  # (B, n_obs_steps, ...): the current step's goal
                value = value[:, -1]
            goals[role] = value if value.dim() == 3 and len(shape) == 2 else value.unsqueeze(1)
        return self.goal_encoder(goals)

    def _features(self, obs_tokens: Tensor, goal_tokens: Tensor | None) -> Tensor:
        """GPT over [goal tokens, observation tokens] -> (B, n_obs, gpt_output_dim) at the observation positions."""
        x = obs_tokens if goal_tokens is None else torch.cat([goal_tokens, obs_tokens], dim=1)
        h = self.gpt(self.embedding_dropout(x + self.position[:, : x.shape[1]]))
        return self.gpt_out(h[:, self.n_goal_tokens:])

    # ---- training ------------------------------------------------------------------------------------

    def get_optim_params(self) -> list[dict]:
        tokenizer = list(self.tokenizer.parameters())
        ids = {id(p) for p in tokenizer}
        return [{"params": [p for p in self.parameters() if id(p) not in ids]},
                {"params": tokenizer, "lr": self.config.optimizer_tokenizer_lr,
                 "weight_decay": self.config.optimizer_tokenizer_weight_decay}]

    def _training_chunks(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """(B, n_obs-1+chunk, A) actions -> the chunk of every window position (B, n_obs, chunk, A), + pads."""
        if ACTION_KEY not in batch:
            raise KeyError("quest_vqbet.forward needs batch['action'] (the dataset has no 'action' feature?)")
        actions = batch[ACTION_KEY]
        n, chunk, dim = self.config.n_obs_steps, self.config.chunk_size, self.tokenizer.action_dim
        if actions.dim() != 3 or tuple(actions.shape[1:]) != (n - 1 + chunk, dim):
            raise ValueError(f"batch['action'] has shape {tuple(actions.shape)}; expected (B, {n - 1 + chunk}, {dim}) "
                             f"= n_obs_steps - 1 + chunk_size actions (policy.action_delta_indices)")
        check_finite(batch, [ACTION_KEY])
        chunks = actions.unfold(1, chunk, 1).transpose(-1, -2)
        pad = batch.get("action_is_pad")
        return chunks, (None if pad is None else pad.unfold(1, chunk, 1))

    def _prior_loss(self, batch: dict[str, Tensor], chunks: Tensor, pad: Tensor | None) -> tuple[Tensor, dict]:
        b, n = chunks.shape[:2]
        self._check_inputs(batch, time_axis=True)
        batch = self._crop(batch, channels_last=True)
        codes = self._target_codes(chunks)
        h = self._features(self.observation_encoder(batch), self._goal_tokens(batch))
        logits = self.heads.logits(h, codes)

        # Which window positions count: their chunk must start inside the episode.
        valid = torch.ones(b, n, device=h.device) if pad is None else (~pad[..., 0]).float()
        n_valid = valid.sum().clamp(min=1)
        focal = focal_loss(logits, codes, self.config.focal_gamma)
        primary = self.primary_tokens
        code_loss = focal[..., primary].mean(-1)
        if not primary.all():
            code_loss = code_loss + self.config.beta * focal[..., ~primary].mean(-1)
        code_loss = self.config.code_loss_weight * (code_loss * valid).sum() / n_valid

        with torch.no_grad():
            sampled = self.heads.sample(h, self.config.temperature, logits=logits)
            centres = self.tokenizer.normalize(self.tokenizer.decode(sampled.flatten(0, 1))).view_as(chunks)
        predicted = centres + self.heads.offsets(h, sampled).view_as(chunks)
        error = (predicted - self.tokenizer.normalize(chunks)).abs().mean(-1)  # (B, n, chunk)
        step_valid = valid.unsqueeze(-1) if pad is None else (~pad).float() * valid.unsqueeze(-1)
        offset_loss = (error * step_valid).sum() / step_valid.sum().clamp(min=1)
        loss = code_loss + self.config.offset_loss_weight * offset_loss

        correct = (logits.argmax(-1) == codes).float()
        metrics = {"code_loss": code_loss.item(), "offset_loss": offset_loss.item(),
                   "primary_code_accuracy": ((correct[..., primary].mean(-1) * valid).sum() / n_valid).item(),
                   # L1 of the decoded code centres alone: what the offsets improve on.
                   "centre_l1": (((centres - self.tokenizer.normalize(chunks)).abs().mean(-1) * step_valid).sum()
                                 / step_valid.sum().clamp(min=1)).item()}
        if not primary.all():
            metrics["secondary_code_accuracy"] = ((correct[..., ~primary].mean(-1) * valid).sum() / n_valid).item()
        return loss, metrics

    # ---- inference -----------------------------------------------------------------------------------

    def reset(self) -> None:
        self._obs_tokens: deque[Tensor] = deque(maxlen=self.config.n_obs_steps)
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        self._recent_chunks: deque[Tensor] = deque(maxlen=self.config.chunk_size)

    def _predict(self, obs_tokens: Tensor, goal_tokens: Tensor | None) -> Tensor:
        """Sample the chunk of the window's last position: raw actions (B, chunk, A)."""
        h = self._features(obs_tokens, goal_tokens)[:, -1]
        codes = self.heads.sample(h, self.config.temperature)
        centres = self.tokenizer.normalize(self.tokenizer.decode(codes))
        return self.tokenizer.unnormalize(centres + self.heads.offsets(h, codes).view_as(centres))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """A chunk (B, chunk_size, action_dim) from observations (B, n, ...) (a window shorter than n_obs_steps
        is front-padded with its first frame) or from single frames (B, ...)."""
        batch = dict(batch)
        for key in self.observation_encoder.keys:
            if key in batch and batch[key].dim() == len(self.config.input_features[key].shape) + 1:
                batch[key] = batch[key].unsqueeze(1)
        self._check_inputs(batch, time_axis=True)
        batch = self._crop(batch)
        tokens = self.observation_encoder(batch)
        n = self.config.n_obs_steps
        if tokens.shape[1] < n:
            tokens = torch.cat([tokens[:, :1].expand(-1, n - tokens.shape[1], -1), tokens], dim=1)
        return self._predict(tokens[:, -n:], self._goal_tokens(batch))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action (B, action_dim) from single-step observations.

        Each call encodes only the new frame: the tokens of the last n_obs_steps frames are kept (the encoder
        treats every frame on its own, so this equals re-encoding the window). After `reset()` the first frame
        fills the whole window, as LeRobot's observation queues do.
        """
        self._check_inputs(batch, time_axis=False)
        batch = self._crop(batch)
        token = self.observation_encoder({k: batch[k].unsqueeze(1) for k in self.observation_encoder.keys})
        if not self._obs_tokens:
            self._obs_tokens.extend([token] * self.config.n_obs_steps)
        else:
            self._obs_tokens.append(token)
        if self._action_queue:
            return self._action_queue.popleft()
        chunk = self._predict(torch.cat(list(self._obs_tokens), dim=1), self._goal_tokens(batch))
        if self.config.temporal_ensemble and self.config.chunk_size > 1:
            self._recent_chunks.append(chunk)
            k = len(self._recent_chunks)  # the chunk predicted j steps ago says chunk[:, j] about this step
            return torch.stack([c[:, k - 1 - i] for i, c in enumerate(self._recent_chunks)]).mean(0)
        self._action_queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        return self._action_queue.popleft()
