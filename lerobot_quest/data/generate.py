"""`lerobot-quest-generate`: write scripted-expert demonstrations as a LeRobotDataset.

    lerobot-quest-generate --env=metaworld --tasks='[button-press-v3]' --episodes_per_task=50 \
        --root=data/metaworld_button --repo_id=local/metaworld_button
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import draccus
from lerobot.utils.utils import init_logging

from lerobot_quest.data.metaworld import metaworld_episodes, metaworld_features
from lerobot_quest.data.writer import write_dataset

ENVS = ("metaworld",)


@dataclass
class GenerateConfig:
    # Which simulator's expert to record.
    env: str = "metaworld"
    # Tasks to record (MetaWorld v3 names, e.g. button-press-v3).
    tasks: list[str] = field(default_factory=lambda: ["button-press-v3"])
    # Successful episodes to keep per task.
    episodes_per_task: int = 50
    # Output folder (must not exist unless overwrite) and the repo id written into the dataset.
    root: Path = Path("data/metaworld")
    repo_id: str = "local/metaworld"
    seed: int = 0
    # Std of the Gaussian noise added to expert actions (the QueST protocol uses 0.2).
    noise: float = 0.1
    # Steps before an attempt is abandoned.
    episode_length: int = 200
    # "state" or "pixels_state" (adds a 128x128 corner2 camera).
    obs_type: str = "state"
    image_size: int = 128
    overwrite: bool = False


def generate(cfg: GenerateConfig):
    if cfg.env not in ENVS:
        raise ValueError(f"--env must be one of {ENVS}, got {cfg.env!r}")
    if cfg.episodes_per_task < 1:
        raise ValueError(f"--episodes_per_task must be >= 1, got {cfg.episodes_per_task}")
    episodes = metaworld_episodes(cfg.tasks, cfg.episodes_per_task, cfg.seed, cfg.noise, cfg.episode_length,
                                  cfg.obs_type, cfg.image_size)
    dataset = write_dataset(cfg.root, cfg.repo_id, fps=80, features=metaworld_features(cfg.obs_type, cfg.image_size),
                            episodes=episodes, overwrite=cfg.overwrite, robot_type="sawyer")
    logging.info("wrote %d episodes (%d frames) to %s", dataset.num_episodes, dataset.num_frames, cfg.root)
    return dataset


def main() -> None:
    init_logging()
    generate(draccus.parse(GenerateConfig))


if __name__ == "__main__":
    main()
