"""QueST policy: stage 1 trains the skill tokenizer, stage 2 an autoregressive GPT prior over its codes.

Sequence seen by the prior: [task token?, observation token x n_obs_steps, <start>, z_1 .. z_(n-1)], trained
with cross-entropy on z_1 .. z_n, where z are the frozen tokenizer's codes of the next `chunk_size` actions.
With `offset_head` (ours), an MLP reads the prior's output at <start> and the decoded chunk of sampled codes and
adds a continuous correction to that chunk, as VQ-BeT's offset head does, trained with an L1 loss beside the CE.
Both stages run inside one `lerobot-train` run; the step counter that decides the stage is a buffer, so it is
saved in every checkpoint and `--resume=true` continues in the right stage.
"""

from collections import deque
from typing import NamedTuple

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from torch import Tensor, nn

from lerobot_quest.modules.features import ACTION_KEY, check_finite, check_present, check_shapes
from lerobot_quest.modules.mlp import mlp
from lerobot_quest.modules.observation import ObservationEncoder
from lerobot_quest.modules.task import TaskEmbedding, TextTaskEncoder
from lerobot_quest.modules.transformer import KVCaches, Transformer, sinusoidal_positions
from lerobot_quest.policies.quest.configuration_quest import QuestConfig
from lerobot_quest.policies.two_stage import TwoStageMixin


class PriorSample(NamedTuple):
    """What `SkillPrior.sample` drew, and from what."""

    codes: Tensor  # (B, n_codes)
    probs: Tensor  # (B, n_codes, codebook_size): the distribution each code was drawn from, 0 outside the top k
    start: Tensor  # (B, dim): the prior's output at <start>, the offset head's input


class SkillPrior(nn.Module):
    """Decoder-only GPT over [context tokens, <start>, codes]; samples codes with a KV cache."""

    def __init__(self, codebook_size: int, n_codes: int, context_len: int, dim: int, n_layers: int,
                 n_heads: int, dropout: float, position_embedding: str = "learned"):
        super().__init__()
        self.codebook_size, self.n_codes, self.context_len = codebook_size, n_codes, context_len
        self.code_embedding = nn.Embedding(codebook_size + 1, dim)  # last row: <start>
        if position_embedding == "learned":  # every context and code position
            self.position = nn.Parameter(torch.randn(1, context_len + n_codes, dim) * 0.02)
        else:  # the authors': fixed sin/cos on <start> and the codes only, none on the context tokens
            table = torch.cat([torch.zeros(context_len, dim), sinusoidal_positions(n_codes, dim)])
            self.register_buffer("position", table[None], persistent=False)
        self.embedding_dropout = nn.Dropout(dropout)
        self.transformer = Transformer(dim, n_heads, n_layers, dropout, final_norm=True)
        self.head = nn.Linear(dim, codebook_size)

    def _start(self, batch_size: int) -> Tensor:
        return self.code_embedding.weight[self.codebook_size].expand(batch_size, 1, -1)

    def hidden(self, context: Tensor, previous: Tensor) -> Tensor:
        """Outputs (B, n_previous + 1, dim) at <start> and at the `previous` codes (B, n_previous) fed after it."""
        tokens = torch.cat([self._start(context.shape[0]), self.code_embedding(previous)], dim=1)
        x = torch.cat([context, tokens], dim=1)
        return self.transformer(self.embedding_dropout(x + self.position[:, : x.shape[1]]))[:, self.context_len:]

    def forward(self, context: Tensor, codes: Tensor) -> Tensor:
        """Teacher-forced logits (B, n_codes, codebook_size) for the codes given the context."""
        return self.head(self.hidden(context, codes[:, :-1]))

    @torch.no_grad()
    def sample(self, context: Tensor, top_k: int, temperature: float, n_codes: int | None = None) -> PriorSample:
        """The first `n_codes` (all by default) codes, drawn one at a time with a KV cache from the top k; later
        codes never influence earlier ones, so a shorter sample is exactly the prefix of a full one drawn with the
        same random state."""
        n_codes = self.n_codes if n_codes is None else n_codes
        x = torch.cat([context, self._start(context.shape[0])], dim=1)
        caches = KVCaches.empty(len(self.transformer.blocks), x.shape[1] + n_codes - 1)
        h = start = self.transformer(x + self.position[:, : x.shape[1]], caches=caches)[:, -1]
        codes, all_probs = [], []
        for i in range(n_codes):
            logits = self.head(h) / temperature
            values, indices = logits.topk(min(top_k, self.codebook_size), dim=-1)
            probs = values.float().softmax(dim=-1)
            choice = torch.multinomial(probs, 1)
            codes.append(indices.gather(-1, choice))
            all_probs.append(logits.new_zeros(logits.shape, dtype=probs.dtype).scatter(-1, indices, probs))
            if i + 1 < n_codes:
                position = self.context_len + 1 + i
                x = self.code_embedding(codes[-1]) + self.position[:, position: position + 1]
                h = self.transformer(x, caches=caches)[:, -1]
        return PriorSample(torch.cat(codes, dim=1), torch.stack(all_probs, dim=1), start)


