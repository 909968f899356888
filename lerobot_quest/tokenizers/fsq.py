"""QueST's causal FSQ skill autoencoder (Mete et al. 2024, §4.1 and appendix B).

actions (B, T, A) -> Linear -> causal strided 1-D convs (GroupNorm + Mish) -> causal self-attention
-> FSQ codes (B, T / downsample) -> decoder: causal self-attention over fixed sinusoidal queries that
cross-attend to the codes -> Linear -> actions (B, T, A).

Departures from the authors' code, both to make "causal" true: (1) their convolutions align token j with
actions 0..4j, so the last three actions of a chunk never reach the encoder; here each convolution is padded
on the left only, so token j summarises actions 0..(j+1)*downsample-1 and the whole chunk is encoded.
(2) Their GroupNorm pools statistics over all time steps, so early codes depend on later actions; here it
normalises each time step separately.

Mixed precision: the FSQ layer (its projections, bound and rounding) runs in float32 with autocast off, so
bf16/fp16 training and inference pick the codes float32 would; the convolutions and transformers follow autocast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from vector_quantize_pytorch import FSQ

from lerobot_quest.modules.transformer import Transformer, sinusoidal_positions
from lerobot_quest.tokenizers.base import (ActionTokenizer, ActionTokenizerConfig, codebook_usage, full_precision,
                                           register_tokenizer)


@dataclass
class FSQTokenizerConfig(ActionTokenizerConfig):
    """Paper sizes: T=32, downsampling 4 (8 tokens), FSQ levels [8, 5, 5, 5] (1000 codes)."""

    chunk_size: int = 32
    # Temporal compression; a power of two that divides chunk_size. Tokens per chunk = chunk_size / this.
    downsample_factor: int = 4
    # FSQ levels per latent dimension; the codebook size is their product.
    fsq_levels: list[int] = field(default_factory=lambda: [8, 5, 5, 5])
    # Width of the convolutions and of both transformers.
    hidden_dim: int = 256
    n_heads: int = 4
    encoder_layers: int = 2
    decoder_layers: int = 4
    dropout: float = 0.1
    # "full": every decoded action attends to all codes (paper). "block_causal": decoded action t attends only
    # to the codes of its own and earlier blocks, so a decoded prefix depends only on the actions up to its end.
    decoder_cross_attention: str = "full"

    def validate(self) -> None:
        super().validate()
        ds = self.downsample_factor
        if ds < 1 or ds & (ds - 1):
            raise ValueError(f"tokenizer.downsample_factor must be a power of two, got {ds}")
        if self.chunk_size % ds:
            raise ValueError(f"tokenizer.chunk_size ({self.chunk_size}) must be divisible by "
                             f"tokenizer.downsample_factor ({ds})")
        if not self.fsq_levels or any(level < 2 for level in self.fsq_levels):
            raise ValueError(f"tokenizer.fsq_levels must be a non-empty list of integers >= 2, got {self.fsq_levels}")
        if self.decoder_cross_attention not in ("full", "block_causal"):
            raise ValueError("tokenizer.decoder_cross_attention must be 'full' or 'block_causal', "
                             f"got {self.decoder_cross_attention!r}")

    @property
    def conv_layers(self) -> list[tuple[int, int]]:
        """(kernel, stride) per convolution: kernels [5, 3, ...], strides [2, ..., 2, 1] as in the authors' code."""
        n_down = int(math.log2(self.downsample_factor))
        if n_down == 0:
            return [(3, 1), (2, 1)]
        kernels = [5] + [3] * n_down
        strides = [2] * n_down + [1]
        return list(zip(kernels, strides, strict=True))


class CausalConvBlock(nn.Module):
    """Conv1d padded on the left by kernel - stride (output i sees inputs up to (i + 1) * stride - 1),
    GroupNorm, Mish.

    GroupNorm here normalises each time step on its own. Applied to the whole (B, C, T) tensor, as in the
    authors' code, its statistics span every time step and leak later actions into earlier codes.
    """

    def __init__(self, dim: int, kernel: int, stride: int):
        super().__init__()
        self.left_pad = kernel - stride
        self.conv = nn.Conv1d(dim, dim, kernel, stride)
        self.norm = nn.GroupNorm(8, dim)
        self.act = nn.Mish()

    def forward(self, x: Tensor) -> Tensor:  # (B, C, T)
        y = self.conv(F.pad(x, (self.left_pad, 0)))
        b, c, t = y.shape
        y = self.norm(y.transpose(1, 2).reshape(b * t, c)).view(b, t, c).transpose(1, 2)
        return self.act(y)


