"""`lerobot-quest-generate`: write scripted-expert demonstrations as a LeRobotDataset.

    lerobot-quest-generate --env=metaworld --tasks='[button-press-v3]' --episodes_per_task=50 \
        --root=data/metaworld_button --repo_id=local/metaworld_button
    lerobot-quest-generate --env=maze --episodes_per_task=200 --root=data/maze --repo_id=local/maze
    lerobot-quest-generate --env=metaworld --obs_type=pixels_robot_state ...   # the QueST authors' camera inputs
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import draccus
from lerobot.utils.utils import init_logging

from lerobot_quest.data.maze import maze_episodes
from lerobot_quest.data.metaworld import metaworld_episodes
from lerobot_quest.data.writer import write_dataset
from lerobot_quest.envs.common import OBS_TYPES, check_obs_type
from lerobot_quest.envs.maze import MAZE_FPS, maze_features
from lerobot_quest.envs.metaworld import METAWORLD_OBS_TYPES, metaworld_features

# The simulators with an expert, and the observation types each records.
ENVS = {"metaworld": METAWORLD_OBS_TYPES, "maze": OBS_TYPES}


@dataclass
class GenerateConfig:
    # Which simulator's expert to record: "metaworld" or "maze" (the four-goal point mass, a random order each).
    env: str = "metaworld"
    # Tasks to record (MetaWorld v3 names, e.g. button-press-v3); the maze has one task and ignores this.
    tasks: list[str] = field(default_factory=lambda: ["button-press-v3"])
    # Successful episodes to keep per task (for the maze: in all).
    episodes_per_task: int = 50
    # Output folder (must not exist unless overwrite) and the repo id written into the dataset.
    root: Path = Path("data/metaworld")
    repo_id: str = "local/metaworld"
    seed: int = 0
    # Std of the Gaussian noise added to expert actions (the QueST protocol uses 0.2).
    noise: float = 0.1
    # Steps before an attempt is abandoned.
    episode_length: int = 200
    # "state" or "pixels_state" (adds an image_size^2 camera: MetaWorld's corner2, the maze's top-down view);
    # MetaWorld also "pixels_robot_state", the QueST authors' observation: the camera and the hand position +
    # gripper of this and the previous frame (8), no object or goal state (env.obs_type of metaworld_state).
    obs_type: str = "state"
    image_size: int = 128
    # pixels_*: store the camera as video (decoded frame by frame in training) rather than PNG in the rows.
    video: bool = True
    overwrite: bool = False


def generate(cfg: GenerateConfig):
    if cfg.env not in ENVS:
        raise ValueError(f"--env must be one of {tuple(ENVS)}, got {cfg.env!r}")
    check_obs_type(cfg.obs_type, ENVS[cfg.env], f"--obs_type of --env={cfg.env}")
    if cfg.episodes_per_task < 1:
        raise ValueError(f"--episodes_per_task must be >= 1, got {cfg.episodes_per_task}")
    if cfg.env == "maze":
        episodes = maze_episodes(cfg.episodes_per_task, cfg.seed, cfg.noise, cfg.episode_length, cfg.obs_type,
                                 cfg.image_size)
        fps, features, robot_type = MAZE_FPS, maze_features(cfg.obs_type, cfg.image_size), "point_mass"
    else:
        episodes = metaworld_episodes(cfg.tasks, cfg.episodes_per_task, cfg.seed, cfg.noise, cfg.episode_length,
                                      cfg.obs_type, cfg.image_size)
        fps, features, robot_type = 80, metaworld_features(cfg.obs_type, cfg.image_size), "sawyer"
    dataset = write_dataset(cfg.root, cfg.repo_id, fps=fps, features=features, episodes=episodes,
                            overwrite=cfg.overwrite, robot_type=robot_type, video=cfg.video)
    logging.info("wrote %d episodes (%d frames) to %s", dataset.num_episodes, dataset.num_frames, cfg.root)
    return dataset


def main() -> None:
    init_logging()
    cfg = draccus.parse(GenerateConfig)
    try:
        generate(cfg)
    except (ValueError, FileExistsError) as error:
        raise SystemExit(f"lerobot-quest-generate: {error}") from error


if __name__ == "__main__":
    main()
