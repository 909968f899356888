"""All action chunks of a LeRobotDataset, held in memory: what a tokenizer trains on.

Reading a chunk through LeRobotDataset's delta timestamps costs milliseconds per sample; the action column
alone fits in memory, and chunks are then gathered by index arithmetic, with LeRobot's padding convention
(indices past the episode end repeat its last action and are flagged in `is_pad`).
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from torch import Tensor


class ActionChunks:
    def __init__(self, actions: Tensor, episode_index: Tensor, chunk_size: int):
        if actions.dim() != 2 or actions.shape[0] != episode_index.shape[0]:
            raise ValueError(f"actions must be (frames, action_dim) with one episode index per frame, got "
                             f"{tuple(actions.shape)} and {tuple(episode_index.shape)}")
        if not torch.isfinite(actions).all():
            frame = int((~torch.isfinite(actions)).any(-1).nonzero()[0])
            raise ValueError(f"the dataset's 'action' contains NaN or inf (first at frame {frame})")
        self.actions, self.episode_index, self.chunk_size = actions.float(), episode_index.long(), chunk_size
        # Frames of one episode are contiguous: its last frame is the last position with its index.
        change = torch.nonzero(self.episode_index[1:] != self.episode_index[:-1]).flatten()
        ends = torch.cat([change, torch.tensor([len(self.episode_index) - 1])])
        starts = torch.cat([torch.tensor([0]), change + 1])
        self.episode_last = torch.repeat_interleave(ends, ends - starts + 1)

    @classmethod
    def from_dataset(cls, dataset: LeRobotDataset, chunk_size: int) -> ActionChunks:
        if "action" not in dataset.features:
            raise ValueError(f"dataset {dataset.repo_id} has no 'action' feature (features: {sorted(dataset.features)})")
        columns = dataset.hf_dataset.with_format("numpy")
        actions = torch.from_numpy(np.stack(columns["action"])).float()
        episodes = torch.from_numpy(np.asarray(columns["episode_index"]))
        return cls(actions, episodes, chunk_size)

    def __len__(self) -> int:
        return self.actions.shape[0]

    @property
    def episodes(self) -> Tensor:
        return torch.unique(self.episode_index)

    def frames_of(self, episodes: Tensor) -> Tensor:
        return torch.nonzero(torch.isin(self.episode_index, episodes)).flatten()

    def chunks(self, frames: Tensor) -> tuple[Tensor, Tensor]:
        """Chunks starting at `frames`: actions (N, chunk_size, action_dim) and is_pad (N, chunk_size)."""
        steps = frames[:, None] + torch.arange(self.chunk_size)[None, :]
        last = self.episode_last[frames][:, None]
        return self.actions[torch.minimum(steps, last)], steps > last
