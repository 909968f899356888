"""VQ-BeT release bundle, multimodal-Ant folder -> `ant_multimodal` features (`lerobot_quest.envs.ant`).

Files, episode-major as the authors' `AntTrajectoryDataset` reads them: `ob_save.npy` (N, T, 29) robot state,
`goal_save.npy` (N, T, 12) goal corners (8) and reached-goal flags (4), `a_save.npy` (N, T, 8) torques and
`mask_save.npy` (N, T). Together the first two are the authors' 41-d observation; `observation.state` is
ob_save and `observation.environment_state` the reached-goal flags (the constant corners carry nothing).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.convert.inputs import ConvertConfig, check_finite, load_padded_npy
from lerobot_quest.data.writer import Frame, episode_frames, write_dataset
from lerobot_quest.envs.ant import (ANT_ACTION_DIM, ANT_FPS, ANT_OBS41_GOAL_CORNERS, ANT_OBS41_GOALS_REACHED,
                                    ANT_OBS41_STATE, ANT_STATE_DIM, ant_features)

# Widths of the bundle's arrays; goal_save holds the 41-d observation's dims 29:41.
WIDTHS = {"ob_save": ANT_STATE_DIM, "goal_save": ANT_OBS41_GOALS_REACHED.stop - ANT_OBS41_GOAL_CORNERS.start,
          "a_save": ANT_ACTION_DIM}
GOALS_REACHED = slice(ANT_OBS41_GOALS_REACHED.start - ANT_OBS41_GOAL_CORNERS.start,
                      ANT_OBS41_GOALS_REACHED.stop - ANT_OBS41_GOAL_CORNERS.start)
# Dataset feature <- (bundle array, its slice).
SOURCES = {"observation.state": ("ob_save", ANT_OBS41_STATE),
           "observation.environment_state": ("goal_save", GOALS_REACHED), "action": ("a_save", slice(None))}


@dataclass
class AntConvertConfig(ConvertConfig):
    # The bundle's multimodal-Ant folder (`ob_save.npy`, `goal_save.npy`, `a_save.npy`, `mask_save.npy`).
    input: Path = Path("data/vqbet_datasets_for_release/ant")
    # Task string of every episode (the source has none); the default is the `ant_multimodal` env's.
    task: str = "reach all four corners of the arena"


def ant_episodes(arrays: dict[str, np.ndarray], lengths: np.ndarray, cfg: AntConvertConfig) -> Iterator[list[Frame]]:
    folder = Path(cfg.input)
    for episode, length in enumerate(tqdm(lengths, desc="ant demos", unit="demo")):
        columns = {}
        for feature, (name, part) in SOURCES.items():
            columns[feature] = np.asarray(arrays[name][episode, :length, part], dtype=np.float32)
            check_finite(columns[feature], f"{name} (episode {episode})", folder / f"{name}.npy")
        yield episode_frames(columns, cfg.task)


def convert_ant(cfg: AntConvertConfig):
    arrays, lengths = load_padded_npy(Path(cfg.input), WIDTHS, "mask_save", time_major=False)
    return write_dataset(cfg.root, cfg.repo_id, fps=ANT_FPS, features=ant_features(),
                         episodes=ant_episodes(arrays, lengths, cfg), overwrite=cfg.overwrite,
                         sources=[cfg.input], robot_type="ant")
