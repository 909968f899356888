"""One pre-LayerNorm transformer for every sequence model in the package.

The skill autoencoder's encoder and decoder, the QueST prior and the VQ-BeT prior are all stacks of
`TransformerBlock`; only the masks and whether a block cross-attends differ. Inference of autoregressive
priors appends to per-layer `KVCache`s so each new token costs one row of attention, not a full re-run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def sinusoidal_positions(length: int, dim: int) -> Tensor:
    """Fixed sin/cos position table (length, dim), sin and cos interleaved as in `positional_encodings`."""
    position = torch.arange(length, dtype=torch.float32)[:, None]
    inv_freq = 1.0 / (10000 ** (torch.arange(0, dim, 2, dtype=torch.float32) / dim))
    angles = position * inv_freq[None, :]
    table = torch.stack([angles.sin(), angles.cos()], dim=-1).flatten(1)
    return table[:, :dim]


def causal_mask(n_queries: int, n_keys: int, device: torch.device | None = None) -> Tensor:
    """Boolean mask (True = may attend) for the last `n_queries` positions of a length-`n_keys` sequence."""
    query_pos = torch.arange(n_keys - n_queries, n_keys, device=device)[:, None]
    key_pos = torch.arange(n_keys, device=device)[None, :]
    return key_pos <= query_pos


@dataclass
class KVCache:
    """Keys and values a self-attention layer has already computed, (B, heads, length, head_dim) views of buffers
    sized for the whole sequence on first use, so each new token is written in place, not concatenated."""

    capacity: int
    keys: Tensor | None = None
    values: Tensor | None = None
    length: int = 0

    def append(self, keys: Tensor, values: Tensor) -> tuple[Tensor, Tensor]:
        end = self.length + keys.shape[2]
        if end > self.capacity:
            raise ValueError(f"KV cache holds {self.capacity} positions, {end} were appended")
        if self.keys is None:
            shape = (*keys.shape[:2], self.capacity, keys.shape[3])
            self.keys, self.values = keys.new_empty(shape), values.new_empty(shape)
        self.keys[:, :, self.length: end] = keys
        self.values[:, :, self.length: end] = values
        self.length = end
        return self.keys[:, :, :end], self.values[:, :, :end]


@dataclass
class KVCaches:
    """One `KVCache` per layer of a `Transformer`."""

    layers: list[KVCache] = field(default_factory=list)

    @classmethod
    def empty(cls, n_layers: int, capacity: int) -> KVCaches:
        return cls([KVCache(capacity) for _ in range(n_layers)])

    @property
    def length(self) -> int:
        return self.layers[0].length if self.layers else 0


class Attention(nn.Module):
    def __init__(self, dim: int, n_heads: int, dropout: float):
        super().__init__()
        if dim % n_heads != 0:
            raise ValueError(f"attention dim {dim} is not divisible by n_heads {n_heads}")
        self.n_heads = n_heads
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.dropout = dropout

    def _heads(self, x: Tensor) -> Tensor:
        b, n, d = x.shape
        return x.view(b, n, self.n_heads, d // self.n_heads).transpose(1, 2)

    def forward(self, x: Tensor, source: Tensor | None = None, mask: Tensor | None = None,
                cache: KVCache | None = None) -> Tensor:
        source = x if source is None else source
        q = self._heads(self.query(x))
        k, v = (self._heads(t) for t in self.key_value(source).chunk(2, dim=-1))
        if cache is not None:
            k, v = cache.append(k, v)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).flatten(2))


class TransformerBlock(nn.Module):
    """Pre-LN block: self-attention, optional cross-attention to a memory, GELU MLP (4x)."""

    def __init__(self, dim: int, n_heads: int, dropout: float, cross_attention: bool = False):
        super().__init__()
        self.self_norm = nn.LayerNorm(dim)
        self.self_attention = Attention(dim, n_heads, dropout)
        self.cross_norm = nn.LayerNorm(dim) if cross_attention else None
        self.cross_attention = Attention(dim, n_heads, dropout) if cross_attention else None
        self.mlp_norm = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, self_mask: Tensor | None = None, memory: Tensor | None = None,
                memory_mask: Tensor | None = None, cache: KVCache | None = None) -> Tensor:
        x = x + self.dropout(self.self_attention(self.self_norm(x), mask=self_mask, cache=cache))
        if self.cross_attention is not None:
            x = x + self.dropout(self.cross_attention(self.cross_norm(x), source=memory, mask=memory_mask))
        return x + self.dropout(self.mlp(self.mlp_norm(x)))


class Transformer(nn.Module):
    """A stack of `TransformerBlock`s, causal by default, with an optional final LayerNorm."""

    def __init__(self, dim: int, n_heads: int, n_layers: int, dropout: float, cross_attention: bool = False,
                 final_norm: bool = False):
        super().__init__()
        self.blocks = nn.ModuleList(TransformerBlock(dim, n_heads, dropout, cross_attention) for _ in range(n_layers))
        self.final_norm = nn.LayerNorm(dim) if final_norm else nn.Identity()

    def forward(self, x: Tensor, causal: bool = True, memory: Tensor | None = None,
                memory_mask: Tensor | None = None, caches: KVCaches | None = None) -> Tensor:
        n_past = caches.length if caches is not None else 0
        # One new token may attend to everything before it: no mask needed (the cached-sampling fast path).
        needs_mask = causal and x.shape[1] > 1
        self_mask = causal_mask(x.shape[1], n_past + x.shape[1], x.device) if needs_mask else None
        for i, block in enumerate(self.blocks):
            x = block(x, self_mask, memory, memory_mask, caches.layers[i] if caches is not None else None)
        return self.final_norm(x)