class QuestPolicy(TwoStageMixin, PreTrainedPolicy):
    config_class = QuestConfig
    name = "quest"

    def __init__(self, config: QuestConfig, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        if config.task_encoder != "none" and not config.task_names and dataset_meta is not None:
            config.task_names = _dataset_tasks(dataset_meta)
        self._init_two_stage(dataset_meta)
        self.observation_encoder = ObservationEncoder(
            config.input_features, config.embed_dim, config.image_feature_dim, config.low_dim_feature_dim,
            config.resnet_layers, config.num_keypoints, config.random_shift, getattr(dataset_meta, "stats", None),
            config.color_jitter)
        self.task_encoder = make_task_conditioning(config)
        context_len = config.n_obs_steps + (self.task_encoder is not None)
        self.prior = SkillPrior(self.tokenizer.codebook_size, self.tokenizer.tokens_per_chunk, context_len,
                                config.embed_dim, config.n_layers, config.n_heads, config.dropout,
                                config.prior_position_embedding)
        chunk_numel = self.tokenizer.chunk_size * self.tokenizer.action_dim
        self.offset_head = (mlp(config.embed_dim + chunk_numel, config.offset_hidden_dims, chunk_numel)
                            if config.offset_head else None)
        if config.stage2_trains == "task":  # the task encoder (new rows included, see from_pretrained) trains alone
            self.observation_encoder.requires_grad_(False)
            self.prior.requires_grad_(False)
            if self.offset_head is not None:
                self.offset_head.requires_grad_(False)
        self.reset()

    @classmethod
    def from_pretrained(cls, *args, dataset_meta=None, **kwargs):
        """Load a checkpoint; when fine-tuning on a dataset with new task strings, add embedding rows for them."""
        policy = super().from_pretrained(*args, dataset_meta=dataset_meta, **kwargs)
        if dataset_meta is not None and policy.task_encoder is not None:
            policy.task_encoder.extend(_dataset_tasks(dataset_meta))
            policy.config.task_names = list(policy.task_encoder.index)
        return policy

    # ---- training ------------------------------------------------------------------------------------

    def get_optim_params(self):
        if self.config.optimizer_decay_norms_and_biases:
            return self.parameters()
        # The authors' groups (nanoGPT's): no weight decay on biases, norm weights and embeddings.
        no_decay = {id(p) for m in self.modules() if isinstance(m, (nn.LayerNorm, nn.GroupNorm, nn.Embedding))
                    for p in m.parameters(recurse=False)}
        no_decay |= {id(p) for name, p in self.named_parameters() if name.endswith("bias")}
        params = list(self.parameters())
        return [{"params": [p for p in params if id(p) not in no_decay]},
                {"params": [p for p in params if id(p) in no_decay], "weight_decay": 0.0}]

    def _training_chunks(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        if ACTION_KEY not in batch:
            raise KeyError("quest.forward needs batch['action'] (the dataset has no 'action' feature?)")
        check_shapes(batch, self.config.input_features, self.observation_encoder.keys, lead=2)
        check_finite(batch, [ACTION_KEY, *self.observation_encoder.keys])
        return batch[ACTION_KEY], batch.get("action_is_pad")

    def _prior_loss(self, batch: dict[str, Tensor], actions: Tensor, action_is_pad: Tensor | None
                    ) -> tuple[Tensor, dict]:
        codes = self._target_codes(actions)
        h = self.prior.hidden(self._context(batch), codes[:, :-1])
        logits = self.prior.head(h)
        token_valid = self._valid_tokens(action_is_pad, codes)
        ce = F.cross_entropy(logits.flatten(0, 1).float(), codes.flatten(), reduction="none").view_as(codes)
        loss = (ce * token_valid).sum() / token_valid.sum().clamp(min=1)
        metrics = {"prior_ce": loss.item(),
                   "code_accuracy": ((logits.argmax(-1) == codes).float() * token_valid).sum().item()
                   / token_valid.sum().clamp(min=1).item()}
        if self.config.decoder_l1_weight == 0 and self.offset_head is None:
            return loss, metrics
        probs = logits.float().softmax(-1)
        sampled = torch.multinomial(probs.detach().flatten(0, 1), 1).view(codes.shape)
        target = self.tokenizer.normalize(actions)
        if self.config.decoder_l1_weight > 0:
            l1 = self._decoder_finetune_l1(probs, sampled, codes, target, action_is_pad)
            loss = loss + self.config.decoder_l1_weight * l1
            metrics["decoder_l1"] = l1.item()
        if self.offset_head is not None:
            with torch.no_grad():
                decoded = self.tokenizer.normalize(self.tokenizer.decode(sampled))
            offset_l1 = self._chunk_l1(decoded + self._offsets(h[:, 0], decoded), target, action_is_pad)
            loss = loss + self.config.offset_loss_weight * offset_l1
            metrics["offset_l1"] = offset_l1.item()
            # L1 of the decoded sampled codes alone: what the offsets improve on.
            metrics["decoded_l1"] = self._chunk_l1(decoded, target, action_is_pad).item()
        return loss, metrics

    def _offsets(self, start: Tensor, decoded: Tensor) -> Tensor:
        """The offset head's correction of a decoded chunk (normalised, B x chunk x A) from the prior's output at
        <start> (B x dim)."""
        return self.offset_head(torch.cat([start, decoded.flatten(1)], dim=-1)).view_as(decoded)

    @staticmethod
    def _chunk_l1(chunk: Tensor, target: Tensor, action_is_pad: Tensor | None) -> Tensor:
        """Mean L1 of a normalised chunk against the demonstration's normalised `target`, padded steps left out."""
        error = (chunk - target).abs().mean(-1)
        if action_is_pad is None:
            return error.mean()
        valid = (~action_is_pad).float()
        return (error * valid).sum() / valid.sum().clamp(min=1)

    def _tokenizer_modules_tuned_in_stage2(self) -> list[nn.Module]:
        """With decoder_l1_weight > 0, the tokenizer's decoder layers (paper Eq. 7)."""
        return [self.tokenizer.fine_tunable_decoder()] if self.config.decoder_l1_weight > 0 else []

    def _valid_tokens(self, action_is_pad: Tensor | None, codes: Tensor) -> Tensor:
        """A code counts unless its whole block of actions lies past the end of the episode."""
        if action_is_pad is None:
            return torch.ones_like(codes, dtype=torch.float32)
        starts = torch.tensor(self.tokenizer.token_steps, device=codes.device)
        return (~action_is_pad[:, starts]).float()

    def _decoder_finetune_l1(self, probs: Tensor, sampled: Tensor, codes: Tensor, target: Tensor,
                             action_is_pad: Tensor | None) -> Tensor:
        """Paper Eq. 7: decode the codes `sampled` from the prior's predictions `probs` and regress them onto the
        normalised demonstration `target` (with decoder_l1_codes="sampled+encoded", the demonstration's own `codes`
        too, averaged).

        Gradients reach only the tokenizer's decoder layers (sampling is not differentiable), and with
        decoder_l1_to_prior the prior, through the expectation of the sampled codes' vectors.
        """
        if self.config.decoder_l1_to_prior:
            table = self.tokenizer.codes_to_latents(torch.arange(probs.shape[-1], device=probs.device)[:, None])
            expected = probs @ table[:, 0]  # (B, n, dim): the sampled vectors' value, the expectation's gradient
            latents = self.tokenizer.codes_to_latents(sampled) + expected - expected.detach()
            decoded = [self.tokenizer.decode_latents(latents).float()]
        else:
            decoded = [self.tokenizer.normalize(self.tokenizer.decode(sampled))]
        if self.config.decoder_l1_codes == "sampled+encoded":
            decoded.append(self.tokenizer.normalize(self.tokenizer.decode(codes)))
        return sum(self._chunk_l1(chunk, target, action_is_pad) for chunk in decoded) / len(decoded)

    def _context(self, batch: dict[str, Tensor]) -> Tensor:
        tokens = self.observation_encoder(batch)
        if self.task_encoder is not None:
            if "task" not in batch:
                raise KeyError("quest was trained with task conditioning but the batch has no 'task' strings")
            tokens = torch.cat([self.task_encoder(list(batch["task"]), tokens.device), tokens], dim=1)
        return tokens

    # ---- inference -----------------------------------------------------------------------------------

    def reset(self) -> None:
        self._queues = {key: deque(maxlen=self.config.n_obs_steps) for key in self.observation_encoder.keys}
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], n_steps: int | None = None, **kwargs) -> Tensor:
        """Sample a chunk (B, chunk_size, action_dim) from observations with a time axis, or from single frames
        (B, ...), which fill the n_obs_steps window as after `reset()` (LeRobot's async policy server sends those);
        with `n_steps`, only its first n_steps actions, predicting only the codes those depend on (the same
        actions, for less work; with an offset head, which corrects the whole chunk at once, all codes)."""
        check_present(batch, self.observation_encoder.keys, "quest")
        batch = dict(batch)
        for key in self.observation_encoder.keys:
            value = batch.get(key)
            if isinstance(value, Tensor) and value.dim() == len(self.config.input_features[key].shape) + 1:
                batch[key] = value.unsqueeze(1).expand(-1, self.config.n_obs_steps, *value.shape[1:])
        check_shapes(batch, self.config.input_features, self.observation_encoder.keys, lead=2)
        check_finite(batch, self.observation_encoder.keys)
        context = self._context(batch)
        if self.offset_head is None:
            n_codes = None if n_steps is None else self.tokenizer.prefix_codes(n_steps)
            return self.tokenizer.decode(self.prior.sample(context, self.config.top_k, self.config.temperature,
                                                           n_codes).codes, n_steps)
        sample = self.prior.sample(context, self.config.top_k, self.config.temperature)
        decoded = self.tokenizer.normalize(self.tokenizer.decode(sample.codes))
        return self.tokenizer.unnormalize(decoded + self._offsets(sample.start, decoded))[:, :n_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action (B, action_dim); replans every `n_action_steps` calls."""
        check_present(batch, self.observation_encoder.keys, "quest")
        populate_queues(self._queues, batch)
        if not self._action_queue:
            stacked = {key: torch.stack(list(queue), dim=1) for key, queue in self._queues.items()}
            if "task" in batch:
                stacked["task"] = batch["task"]
            chunk = self.predict_action_chunk(stacked, n_steps=self.config.n_action_steps)
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()


def make_task_conditioning(config: QuestConfig) -> TaskEmbedding | TextTaskEncoder | None:
    if config.task_encoder == "embedding":
        return TaskEmbedding(config.task_names, config.embed_dim)
    if config.task_encoder == "text":
        encoder = TextTaskEncoder(config.task_names, config.embed_dim, config.text_encoder, config.text_feature_dim)
        config.text_feature_dim = encoder.feature_dim
        return encoder
    return None


def _dataset_tasks(dataset_meta) -> list[str]:
    tasks = getattr(dataset_meta, "tasks", None)
    if tasks is None or len(tasks) == 0:
        return []
    return tasks.sort_values("task_index").index.tolist()
