"""Observation tokens from any mix of cameras, `observation.state` and `observation.environment_state`.

Each camera goes through its own truncated ResNet-18 (trained from scratch, so nothing is downloaded) and a
spatial softmax; each low-dimensional key is min-max normalised with the statistics it was first trained on
and goes through a linear layer; the features of one time step are concatenated and projected to one token
(the QueST authors' `obs_reduction: cat`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from torch import Tensor, nn

from lerobot_quest.modules.features import ENV_STATE_KEY, STATE_KEY, check_finite_stats


# A dimension that varied less than this in the training data is centred but not scaled (it would be divided
# by ~0 otherwise as soon as it moves, e.g. another task's object in a fine-tuning dataset).
MIN_RANGE = 1e-3


class MinMaxNormalization(nn.Module):
    """Maps the [min, max] of the data the policy was first trained on to [-1, 1], kept with the weights.

    LeRobot's normaliser is not used for these features: `lerobot-train --policy.path` replaces its statistics
    with the fine-tuning dataset's, so a pretrained encoder would see its inputs rescaled (and dimensions that
    are constant over a few demonstrations blown up). Kept here, fine-tuning sees them as pretraining did.
    Without statistics (a policy built from its config alone) it is the identity until weights are loaded.
    """

    def __init__(self, key: str, dim: int, stats: Mapping | None = None):
        super().__init__()
        self.register_buffer("center", torch.zeros(dim))
        self.register_buffer("half_range", torch.ones(dim))
        if stats is not None:
            check_finite_stats({key: stats}, [key])
            low, high = (_per_dim(key, stats, name, dim) for name in ("min", "max"))
            span = high - low
            self.center.copy_(torch.from_numpy((low + high) / 2))
            self.half_range.copy_(torch.from_numpy(np.where(span < MIN_RANGE, 1.0, span / 2)))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.center) / self.half_range


def _per_dim(key: str, stats: Mapping, name: str, dim: int) -> np.ndarray:
    """One statistic per feature dimension (a (frames, dim) feature's statistics are pooled over its frames)."""
    if name not in stats:
        raise ValueError(f"the dataset statistics of {key!r} have no {name!r} (needed to normalise it)")
    value = np.asarray(stats[name], dtype=np.float64)
    if value.size % dim:
        raise ValueError(f"the dataset statistics of {key!r} have {value.size} values for {name!r}, but the "
                         f"feature has {dim} dimensions")
    pooled = value.reshape(-1, dim)
    value = pooled.min(0) if name == "min" else pooled.max(0)
    return value.astype(np.float32)


def check_observation_normalization(policy: str, mapping: Mapping[str, NormalizationMode]) -> None:
    """The policy normalises low-dimensional observations itself; LeRobot's normaliser must leave them alone."""
    for feature_type in ("STATE", "ENV"):
        mode = mapping.get(feature_type, NormalizationMode.IDENTITY)
        if NormalizationMode(mode) is not NormalizationMode.IDENTITY:
            raise ValueError(
                f"policy.normalization_mapping[{feature_type!r}] must be IDENTITY for {policy}, got {mode}: the "
                "policy min-max normalises observation.state / observation.environment_state inside the model "
                "with the statistics of the dataset it was first trained on (kept through fine-tuning)")


# Share of the images that keep their colours under colour jitter (the authors' epsilon).
JITTER_KEEP = 0.1


class SpatialSoftmax(nn.Module):
    """Expected (x, y) image position of each of `num_keypoints` learned feature maps (Levine et al. 2016)."""

    def __init__(self, in_channels: int, num_keypoints: int):
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)

    def forward(self, features: Tensor) -> Tensor:  # (B, C, H, W) -> (B, 2 * K)
        maps = self.keypoints(features)
        b, k, h, w = maps.shape
        ys = torch.linspace(-1, 1, h, device=maps.device, dtype=maps.dtype)
        xs = torch.linspace(-1, 1, w, device=maps.device, dtype=maps.dtype)
        attention = maps.flatten(2).softmax(dim=-1).view(b, k, h, w)
        x = (attention.sum(dim=2) * xs).sum(dim=-1)
        y = (attention.sum(dim=3) * ys).sum(dim=-1)
        return torch.cat([x, y], dim=-1)