@register_tokenizer("fsq", FSQTokenizerConfig)
class FSQSkillTokenizer(ActionTokenizer):
    config: FSQTokenizerConfig

    def __init__(self, config: FSQTokenizerConfig):
        super().__init__(config)
        dim = config.hidden_dim
        self.action_proj = nn.Linear(config.action_dim, dim)
        self.convs = nn.Sequential(*(CausalConvBlock(dim, k, s) for k, s in config.conv_layers))
        self.encoder = Transformer(dim, config.n_heads, config.encoder_layers, config.dropout)
        self.fsq = FSQ(levels=list(config.fsq_levels), dim=dim)
        self.decoder = Transformer(dim, config.n_heads, config.decoder_layers, config.dropout, cross_attention=True)
        self.action_head = nn.Linear(dim, config.action_dim)
        self.register_buffer("positions", sinusoidal_positions(config.chunk_size, dim), persistent=False)
        if config.decoder_cross_attention == "block_causal":
            blocks = torch.arange(config.chunk_size) // config.downsample_factor
            memory_mask = torch.arange(self.tokens_per_chunk)[None, :] <= blocks[:, None]
        else:
            memory_mask = None
        self.register_buffer("memory_mask", memory_mask, persistent=False)

    @property
    def codebook_size(self) -> int:
        return self.fsq.codebook_size

    @property
    def tokens_per_chunk(self) -> int:
        return self.config.chunk_size // self.config.downsample_factor

    def _encode_normalized(self, actions: Tensor) -> Tensor:
        x = self.convs(self.action_proj(actions).transpose(1, 2)).transpose(1, 2)
        return self.encoder(x + self.positions[: x.shape[1]])

    def quantize_latents(self, latents: Tensor) -> tuple[Tensor, Tensor]:
        """FSQ (projections, bound, rounding) in float32, also under autocast: (code vectors, codes)."""
        with full_precision(latents):
            return self.fsq(latents.float())

    def fine_tunable_decoder(self) -> nn.Module:
        """The cross-attention decoder transformer (not the action head)."""
        return self.decoder

    def prefix_codes(self, n_steps: int) -> int:
        """Self-attention over the decoded steps is causal, so a prefix needs all codes only when every step
        cross-attends to all of them ("full")."""
        all_codes = super().prefix_codes(n_steps)  # checks n_steps
        if self.config.decoder_cross_attention == "block_causal":
            return -(-n_steps // self.config.downsample_factor)
        return all_codes

    def decode_latents(self, latents: Tensor, n_steps: int | None = None) -> Tensor:
        """Fixed sinusoidal queries cross-attend to the code vectors (B, n, hidden)."""
        n_steps = self.chunk_size if n_steps is None else n_steps
        queries = self.positions[:n_steps].expand(latents.shape[0], -1, -1)
        mask = None if self.memory_mask is None else self.memory_mask[:n_steps, : latents.shape[1]]
        return self.action_head(self.decoder(queries, memory=latents, memory_mask=mask))

    def codes_to_latents(self, codes: Tensor) -> Tensor:
        """Codes (B, n) -> their code vectors (B, n, hidden), in float32 also under autocast."""
        with full_precision(codes):
            return self.fsq.indices_to_codes(codes)

    def compute_loss(self, actions: Tensor, action_is_pad: Tensor | None = None) -> tuple[Tensor, dict[str, float]]:
        quantized, codes = self.quantize_latents(self._latents(actions))
        error = (self.decode_latents(quantized) - self.normalize(actions)).abs()
        if action_is_pad is not None:
            valid = (~action_is_pad).unsqueeze(-1).to(error.dtype)
            loss = (error * valid).sum() / (valid.sum() * error.shape[-1]).clamp(min=1)
        else:
            loss = error.mean()
        return loss, {"recon_l1": loss.item(), "codebook_usage": codebook_usage(codes, self.codebook_size)}
