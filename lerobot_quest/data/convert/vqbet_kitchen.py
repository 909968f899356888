"""VQ-BeT release bundle, `relay_kitchen/` (Relay Policy Learning demos as packaged by BeT) -> kitchen features.

Files: `observations_seq.npy` (T, N, 60), `actions_seq.npy` (T, N, 9), `existence_mask.npy` (T, N), stored
time-major (the authors' loader swaps the first two axes after loading; pass `--time_major=false` for a copy saved
episode-major (N, T, ...), as Diffusion Policy's kitchen loader reads). `observation.state` is the first 30
observation dims (robot + object qpos, see `lerobot_quest.envs.kitchen`); the other 30 are the goal state the
relay data carries and the env does not observe. The task string is the `kitchen` env's default task description,
or (`--task_from_completions=true`) the tasks each demo completes in order, recomputed from the object state, so
`onehot_goals.pth` is not needed.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.convert.inputs import ConvertConfig, check_finite, load_padded_npy
from lerobot_quest.data.convert.kitchen_tasks import kitchen_task
from lerobot_quest.data.writer import Frame, episode_frames, write_dataset
from lerobot_quest.envs.kitchen import (KITCHEN_ACTION_DIM, KITCHEN_FPS, KITCHEN_STATE_DIM, KITCHEN_TASKS,
                                        kitchen_features)

RELAY_OBS_DIM = 60


@dataclass
class RelayKitchenConvertConfig(ConvertConfig):
    # The bundle's `relay_kitchen` folder.
    input: Path = Path("data/vqbet_datasets_for_release/relay_kitchen")
    # Axis order of the .npy files: (T, N, ...) as released, or (N, T, ...).
    time_major: bool = True
    # Task string of every episode; the default is the `kitchen` env's with its default (all seven) tasks, so
    # `lerobot-eval --env.type=kitchen` finds the task a learned task embedding was trained on.
    task: str = ", ".join(KITCHEN_TASKS)
    # Instead write each demo's completed tasks, in the order it completed them (for order- or goal-conditioned
    # training; evaluate with `--env.tasks` set to one of those orders).
    task_from_completions: bool = False


def relay_kitchen_episodes(arrays: dict[str, np.ndarray], lengths: np.ndarray,
                           cfg: RelayKitchenConvertConfig) -> Iterator[list[Frame]]:
    folder, observations, actions = Path(cfg.input), arrays["observations_seq"], arrays["actions_seq"]
    for episode, length in enumerate(tqdm(lengths, desc="relay-kitchen demos", unit="demo")):
        state = np.asarray(observations[episode, :length, :KITCHEN_STATE_DIM], dtype=np.float32)
        action = np.asarray(actions[episode, :length], dtype=np.float32)
        check_finite(state, f"observations_seq (episode {episode})", folder / "observations_seq.npy")
        check_finite(action, f"actions_seq (episode {episode})", folder / "actions_seq.npy")
        task = kitchen_task(state, cfg.task, cfg.task_from_completions)
        yield episode_frames({"observation.state": state, "action": action}, task)


def convert_relay_kitchen(cfg: RelayKitchenConvertConfig):
    arrays, lengths = load_padded_npy(Path(cfg.input), {"observations_seq": RELAY_OBS_DIM,
                                                         "actions_seq": KITCHEN_ACTION_DIM},
                                      "existence_mask", cfg.time_major)
    return write_dataset(cfg.root, cfg.repo_id, fps=KITCHEN_FPS, features=kitchen_features("state"),
                         episodes=relay_kitchen_episodes(arrays, lengths, cfg),
                         overwrite=cfg.overwrite, sources=[cfg.input], robot_type="franka")
