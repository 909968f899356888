"""Task conditioning from the dataset's `task` strings."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class TaskEmbedding(nn.Module):
    """A learned vector per known task string; the string list is saved in the policy config."""

    def __init__(self, task_names: list[str], dim: int):
        super().__init__()
        if not task_names:
            raise ValueError("task conditioning needs the dataset's task list (policy.task_names is empty)")
        self.index = {name: i for i, name in enumerate(task_names)}
        self.embedding = nn.Embedding(len(task_names), dim)

    def forward(self, tasks: list[str], device: torch.device) -> Tensor:  # -> (B, 1, dim)
        unknown = sorted({t for t in tasks if t not in self.index})
        if unknown:
            raise KeyError(f"task(s) {unknown} were not in the training data; known tasks: {sorted(self.index)}")
        ids = torch.tensor([self.index[t] for t in tasks], device=device)
        return self.embedding(ids).unsqueeze(1)

    def extend(self, new_names: list[str]) -> None:
        """Add rows for tasks first seen when fine-tuning on a new dataset (existing rows are kept)."""
        new_names = [n for n in new_names if n not in self.index]
        if not new_names:
            return
        old = self.embedding
        self.embedding = nn.Embedding(old.num_embeddings + len(new_names), old.embedding_dim,
                                      device=old.weight.device, dtype=old.weight.dtype)
        with torch.no_grad():
            self.embedding.weight[: old.num_embeddings] = old.weight
        for name in new_names:
            self.index[name] = len(self.index)
