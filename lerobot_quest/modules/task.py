"""Task conditioning from the dataset's `task` strings: a learned embedding, or a frozen text encoder.

Both map a list of task strings to one token each (B, 1, dim) and can grow when fine-tuning brings new tasks.
"""

from __future__ import annotations

import logging

import torch
from torch import Tensor, nn

from lerobot_quest.extras import require


def embed_texts(model_name_or_path: str, texts: list[str]) -> Tensor:
    """Frozen sentence features (N, D) from a Hugging Face text model: CLIP's text projection when the model
    has one (the QueST paper's choice), otherwise the attention-masked mean of the last hidden states."""
    transformers = require("transformers", "text", "--policy.task_encoder=text")
    tokenizer = transformers.AutoTokenizer.from_pretrained(model_name_or_path)
    model = transformers.AutoModel.from_pretrained(model_name_or_path).eval()
    inputs = tokenizer(texts, padding=True, truncation=True, return_tensors="pt")
    with torch.no_grad():
        if hasattr(model, "get_text_features"):
            return model.get_text_features(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"])
        hidden = model(**inputs).last_hidden_state
        mask = inputs["attention_mask"].unsqueeze(-1).to(hidden.dtype)
        return (hidden * mask).sum(1) / mask.sum(1)


class _TaskConditioning(nn.Module):
    """Without a task list (a policy built from its config alone, as LeRobot's helpers and tests do, with no
    dataset metadata) it starts with no known task: the embedding holds one shared row that every task string
    gets, and the first tasks it is extended with (fine-tuning on a dataset) take over that row."""

    def __init__(self, task_names: list[str]):
        super().__init__()
        if not task_names:
            logging.getLogger(__name__).warning(
                "task conditioning has no task list (policy built without dataset metadata and without "
                "policy.task_names): every task string gets the same embedding")
        self.index = {name: i for i, name in enumerate(task_names)}

    def _ids(self, tasks: list[str], device: torch.device) -> Tensor:
        unknown = sorted({t for t in tasks if t not in self.index})
        if unknown:
            raise KeyError(f"task(s) {unknown} were not in the training data; known tasks: {sorted(self.index)}")
        return torch.tensor([self.index[t] for t in tasks], device=device)

    def _new(self, names: list[str]) -> list[str]:
        new = [n for n in dict.fromkeys(names) if n not in self.index]
        for name in new:
            self.index[name] = len(self.index)
        return new


class TaskEmbedding(_TaskConditioning):
    """A learned vector per known task string; the string list is saved in the policy config."""

    def __init__(self, task_names: list[str], dim: int):
        super().__init__(task_names)
        self.embedding = nn.Embedding(max(1, len(task_names)), dim)

    def forward(self, tasks: list[str], device: torch.device) -> Tensor:  # -> (B, 1, dim)
        if len(self.index) <= 1:
            # A single-task policy has nothing to condition on, and some envs (LeRobot's pusht) report no task
            # string at all: every input gets the one row.
            return self.embedding.weight[:1].expand(len(tasks), -1).unsqueeze(1)
        return self.embedding(self._ids(tasks, device)).unsqueeze(1)

    def extend(self, names: list[str]) -> None:
        """Add rows for tasks first seen when fine-tuning on a new dataset (existing rows are kept)."""
        self._new(names)
        old = self.embedding
        added = len(self.index) - old.num_embeddings  # the first task of an empty list takes the shared row
        if added <= 0:
            return
        self.embedding = nn.Embedding(old.num_embeddings + added, old.embedding_dim, device=old.weight.device,
                                      dtype=old.weight.dtype)
        with torch.no_grad():
            self.embedding.weight[: old.num_embeddings] = old.weight


class TextTaskEncoder(_TaskConditioning):
    """Frozen text-model features of each task string (computed once, kept as a buffer so a checkpoint needs
    no text model to run its own tasks) through a trained linear projection."""

    def __init__(self, task_names: list[str], dim: int, model_name_or_path: str, feature_dim: int | None):
        super().__init__(task_names)
        self.model_name_or_path = model_name_or_path
        if feature_dim is None:  # a new policy: compute the features now (none yet without a task list)
            features = (embed_texts(model_name_or_path, task_names) if task_names
                        else embed_texts(model_name_or_path, [""])[:0])
        else:  # a checkpoint: the features are in its weights
            features = torch.zeros(len(task_names), feature_dim)
        self.register_buffer("features", features)
        self.project = nn.Linear(features.shape[1], dim)

    @property
    def feature_dim(self) -> int:
        return self.features.shape[1]

    def forward(self, tasks: list[str], device: torch.device) -> Tensor:
        self.extend(tasks)  # a text model can embed task strings it was not trained on
        return self.project(self.features[self._ids(tasks, device)]).unsqueeze(1)

    def extend(self, names: list[str]) -> None:
        new = self._new(names)
        if new:
            added = embed_texts(self.model_name_or_path, new).to(self.features)
            self.features = torch.cat([self.features, added])
