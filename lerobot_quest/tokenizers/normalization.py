"""The action normalisation a tokenizer was trained with, carried in its config.

A tokenizer reads and returns raw actions and normalises internally, so it stays correct wherever it is
reused (lerobot-train re-normalises with a new dataset's statistics when fine-tuning, which would silently
shift every code of a frozen tokenizer). The math is LeRobot's NormalizerProcessorStep's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

MODES = ("MIN_MAX", "MEAN_STD")
EPS = 1e-8


@dataclass
class ActionNormalization:
    # "MIN_MAX" maps [min, max] to [-1, 1]; "MEAN_STD" standardises.
    mode: str = "MIN_MAX"
    min: list[float] | None = None
    max: list[float] | None = None
    mean: list[float] | None = None
    std: list[float] | None = None

    @classmethod
    def from_stats(cls, stats: dict, mode: str = "MIN_MAX") -> ActionNormalization:
        """From a LeRobotDataset's `meta.stats["action"]`."""
        if mode not in MODES:
            raise ValueError(f"action normalisation mode must be one of {MODES}, got {mode!r}")
        values = {k: np.asarray(stats[k], dtype=np.float64).reshape(-1).tolist() for k in ("min", "max", "mean", "std")
                  if k in stats}
        missing = {"MIN_MAX": ("min", "max"), "MEAN_STD": ("mean", "std")}[mode]
        if any(k not in values for k in missing):
            raise ValueError(f"the dataset's action stats lack {missing} needed for {mode} normalisation")
        normalization = cls(mode=mode, **values)
        normalization.validate("the dataset's statistics of 'action'")
        return normalization

    def validate(self, source: str) -> None:
        """A known mode, and the statistics it uses present, of one length and finite (an inf action in a
        dataset makes its max inf, and every normalised action 0 or NaN)."""
        if self.mode not in MODES:
            raise ValueError(f"{source}: action normalisation mode must be one of {MODES}, got {self.mode!r}")
        names = ("min", "max") if self.mode == "MIN_MAX" else ("mean", "std")
        sizes = set()
        for name in names:
            value = getattr(self, name)
            if value is None:
                raise ValueError(f"{source}: {self.mode} normalisation needs {name!r}, which is missing")
            array = np.asarray(value, dtype=np.float64)
            sizes.add(array.size)
            bad = np.flatnonzero(~np.isfinite(array))
            if bad.size:
                raise ValueError(f"{source}: {name}[{int(bad[0])}] is {array[bad[0]]} (not finite); the actions "
                                 f"contain NaN or inf values - clean the dataset (or drop those episodes)")
        if len(sizes) > 1:
            raise ValueError(f"{source}: {names[0]} and {names[1]} differ in length ({sorted(sizes)})")

    def _pair(self, like: Tensor) -> tuple[Tensor, Tensor]:
        low, high = (self.min, self.max) if self.mode == "MIN_MAX" else (self.mean, self.std)
        return (torch.as_tensor(low, dtype=like.dtype, device=like.device),
                torch.as_tensor(high, dtype=like.dtype, device=like.device))

    def normalize(self, actions: Tensor) -> Tensor:
        a, b = self._pair(actions)
        if self.mode == "MIN_MAX":
            return (actions - a) / (b - a + EPS) * 2 - 1
        return (actions - a) / (b + EPS)

    def unnormalize(self, x: Tensor) -> Tensor:
        a, b = self._pair(x)
        if self.mode == "MIN_MAX":
            return (x + 1) / 2 * (b - a + EPS) + a
        return x * (b + EPS) + a

    def check_fits(self, stats: dict, source: str, tolerance: float = 0.1) -> None:
        """Refuse a dataset whose actions leave the range the tokenizer was trained on (by > tolerance x range)."""
        if self.min is None or self.max is None or "min" not in stats or "max" not in stats:
            return
        low, high = np.asarray(self.min), np.asarray(self.max)
        data_low = np.asarray(stats["min"], dtype=np.float64).reshape(-1)
        data_high = np.asarray(stats["max"], dtype=np.float64).reshape(-1)
        if data_low.shape != low.shape:
            raise ValueError(f"{source}: the tokenizer was trained on {low.size}-dimensional actions, "
                             f"the dataset has {data_low.size}")
        margin = tolerance * np.maximum(high - low, EPS)
        bad = np.nonzero((data_low < low - margin) | (data_high > high + margin))[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{source}: the dataset's action[{i}] spans [{data_low[i]:.3g}, {data_high[i]:.3g}], "
                             f"outside the range the tokenizer was trained on [{low[i]:.3g}, {high[i]:.3g}] "
                             f"(its normalisation does not fit this dataset)")
