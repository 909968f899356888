"""Learning-rate schedule for policies that train a tokenizer and then a prior in one run."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR


@LRSchedulerConfig.register_subclass("two_stage_cosine")
@dataclass
class TwoStageCosineSchedulerConfig(LRSchedulerConfig):
    """Cosine decay from the base lr to `min_lr_ratio` x base lr, restarted when the prior stage begins.

    The QueST recipe (cosine 1e-4 -> 1e-5 per stage) applied to a single `lerobot-train` run whose first
    `stage1_steps` steps train the tokenizer. Resuming restores the step, hence the position in the schedule.
    """

    num_warmup_steps: int | None = 0
    stage1_steps: int = 0
    min_lr_ratio: float = 0.1

    def build(self, optimizer: Optimizer, num_training_steps: int) -> LambdaLR:
        if self.stage1_steps > 0 and self.stage1_steps >= num_training_steps:
            # lerobot-train builds the schedule with --steps: a run that ends inside stage 1 trains no prior.
            raise ValueError(f"--policy.tokenizer_steps ({self.stage1_steps}) must be smaller than --steps "
                             f"({num_training_steps}): the run would end before the prior (stage 2) trains a "
                             f"single step. Raise --steps, lower --policy.tokenizer_steps, or train only a tokenizer "
                             f"with lerobot-quest-tokenizer train")
        warmup = self.num_warmup_steps or 0

        def cosine(step: int, length: int) -> float:
            if step < warmup:
                return (step + 1) / (warmup + 1)
            progress = min(1.0, (step - warmup) / max(1, length - warmup))
            return self.min_lr_ratio + (1 - self.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

        def lr_lambda(step: int) -> float:
            if step < self.stage1_steps:
                return cosine(step, self.stage1_steps)
            return cosine(step - self.stage1_steps, num_training_steps - self.stage1_steps)

        return LambdaLR(optimizer, lr_lambda)