class RgbEncoder(nn.Module):
    """ResNet-18 stem + first `resnet_layers` stages (GroupNorm) -> spatial softmax -> Linear."""

    def __init__(self, in_channels: int, feature_dim: int, resnet_layers: int, num_keypoints: int,
                 random_shift: int, color_jitter: float = 0.0):
        super().__init__()
        resnet = torchvision.models.resnet18(weights=None, norm_layer=lambda c: nn.GroupNorm(max(1, c // 16), c))
        if in_channels != 3:
            resnet.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        stages = [resnet.layer1, resnet.layer2, resnet.layer3, resnet.layer4][:resnet_layers]
        self.trunk = nn.Sequential(resnet.conv1, resnet.bn1, resnet.relu, resnet.maxpool, *stages)
        trunk_channels = 64 * 2 ** (resnet_layers - 1)
        self.pool = SpatialSoftmax(trunk_channels, num_keypoints)
        self.out = nn.Linear(2 * num_keypoints, feature_dim)
        self.random_shift = random_shift
        self.jitter = None
        if color_jitter > 0:
            self.jitter = torchvision.transforms.ColorJitter(color_jitter, color_jitter, color_jitter,
                                                             min(color_jitter, 0.5))

    def _shift(self, images: Tensor) -> Tensor:
        """Random translation by up to `random_shift` pixels per sample (replicate padding), training only."""
        pad = self.random_shift
        b, _, h, w = images.shape
        padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
        dx, dy = torch.randint(0, 2 * pad + 1, (2, b), device=images.device)
        rows = (torch.arange(h, device=images.device)[None, :] + dy[:, None])[:, None, :, None]
        cols = (torch.arange(w, device=images.device)[None, :] + dx[:, None])[:, None, None, :]
        batch = torch.arange(b, device=images.device)[:, None, None, None]
        channels = torch.arange(images.shape[1], device=images.device)[None, :, None, None]
        return padded[batch, channels, rows, cols]

    def _color_jitter(self, images: Tensor) -> Tensor:
        """The authors' batch-wise colour jitter: one random brightness/contrast/saturation/hue change for the
        whole batch of this camera; each image keeps its original colours with probability JITTER_KEEP."""
        jittered = self.jitter(images)
        keep = torch.rand(images.shape[0], 1, 1, 1, device=images.device) < JITTER_KEEP
        return torch.where(keep, images, jittered)

    def forward(self, images: Tensor) -> Tensor:  # (B, C, H, W) in [0, 1] -> (B, feature_dim)
        if self.training and self.jitter is not None and images.shape[1] == 3:
            images = self._color_jitter(images)
        if self.training and self.random_shift > 0:
            images = self._shift(images)
        # Channels-last lets oneDNN run the stem and max-pool without layout round trips (~30 % faster on CPU).
        images = images.contiguous(memory_format=torch.channels_last)
        return self.out(self.pool(self.trunk(images)))


class ObservationEncoder(nn.Module):
    """Maps a batch of observations with a time axis, {key: (B, n_steps, ...)}, to tokens (B, n_steps, dim).

    `stats` ({key: LeRobot dataset statistics}) sets the low-dimensional keys' normalisation when the policy is
    first built; a loaded checkpoint restores it from its weights.
    """

    def __init__(self, input_features: dict[str, PolicyFeature], dim: int, image_feature_dim: int = 256,
                 low_dim_feature_dim: int = 128, resnet_layers: int = 2, num_keypoints: int = 128,
                 random_shift: int = 2, stats: Mapping[str, Mapping] | None = None, color_jitter: float = 0.0):
        super().__init__()
        self.image_keys = sorted(k for k, f in input_features.items() if f.type is FeatureType.VISUAL)
        self.low_dim_keys = [k for k in (STATE_KEY, ENV_STATE_KEY) if k in input_features]
        if not self.image_keys and not self.low_dim_keys:
            raise ValueError("the policy needs at least one observation feature: observation.image, "
                             "observation.images.*, observation.state or observation.environment_state")
        self.cameras = nn.ModuleDict({
            _module_key(k): RgbEncoder(input_features[k].shape[0], image_feature_dim, resnet_layers, num_keypoints,
                                       random_shift, color_jitter)
            for k in self.image_keys
        })
        stats = stats or {}
        self.normalize = nn.ModuleDict({
            _module_key(k): MinMaxNormalization(k, input_features[k].shape[0], stats.get(k))
            for k in self.low_dim_keys
        })
        self.low_dim = nn.ModuleDict({
            _module_key(k): nn.Linear(input_features[k].shape[0], low_dim_feature_dim) for k in self.low_dim_keys
        })
        total = image_feature_dim * len(self.image_keys) + low_dim_feature_dim * len(self.low_dim_keys)
        self.project = nn.Linear(total, dim)

    @property
    def keys(self) -> list[str]:
        return self.image_keys + self.low_dim_keys

    def forward(self, batch: dict[str, Tensor]) -> Tensor:
        features = []
        for key in self.image_keys:
            images = batch[key]
            b, n = images.shape[:2]
            features.append(self.cameras[_module_key(key)](images.flatten(0, 1)).view(b, n, -1))
        for key in self.low_dim_keys:
            module = _module_key(key)
            features.append(self.low_dim[module](self.normalize[module](batch[key])))
        return self.project(torch.cat(features, dim=-1))


def _module_key(feature_key: str) -> str:
    return feature_key.replace(".", "_")
