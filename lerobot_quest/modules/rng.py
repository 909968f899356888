"""Training randomness that is a function of the step, so a resumed run repeats an uninterrupted one.

lerobot-train restores the global RNG on `--resume`, but the data loader then draws from it before the first
batch, shifting every later dropout mask. Drawing each step's randomness from a seed made of the policy's own
(checkpointed) seed, the step and the process rank makes resuming exact.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.distributed as dist


def new_seed() -> torch.Tensor:
    """A seed for a new policy, drawn from the (lerobot-seeded) global RNG; store it as a buffer."""
    return torch.randint(0, 2**31 - 1, (), dtype=torch.long)


@contextmanager
def seeded_step(seed: torch.Tensor, step: torch.Tensor) -> Iterator[None]:
    rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
    devices = [step.device] if step.device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed((int(seed) * 1_000_003 + int(step) * 8191 + rank) % (2**63 - 1))
        yield
