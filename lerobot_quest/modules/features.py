"""Feature keys and input checks shared by the policies."""

from __future__ import annotations

import torch
from torch import Tensor

ACTION_KEY = "action"
STATE_KEY = "observation.state"
ENV_STATE_KEY = "observation.environment_state"


def check_finite(batch: dict[str, Tensor], keys: list[str]) -> None:
    """Raise naming the first key whose values contain NaN or inf (they would silently poison training)."""
    for key in keys:
        value = batch.get(key)
        if isinstance(value, Tensor) and value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"batch['{key}'] contains NaN or inf values")
