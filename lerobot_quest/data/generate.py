"""`lerobot-quest-generate`: write scripted-expert demonstrations as a LeRobotDataset.

    lerobot-quest-generate --env=metaworld --tasks='[button-press-v3]' --episodes_per_task=50 \
        --root=data/metaworld_button --repo_id=local/metaworld_button
    lerobot-quest-generate --env=maze --episodes_per_task=200 --root=data/maze --repo_id=local/maze
    lerobot-quest-generate --env=metaworld --obs_type=pixels_robot_state ...   # the QueST authors' camera inputs
    lerobot-quest-generate --env=pusht --episodes_per_task=200 --root=data/pusht --repo_id=local/pusht
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import draccus
from lerobot.utils.utils import init_logging

from lerobot_quest.data.maze import maze_episodes
from lerobot_quest.data.metaworld import metaworld_episodes
from lerobot_quest.data.pusht import ExpertReport, pusht_episodes
from lerobot_quest.data.writer import write_dataset
from lerobot_quest.envs.common import OBS_TYPES, check_obs_type
from lerobot_quest.envs.maze import MAZE_FPS, maze_features
from lerobot_quest.envs.metaworld import METAWORLD_OBS_TYPES, metaworld_features
from lerobot_quest.envs.pusht import PUSHT_FPS, PUSHT_OBS_TYPES, pusht_features

# The simulators with an expert, and the observation types each records.
ENVS = {"metaworld": METAWORLD_OBS_TYPES, "maze": OBS_TYPES, "pusht": PUSHT_OBS_TYPES}
# What --obs_type, --noise and --episode_length mean when not given, per env.
ENV_DEFAULTS = {"metaworld": ("state", 0.1, 200), "maze": ("state", 0.1, 200), "pusht": ("pixels_agent_pos", 0.05, 300)}


@dataclass
class GenerateConfig:
    # Which simulator's expert to record: "metaworld", "maze" (the four-goal point mass, a random order each) or
    # "pusht" (gym-pusht through LeRobot's pusht env, a planner on a copy of its physics: lerobot_quest.data.pusht).
    env: str = "metaworld"
    # Tasks to record (MetaWorld v3 names, e.g. button-press-v3); the maze and PushT have one task and ignore this.
    tasks: list[str] = field(default_factory=lambda: ["button-press-v3"])
    # Successful episodes to keep per task (for the maze and PushT: in all).
    episodes_per_task: int = 50
    # Output folder (must not exist unless overwrite) and the repo id written into the dataset.
    root: Path = Path("data/metaworld")
    repo_id: str = "local/metaworld"
    # Reset seeds derive from it (PushT's start at 10^6 + seed, away from lerobot-eval's seeds).
    seed: int = 0
    # metaworld, maze: std of the Gaussian noise added to expert actions (default 0.1; the QueST protocol uses
    # 0.2). pusht: the fraction of steps replaced by a random perturbation (default 0.05), for recovery diversity.
    noise: float | None = None
    # pusht: what a perturbation step records as its action: "executed" (the random push; the recorded actions
    # replay the episode) or "expert" (what the expert does in that state, DART-style: the recovery states without
    # the random labels; the actions then no longer replay the episode).
    perturbation_labels: str = "executed"
    # Steps before an attempt is abandoned (default 200; pusht 300, LeRobot's pusht episode length).
    episode_length: int | None = None
    # metaworld, maze: "state" (default) or "pixels_state" (adds an image_size^2 camera: MetaWorld's corner2, the
    # maze's top-down view); MetaWorld also "pixels_robot_state", the QueST authors' observation: the camera and
    # the hand position + gripper of this and the previous frame (8), no object or goal state (env.obs_type of
    # metaworld_state). pusht: LeRobot's "pixels_agent_pos" (default: the 96x96 camera + agent position, as
    # lerobot/pusht) or "environment_state_agent_pos" (the T's 16 keypoints + agent position).
    obs_type: str | None = None
    # metaworld, maze: the camera's size (PushT's is the env's 96x96).
    image_size: int = 128
    # pixels_*: store the camera as video (decoded frame by frame in training) rather than PNG in the rows.
    video: bool = True
    overwrite: bool = False


def generate(cfg: GenerateConfig, report: ExpertReport | None = None):
    """Write the dataset and return it; `report` (PushT) is filled with the expert's success over all attempts."""
    if cfg.env not in ENVS:
        raise ValueError(f"--env must be one of {tuple(ENVS)}, got {cfg.env!r}")
    default_obs_type, default_noise, default_length = ENV_DEFAULTS[cfg.env]
    obs_type = check_obs_type(cfg.obs_type or default_obs_type, ENVS[cfg.env], f"--obs_type of --env={cfg.env}")
    if cfg.episodes_per_task < 1:
        raise ValueError(f"--episodes_per_task must be >= 1, got {cfg.episodes_per_task}")
    noise = default_noise if cfg.noise is None else cfg.noise
    if cfg.env != "pusht" and cfg.perturbation_labels != "executed":
        raise ValueError(f"--perturbation_labels is pusht's (--env={cfg.env} adds Gaussian noise to every action)")
    episode_length = cfg.episode_length or default_length
    if cfg.env == "pusht":
        report = report if report is not None else ExpertReport()
        episodes = pusht_episodes(cfg.episodes_per_task, cfg.seed, noise, episode_length, obs_type, report,
                                  cfg.perturbation_labels)
        fps, features, robot_type = PUSHT_FPS, pusht_features(obs_type, rewards=True), "2d pointer"
    elif cfg.env == "maze":
        episodes = maze_episodes(cfg.episodes_per_task, cfg.seed, noise, episode_length, obs_type, cfg.image_size)
        fps, features, robot_type = MAZE_FPS, maze_features(obs_type, cfg.image_size), "point_mass"
    else:
        episodes = metaworld_episodes(cfg.tasks, cfg.episodes_per_task, cfg.seed, noise, episode_length,
                                      obs_type, cfg.image_size)
        fps, features, robot_type = 80, metaworld_features(obs_type, cfg.image_size), "sawyer"
    dataset = write_dataset(cfg.root, cfg.repo_id, fps=fps, features=features, episodes=episodes,
                            overwrite=cfg.overwrite, robot_type=robot_type, video=cfg.video)
    if cfg.env == "pusht":
        print(report)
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
