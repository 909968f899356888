"""VQ-BeT's residual VQ-VAE action tokenizer (Lee et al. 2024, §3.2), registered as tokenizer type "rvq".

actions (B, chunk_size, A) -> cut into chunk_size / block_size blocks -> per block: flatten -> MLP encoder
-> latent -> `num_quantizers` residual VQ layers (EMA codebooks, commitment loss) -> sum of the chosen code
vectors -> MLP decoder -> block actions.

Flat codes: block-major, layer-minor, i.e. (block0 layer0, block0 layer1, ..., block1 layer0, ...), so
`tokens_per_chunk = (chunk_size / block_size) * num_quantizers` and `codebook_size` is the size of one layer's
codebook (every layer has its own codebook of that size). VQ-BeT uses one block (block_size = chunk_size, the
default): a chunk is then `num_quantizers` codes, the first one the "primary" code. QueST with this tokenizer
(the paper's FSQ-vs-VQ ablation) uses several blocks, e.g. chunk 32 / block 4 -> 8 latents -> 16 codes; each
block is encoded and decoded on its own, so the codes of a prefix depend only on the actions of that prefix.

What follows the authors' code (`vqvae/vqvae.py`): MLP hidden 128 with two hidden layers and ReLU, orthogonal
weights and zero biases, latent 512, 2 residual layers, EMA decay 0.8, L1 reconstruction plus 5 x the summed
per-layer commitment losses (the paper's lambda_commit = 1 inside the library, times the 5 of their
`vqvae_update`), Euclidean codebooks, and the plain straight-through gradient estimator. (Current
vector-quantize-pytorch defaults to the rotation trick, whose gradient is scaled by |code| / |residual|: on
the second residual layer, where residuals can be tiny, that blew encoder gradients up ~1000x in a 2-process
run; it is switched off.)

Departures:
- Dead codes. The authors (and LeRobot's port) initialise codebooks at random and never revive a code, so
  codes die and never come back. Here the codebooks are k-means-initialised on the first batch
  (`kmeans_init`) and a code whose EMA cluster size drops below `dead_code_threshold` x the mean cluster size
  is replaced by a random latent of the current batch (the library's expiry). Both are switchable.
- Padding. Blocks whose first action is padding (`action_is_pad`, outside the episode) take no part
  in the EMA updates, the commitment loss or the reconstruction loss; padded steps of a valid block are not
  reconstructed either.
- No `act_scale`: the tokenizer normalises raw actions itself (`tokenizer.normalization`, MIN_MAX to [-1, 1]
  from the training dataset's statistics), which is what the authors' act_scale=500 approximated for PushT.
- Several processes (torchrun / accelerate): a tokenizer built inside a process group uses the library's
  synchronised codebooks (`sync_codebook`): the EMA cluster sizes and sums are all-reduced, so every process
  applies the update of the global batch; k-means initialisation and dead-code replacements sample their
  vectors from the latents of all processes (`sample_vectors_distributed`, counts drawn on rank 0), so every
  process gets the same codebook. Every process must then run each training forward (lerobot-train does).
- The quantisers always run in float32, also under autocast, and `encode` / `quantized` never move a
  trained codebook (only `compute_loss` in train mode does), so a frozen tokenizer stays frozen whatever mode
  the caller left it in. (A codebook that was never initialised is k-means-initialised by the first batch
  that reaches it, whichever method that is.)
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass

from torch import Tensor, nn
from vector_quantize_pytorch import ResidualVQ

from lerobot_quest.modules.distributed import world_size
from lerobot_quest.tokenizers.base import (ActionTokenizer, ActionTokenizerConfig, codebook_usage, full_precision,
                                           register_tokenizer)


@dataclass
class ResidualVQTokenizerConfig(ActionTokenizerConfig):
    """Defaults: VQ-BeT on PushT (chunk 5, one block, 2 layers of 16 codes, latent 512, hidden 128).

    Note: the tokenizer type defaults to "fsq" on the command line, so `--policy.tokenizer.<field>=...` for an
    rvq field also needs `--policy.tokenizer.type=rvq` (presets and saved configs carry the type already).
    """

    chunk_size: int = 5
    # Actions encoded into one latent; None = the whole chunk (VQ-BeT). Must divide chunk_size.
    block_size: int | None = None
    # Encoder/decoder MLP: `n_hidden_layers` hidden layers of `hidden_dim` units with ReLU.
    hidden_dim: int = 128
    n_hidden_layers: int = 2
    # Width of the latent the residual VQ quantises.
    latent_dim: int = 512
    # Residual VQ layers; the codes of the first are the "primary" codes, the others the "secondary" ones.
    num_quantizers: int = 2
    # Codes per layer.
    codebook_size: int = 16
    # EMA decay of the codebook updates (the authors' 0.8).
    ema_decay: float = 0.8
    # Weight of the summed per-layer commitment losses ||z - sg(e)||^2 (the authors' effective 5).
    commitment_weight: float = 5.0
    # Weight of the L1 reconstruction loss (the authors' encoder_loss_multiplier: 1, Ant 0.033).
    recon_loss_weight: float = 1.0
    # Dead-code remedies: k-means initialisation of every layer's codebook on its first batch, and revival of
    # codes whose EMA cluster size falls below this fraction of the mean cluster size (0 turns revival off).
    kmeans_init: bool = True
    kmeans_iters: int = 10
    dead_code_threshold: float = 0.1

    @property
    def resolved_block_size(self) -> int:
        return self.chunk_size if self.block_size is None else self.block_size

    def validate(self) -> None:
        super().validate()
        block = self.resolved_block_size
        if block < 1:
            raise ValueError(f"tokenizer.block_size must be positive, got {block}")
        if self.chunk_size % block:
            raise ValueError(f"tokenizer.chunk_size ({self.chunk_size}) must be divisible by "
                             f"tokenizer.block_size ({block})")
        if self.codebook_size < 2:
            raise ValueError(f"tokenizer.codebook_size must be >= 2, got {self.codebook_size}")
        if self.num_quantizers < 1:
            raise ValueError(f"tokenizer.num_quantizers must be >= 1, got {self.num_quantizers}")
        if self.hidden_dim < 1 or self.latent_dim < 1 or self.n_hidden_layers < 0:
            raise ValueError("tokenizer.hidden_dim and tokenizer.latent_dim must be positive and "
                             "tokenizer.n_hidden_layers >= 0")
        if not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"tokenizer.ema_decay must be in (0, 1), got {self.ema_decay}")
        if not 0.0 <= self.dead_code_threshold < 1.0:
            raise ValueError(f"tokenizer.dead_code_threshold must be in [0, 1), got {self.dead_code_threshold}")
        if self.commitment_weight < 0 or self.recon_loss_weight <= 0:
            raise ValueError("tokenizer.commitment_weight must be >= 0 and tokenizer.recon_loss_weight > 0")
        if self.kmeans_iters < 1:
            raise ValueError(f"tokenizer.kmeans_iters must be >= 1, got {self.kmeans_iters}")


def mlp(in_dim: int, hidden_dim: int, n_hidden: int, out_dim: int) -> nn.Sequential:
    """Linear-ReLU stack with orthogonal weights and zero biases (the authors' `EncoderMLP` + init)."""
    dims = [in_dim] + [hidden_dim] * n_hidden
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    layers.append(nn.Linear(dims[-1], out_dim))
    for layer in layers:
        if isinstance(layer, nn.Linear):
            nn.init.orthogonal_(layer.weight)
            nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


def _dead_code_kwargs(ratio: float) -> dict:
    """Dead-code revival threshold as a ratio of the mean cluster size (`dead_code_threshold_ratio`, the
    argument of current vector-quantize-pytorch; older releases only had an absolute count)."""
    from vector_quantize_pytorch import VectorQuantize

    if "dead_code_threshold_ratio" not in inspect.signature(VectorQuantize.__init__).parameters:
        raise ImportError("the rvq tokenizer needs a vector-quantize-pytorch whose VectorQuantize takes "
                          "`dead_code_threshold_ratio` (pip install -U vector-quantize-pytorch)")
    return {"dead_code_threshold_ratio": ratio}


@register_tokenizer("rvq", ResidualVQTokenizerConfig)
class ResidualVQTokenizer(ActionTokenizer):
    config: ResidualVQTokenizerConfig

    def __init__(self, config: ResidualVQTokenizerConfig):
        super().__init__(config)
        self.block_size = config.resolved_block_size
        self.n_blocks = config.chunk_size // self.block_size
        block_dim = self.block_size * config.action_dim
        self.encoder = mlp(block_dim, config.hidden_dim, config.n_hidden_layers, config.latent_dim)
        self.decoder = mlp(config.latent_dim, config.hidden_dim, config.n_hidden_layers, block_dim)
        # Built inside a process group (torchrun / accelerate): EMA, k-means and revival see all processes' data.
        self.sync_codebooks = world_size() > 1
        self.rvq = ResidualVQ(dim=config.latent_dim, num_quantizers=config.num_quantizers,
                              codebook_size=config.codebook_size, decay=config.ema_decay,
                              commitment_weight=config.commitment_weight, kmeans_init=config.kmeans_init,
                              kmeans_iters=config.kmeans_iters, rotation_trick=False,
                              sync_codebook=self.sync_codebooks, **_dead_code_kwargs(config.dead_code_threshold))

    @property
    def codebook_size(self) -> int:
        return self.config.codebook_size

    @property
    def tokens_per_chunk(self) -> int:
        return self.n_blocks * self.config.num_quantizers

    @property
    def token_layers(self) -> list[int]:
        """Residual layer of each flat code (0 = primary); priors may weight the layers differently."""
        return list(range(self.config.num_quantizers)) * self.n_blocks

    @property
    def token_steps(self) -> list[int]:
        block = self.config.resolved_block_size
        return [b * block for b in range(self.n_blocks) for _ in range(self.config.num_quantizers)]

    @property
    def codebooks(self) -> Tensor:
        """(num_quantizers, codebook_size, latent_dim) code vectors."""
        return self.rvq.codebooks

    # ---- internals -------------------------------------------------------------------------------------

    def _encode_normalized(self, actions: Tensor) -> Tensor:  # (B, chunk, A) -> (B, n_blocks, latent)
        return self.encoder(actions.reshape(actions.shape[0], self.n_blocks, -1))

    def _residual_vq(self, latents: Tensor, mask: Tensor | None = None,
                     freeze: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """Residual VQ in float32: (quantised latents, indices (B, n_blocks, Q), per-layer commitment (Q,))."""
        with full_precision(latents):
            return self.rvq(latents.float(), mask=mask, freeze_codebook=freeze)

    def quantize_latents(self, latents: Tensor) -> tuple[Tensor, Tensor]:
        quantized, indices, _ = self._residual_vq(latents, freeze=True)
        return quantized, indices.reshape(latents.shape[0], self.tokens_per_chunk)

    def decode_latents(self, latents: Tensor, n_steps: int | None = None) -> Tensor:
        """The latents of the first n blocks (B, n, latent), each decoded on its own."""
        return self.decoder(latents).reshape(latents.shape[0], -1, self.action_dim)[:, :n_steps]

    def codes_to_latents(self, codes: Tensor) -> Tensor:
        """Codes of the first n blocks (B, n * num_quantizers) -> (B, n, latent) sums of their code vectors."""
        indices = codes.view(codes.shape[0], -1, self.config.num_quantizers)
        with full_precision(codes):
            return self.rvq.get_output_from_indices(indices)

    def fine_tunable_decoder(self) -> nn.Module:
        """The decoder MLP."""
        return self.decoder

    # ---- interface -------------------------------------------------------------------------------------

    def prefix_codes(self, n_steps: int) -> int:
        """Blocks are decoded independently: a prefix needs the codes of the blocks it overlaps."""
        super().prefix_codes(n_steps)  # checks n_steps
        return -(-n_steps // self.block_size) * self.config.num_quantizers

    def compute_loss(self, actions: Tensor, action_is_pad: Tensor | None = None) -> tuple[Tensor, dict[str, float]]:
        """L1 reconstruction (normalised units) x recon_loss_weight + commitment; the EMA codebook updates and
        dead-code revivals happen here, in train mode only."""
        latents = self._latents(actions)
        step_valid = None
        block_mask = None
        if action_is_pad is not None:
            block_mask = ~action_is_pad[:, :: self.block_size]  # a block counts when its first action is real
            step_valid = ~action_is_pad & block_mask.repeat_interleave(self.block_size, dim=1)
            if not block_mask.any():
                if self.sync_codebooks:
                    # The other processes would wait for this one in the codebook all-reduce forever.
                    raise ValueError("rvq tokenizer: every action block of this batch is padding (action_is_pad); "
                                     "with several processes each one needs a block inside an episode per batch")
                zero = latents.sum() * 0.0
                return zero, {"recon_l1": 0.0, "commitment": 0.0, "codebook_usage": 0.0}
            if block_mask.all():
                block_mask = None
        quantized, indices, commitment = self._residual_vq(latents, block_mask)
        error = (self.decode_latents(quantized.to(latents.dtype)) - self.normalize(actions)).abs()
        if step_valid is not None:
            weight = step_valid.unsqueeze(-1).to(error.dtype)
            recon = (error * weight).sum() / (weight.sum() * error.shape[-1]).clamp(min=1)
        else:
            recon = error.mean()
        commitment = commitment.sum()
        loss = self.config.recon_loss_weight * recon + commitment
        return loss, {"recon_l1": recon.item(), "commitment": commitment.item(),
                      **self.usage_metrics(indices)}

    def usage_metrics(self, indices: Tensor) -> dict[str, float]:
        """Per-layer fraction of codes used by these (B, n_blocks, Q) indices (-1 = masked), and their mean."""
        metrics = {}
        for layer in range(self.config.num_quantizers):
            codes = indices[..., layer]
            metrics[f"codebook_usage_l{layer}"] = codebook_usage(codes[codes >= 0], self.codebook_size)
        metrics["codebook_usage"] = sum(metrics.values()) / self.config.num_quantizers
        return metrics
