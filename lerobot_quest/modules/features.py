"""Feature keys and input checks shared by the policies."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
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


def check_finite_stats(stats: Mapping | None, keys: Iterable[str]) -> None:
    """Refuse dataset statistics with NaN or inf for the features the policy reads or writes, naming the feature
    and the statistic: one inf action in a dataset makes its max and mean inf (and its std NaN), and a policy
    built on them emits NaN actions - whichever frames the training batches happen to sample."""
    if not stats:
        return
    for key in keys:
        for name, value in (stats.get(key) or {}).items():
            array = np.asarray(value.detach().cpu() if isinstance(value, Tensor) else value)
            if array.dtype.kind not in "fc":
                continue
            bad = np.flatnonzero(~np.isfinite(array.reshape(-1)))
            if bad.size:
                raise ValueError(
                    f"the dataset statistics of {key!r} are not finite ({name}[{int(bad[0])}] = "
                    f"{array.reshape(-1)[bad[0]]}): the dataset's {key!r} values contain NaN or inf. Clean the "
                    f"dataset (or drop the episodes that hold them) and recompute its statistics")


class MissingFeatureError(KeyError):
    """A KeyError whose message prints as written (KeyError's own str() is the repr of its argument)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def check_present(batch: Mapping, keys: Iterable[str], policy: str) -> None:
    """Refuse a batch that lacks an input the policy was built on, naming it and the observations it got: a robot
    or env whose features differ from the training data's (LeRobot files a robot's cameras as
    `observation.images.<name>`; `--rename_map` maps them onto the policy's keys)."""
    missing = [k for k in keys if k not in batch]
    if missing:
        given = sorted(k for k in batch if k.startswith("observation"))
        raise MissingFeatureError(
            f"{policy} is missing input feature(s) {missing}: it was trained on {list(keys)}, the observation has "
            f"{given}. Give it the features it was trained on (rename a camera with "
            f"--rename_map='{{\"observation.images.<name>\": \"{missing[0]}\"}}' if that is the one)")


def with_time_axis(batch: dict[str, Tensor], features: Mapping, n_obs_steps: int) -> dict[str, Tensor]:
    """A training batch with every observation as (B, n_obs_steps, *shape). LeRobot's dataset returns a
    single-frame query of a video feature without its time axis ((B, C, H, W)), and its other features with it
    ((B, 1, ...)); the axis is put back here."""
    if n_obs_steps != 1:
        return batch
    missing = {key: value.unsqueeze(1) for key, value in batch.items()
               if key in features and isinstance(value, Tensor) and value.dim() == 1 + len(features[key].shape)}
    return {**batch, **missing} if missing else batch


def check_shapes(batch: Mapping[str, Tensor], features: Mapping, keys: Iterable[str], lead: int,
                 source: str = "the policy") -> None:
    """Each `batch[key]` is `lead` batch/time axes followed by the shape the policy was built for; a mismatch
    (another env's state size, another camera resolution) names the feature and both shapes."""
    axes = {1: "(B, *shape)", 2: "(B, n_obs_steps, *shape)"}[lead]
    for key in keys:
        value = batch.get(key)
        if not isinstance(value, Tensor):
            continue
        expected = tuple(features[key].shape)
        if value.dim() != lead + len(expected) or tuple(value.shape[lead:]) != expected:
            got = tuple(value.shape[lead:]) if value.dim() > lead else tuple(value.shape)
            raise ValueError(f"{key!r} has shape {got} but {source} was trained on {expected} (batch shape "
                             f"{tuple(value.shape)}, expected {axes}); give it the observations it was trained on "
                             f"(same state size, same image size)")
