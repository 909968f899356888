"""Minari / D4RL Franka Kitchen HDF5 (`<dataset>/data/main_data.hdf5`) -> `kitchen` features.

Minari's HDF5 layout: one group `episode_<id>` per episode with `observations/` (a group for Dict spaces:
`observation` (T+1, 59), `achieved_goal/<task>`, `desired_goal/<task>`), `actions` (T, 9), `rewards`,
`terminations`, `truncations` and `infos/`. Observations include the final one, so step t pairs observation t
with action t and the last observation is dropped. `observation.state` = observation[:9] + observation[18:39]
(robot and object qpos, see `lerobot_quest.envs.kitchen`). Task strings as in the relay-kitchen converter: the
`kitchen` env's default task description, or (`--task_from_completions=true`) each demo's completed tasks in order.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.convert.inputs import (ConvertConfig, ConvertInputError, check_finite, check_shape, hdf5_item,
                                               open_hdf5, read_array)
from lerobot_quest.data.convert.kitchen_tasks import kitchen_task
from lerobot_quest.data.writer import Frame, episode_frames, write_dataset
from lerobot_quest.envs.kitchen import (KITCHEN_ACTION_DIM, KITCHEN_FPS, KITCHEN_OBS59_OBJECT_QPOS,
                                        KITCHEN_OBS59_ROBOT_QPOS, KITCHEN_TASKS, kitchen_features)

KITCHEN_OBS_DIM = 59


@dataclass
class MinariKitchenConvertConfig(ConvertConfig):
    # A Minari dataset folder (holding `data/main_data.hdf5`) or the HDF5 file itself.
    input: Path = Path("data/minari/kitchen-mixed-v2")
    # Task string of every episode; the default is the `kitchen` env's with its default (all seven) tasks, so
    # `lerobot-eval --env.type=kitchen` finds the task a learned task embedding was trained on.
    task: str = ", ".join(KITCHEN_TASKS)
    # Instead write each demo's completed tasks, in the order it completed them (for order- or goal-conditioned
    # training; evaluate with `--env.tasks` set to one of those orders).
    task_from_completions: bool = False


def _data_file(path: Path) -> Path:
    return path / "data" / "main_data.hdf5" if path.is_dir() else path


def scan_minari_kitchen(source: Path) -> list[str]:
    """Episode group names in id order, after checking each one's keys, shapes and lengths."""
    with open_hdf5(source, "Minari dataset file") as handle:
        keys = sorted((key for key in handle if re.fullmatch(r"episode_\d+", key)), key=lambda k: int(k.split("_")[1]))
        if not keys:
            raise ConvertInputError(f"{source}: no 'episode_<id>' groups")
        for key in keys:
            observations = hdf5_item(hdf5_item(handle[key], "observations", source, kind="group"), "observation",
                                     source)
            actions = hdf5_item(handle[key], "actions", source)
            check_shape(observations, (None, KITCHEN_OBS_DIM), f"{key}/observations/observation", source)
            check_shape(actions, (None, KITCHEN_ACTION_DIM), f"{key}/actions", source)
            if observations.shape[0] != actions.shape[0] + 1 or actions.shape[0] == 0:
                raise ConvertInputError(
                    f"{source}: '{key}/observations/observation' has {observations.shape[0]} steps and "
                    f"'{key}/actions' {actions.shape[0]}; Minari episodes hold one observation more than actions")
    return keys


def minari_kitchen_episodes(source: Path, keys: list[str], cfg: MinariKitchenConvertConfig) -> Iterator[list[Frame]]:
    with open_hdf5(source, "Minari dataset file") as handle:
        for key in tqdm(keys, desc="minari kitchen episodes", unit="ep"):
            observations = read_array(handle[key]["observations"]["observation"], f"{key}/observations/observation",
                                      source)[:-1]
            state = np.concatenate([observations[:, KITCHEN_OBS59_ROBOT_QPOS],
                                    observations[:, KITCHEN_OBS59_OBJECT_QPOS]], axis=1).astype(np.float32)
            action = read_array(handle[key]["actions"], f"{key}/actions", source).astype(np.float32)
            check_finite(state, f"{key}/observations/observation", source)
            check_finite(action, f"{key}/actions", source)
            task = kitchen_task(state, cfg.task, cfg.task_from_completions)
            yield episode_frames({"observation.state": state, "action": action}, task)


def convert_minari_kitchen(cfg: MinariKitchenConvertConfig):
    source = _data_file(Path(cfg.input))
    keys = scan_minari_kitchen(source)
    return write_dataset(cfg.root, cfg.repo_id, fps=KITCHEN_FPS, features=kitchen_features("state"),
                         episodes=minari_kitchen_episodes(source, keys, cfg), overwrite=cfg.overwrite,
                         sources=[cfg.input], robot_type="franka")
