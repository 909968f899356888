"""Replica check for multi-process training (torchrun / accelerate): every process must hold the same state.

DDP keeps the gradient step in sync, but state updated outside the gradient (EMA codebooks, k-means
initialisation, dead-code revival, the phase counter) is each process's own business. DDP's buffer broadcast
would overwrite a diverged process from rank 0 at the next forward and say nothing, so the policies compare
instead: a digest of every parameter and buffer, and of the train/eval and requires_grad flags, is gathered
from all processes and any difference raises, naming the first tensor and the ranks that disagree.

The digest is exact: each tensor's bit pattern, read as integers, weighted by position and summed in int64
(wrapping), so one flipped bit anywhere changes it and no float rounding can hide or fake a difference.
"""

from __future__ import annotations

import logging
import sys
import zlib
from itertools import chain

import torch
import torch.distributed as dist
from torch import Tensor, nn

logger = logging.getLogger(__name__)

_INT_VIEW = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}
# Position weights cycle with this prime period, so moved or swapped values change the digest too.
_PERIOD = 65_521


def world_size() -> int:
    """Processes in the default process group (1 without one)."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def tensor_digest(tensor: Tensor) -> Tensor:
    """An int64 scalar that changes whenever any bit of `tensor` changes (on the tensor's device)."""
    flat = tensor.detach().reshape(-1)
    if flat.dtype == torch.bool:
        flat = flat.to(torch.uint8)
    ints = flat.contiguous().view(_INT_VIEW[flat.element_size()]).long()
    weights = torch.arange(ints.numel(), device=ints.device) % _PERIOD + 1
    return (ints * weights).sum()


def _layout(module: nn.Module, names: list[str]) -> str:
    """Names, shapes, dtypes, requires_grad and the train/eval mode of every submodule, as one string."""
    tensors = dict(chain(module.named_parameters(), module.named_buffers()))
    entries = [f"{n}:{tuple(tensors[n].shape)}:{tensors[n].dtype}:{tensors[n].requires_grad}" for n in names]
    entries += [f"{n or '<root>'}.training={m.training}" for n, m in module.named_modules()]
    return "\n".join(entries)


def check_replicas(module: nn.Module, context: str) -> int:
    """Raise RuntimeError on every process if any parameter, buffer or flag of `module` differs between
    processes; returns the number of tensors compared. A collective: all processes must call it together."""
    tensors = list(chain(module.named_parameters(), module.named_buffers()))
    names = [name for name, _ in tensors]
    n_ranks, rank = world_size(), dist.get_rank() if world_size() > 1 else 0
    backend = dist.get_backend() if n_ranks > 1 else None
    device = torch.device("cpu") if backend in (None, dist.Backend.GLOO) or not tensors else tensors[0][1].device
    layout = zlib.crc32(_layout(module, names).encode())
    digests = torch.stack([torch.tensor(layout, dtype=torch.long, device=device)]
                          + [tensor_digest(t).to(device) for _, t in tensors])
    everyone = [digests]
    if n_ranks > 1:
        sizes = [torch.empty(1, dtype=torch.long, device=device) for _ in range(n_ranks)]
        dist.all_gather(sizes, torch.tensor([digests.numel()], device=device))
        if len({int(s) for s in sizes}) > 1:
            raise RuntimeError(f"replica check at {context}: the processes hold different numbers of tensors "
                               f"({[int(s) - 1 for s in sizes]} by rank)")
        everyone = [torch.empty_like(digests) for _ in range(n_ranks)]
        dist.all_gather(everyone, digests)
    table = torch.stack(everyone).cpu()
    differs = (table != table[0]).any(0)
    if differs.any():
        first = int(differs.nonzero()[0])
        what = ("the module layout (names, shapes, dtypes, requires_grad or train/eval modes)" if first == 0
                else f"tensor '{names[first - 1]}'")
        odd = [r for r in range(n_ranks) if table[r, first] != table[0, first]]
        raise RuntimeError(f"replica check at {context}: {what} differs between rank 0 and rank(s) {odd} "
                           f"({int(differs.sum())} of {len(names) + 1} entries differ)")
    _log_every_rank(f"replica check at {context}: rank {rank} of {n_ranks} holds the same {len(names)} "
                    f"parameters and buffers as every other process")
    return len(names)


def _log_every_rank(message: str) -> None:
    """lerobot-train mutes logging on all processes but the main one; each process still reports its check."""
    if logger.isEnabledFor(logging.INFO) and logging.getLogger().handlers:
        logger.info(message)
    else:
        print(f"INFO {message}", file=sys.stderr, flush=True)
