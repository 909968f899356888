"""`lerobot-quest-generate`: write scripted-expert demonstrations as a LeRobotDataset.

    lerobot-quest-generate --env=metaworld --tasks='[button-press-v3]' --episodes_per_task=50 \
        --root=data/metaworld_button --repo_id=local/metaworld_button
    lerobot-quest-generate --env=maze --episodes_per_task=200 --root=data/maze --repo_id=local/maze
    lerobot-quest-generate --env=metaworld --obs_type=pixels_robot_state ...   # the QueST authors' camera inputs
    lerobot-quest-generate --env=pusht --episodes_per_task=200 --root=data/pusht --repo_id=local/pusht
    lerobot-quest-generate --env=kitchen --episodes_per_task=200 --root=data/kitchen --repo_id=local/kitchen
    lerobot-quest-generate --env=ant_multimodal --episodes_per_task=200 --workers=2 --root=data/ant --repo_id=local/ant
    lerobot-quest-generate --env=libero --suite=libero_spatial --task_ids='[0,1]' --episodes_per_task=20 \
        --root=data/libero_spatial --repo_id=local/libero_spatial
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import draccus
from lerobot.utils.utils import init_logging

from lerobot_quest.data.ant import AntExpert
from lerobot_quest.data.expert import AttemptStore, EpisodeExpert, ExpertReport, attempts_folder, expert_episodes
from lerobot_quest.data.kitchen import KITCHEN_EPISODE_LENGTH, KitchenExpert
from lerobot_quest.data.maze import maze_episodes
from lerobot_quest.data.metaworld import metaworld_episodes
from lerobot_quest.data.pusht import pusht_episodes
from lerobot_quest.data.writer import Frame, check_root, write_dataset
from lerobot_quest.envs.ant import ANT_EPISODE_LENGTH, ANT_FPS, ant_features
from lerobot_quest.envs.common import OBS_TYPES, REWARD_FEATURES, check_obs_type
from lerobot_quest.envs.kitchen import (KITCHEN_DEFAULT_IMAGE_SIZE, KITCHEN_FPS, KITCHEN_OBS_TYPES, KITCHEN_TASKS,
                                        check_tasks, kitchen_features)
from lerobot_quest.envs.maze import MAZE_FPS, maze_features
from lerobot_quest.envs.metaworld import METAWORLD_OBS_TYPES, metaworld_features
from lerobot_quest.envs.pusht import PUSHT_FPS, PUSHT_OBS_TYPES, pusht_features
from lerobot_quest.extras import exits_on_missing_extra

# The simulators with an expert, and the observation types each records.
ENVS = {"metaworld": METAWORLD_OBS_TYPES, "maze": OBS_TYPES, "pusht": PUSHT_OBS_TYPES, "kitchen": KITCHEN_OBS_TYPES,
        "ant_multimodal": OBS_TYPES, "libero": ("pixels_agent_pos",)}


@dataclass(frozen=True)
class EnvDefaults:
    """What --obs_type, --noise, --episode_length, --image_size and --tasks mean when not given."""

    obs_type: str
    noise: float
    episode_length: int
    image_size: int = 128
    tasks: tuple[str, ...] = ()
    score: str = "score"  # what the expert report averages over attempts


ENV_DEFAULTS = {
    "metaworld": EnvDefaults("state", 0.1, 200, tasks=("button-press-v3",)),
    "maze": EnvDefaults("state", 0.1, 200),
    "pusht": EnvDefaults("pixels_agent_pos", 0.05, 300, score="final coverage"),
    "kitchen": EnvDefaults("state", 0.01, KITCHEN_EPISODE_LENGTH, KITCHEN_DEFAULT_IMAGE_SIZE, KITCHEN_TASKS,
                           score="planned tasks completed"),
    "ant_multimodal": EnvDefaults("state", 0.0, ANT_EPISODE_LENGTH, 64, score="goals reached"),
    # noise: lerobot_quest.data.libero.ARM_NOISE; 280 steps: LeRobot's TASK_SUITE_MAX_STEPS of both suites
    "libero": EnvDefaults("pixels_agent_pos", 0.05, 280, score="steps an episode"),
}
LIBERO_DEFAULT_SUITE = "libero_spatial"


@dataclass
class GenerateConfig:
    # Which simulator's expert to record: "metaworld", "maze" (the four-goal point mass, a random order each),
    # "pusht" (gym-pusht through LeRobot's pusht env, a planner on a copy of its physics: lerobot_quest.data.pusht),
    # "kitchen" (FrankaKitchen-v1, scripted IK: 4 of the tasks in a random order each: lerobot_quest.data.kitchen),
    # "ant_multimodal" (the four corners in a random order, model-predictive control: lerobot_quest.data.ant) or
    # "libero" (pick and place through LeRobot's libero env, both cameras + state: lerobot_quest.data.libero).
    env: str = "metaworld"
    # metaworld: the tasks to record (v3 names; default [button-press-v3]). kitchen: the tasks an episode's four
    # are drawn from (default all seven; the env still scores all seven). The maze, PushT and Ant ignore it; libero
    # refuses it (its tasks are --task_ids).
    tasks: list[str] | None = None
    # libero: the suite ("libero_spatial", the default, or "libero_object") and its tasks to record (default all
    # ten), `episodes_per_task` each, in new layouts (never LIBERO's shipped init states, which lerobot-eval plays).
    suite: str | None = None
    task_ids: list[int] | None = None
    # Successful episodes to keep per task (for the maze, PushT, Kitchen and Ant: in all).
    episodes_per_task: int = 50
    # Output folder (must not exist unless overwrite) and the repo id written into the dataset.
    root: Path = Path("data/metaworld")
    repo_id: str = "local/metaworld"
    # Reset seeds derive from it (PushT's start at 10^6 + seed, away from lerobot-eval's seeds).
    seed: int = 0
    # metaworld, maze: std of the Gaussian noise added to expert actions (default 0.1; the QueST protocol uses
    # 0.2). pusht: the fraction of steps replaced by a random perturbation (default 0.05), for recovery diversity.
    # kitchen: std (m) of the jitter on the expert's grasp waypoints (default 0.01). ant_multimodal: none (0; its
    # variety is the planner's sampling). libero: std of the Gaussian noise on the 6 arm action dims (default 0.05;
    # the grasp choice is randomised too).
    noise: float | None = None
    # pusht: what a perturbation step records as its action: "executed" (the random push; the recorded actions
    # replay the episode) or "expert" (what the expert does in that state, DART-style: the recovery states without
    # the random labels; the actions then no longer replay the episode).
    perturbation_labels: str = "executed"
    # Steps before an attempt is abandoned (default 200; pusht 300, LeRobot's pusht episode length; kitchen
    # KITCHEN_EPISODE_LENGTH, see lerobot_quest.data.kitchen; ant_multimodal 1200, the env's; libero 280, what
    # lerobot-eval gives both suites). Evaluate with the same --env.episode_length.
    episode_length: int | None = None
    # metaworld, maze: "state" (default) or "pixels_state" (adds an image_size^2 camera: MetaWorld's corner2, the
    # maze's top-down view); MetaWorld also "pixels_robot_state", the QueST authors' observation: the camera and
    # the hand position + gripper of this and the previous frame (8), no object or goal state (env.obs_type of
    # metaworld_state). pusht: LeRobot's "pixels_agent_pos" (default: the 96x96 camera + agent position, as
    # lerobot/pusht) or "environment_state_agent_pos" (the T's 16 keypoints + agent position). kitchen: "state"
    # (default: the 30 joint positions), "pixels_state" (also the 112x112 camera) or "environment_state_agent_pos"
    # (the 30 split into robot and objects, which LeRobot's diffusion and ACT need). ant_multimodal: "state" or
    # "pixels_state". libero: its env's "pixels_agent_pos" (both cameras and the 8-d state) only.
    obs_type: str | None = None
    # The camera's size with a pixels_* obs_type (default 128; kitchen 112, VQ-BeT's; ant 64; PushT's is the env's
    # 96x96). libero: both cameras'; evaluate with --env.observation_height/width of the same size.
    image_size: int | None = None
    # pixels_*: store the camera as video (decoded frame by frame in training) rather than PNG in the rows.
    video: bool = True
    overwrite: bool = False
    # kitchen, ant_multimodal, libero: processes playing attempts at once (each plans on its own copy of the
    # simulator).
    workers: int = 1
    # kitchen, ant_multimodal, libero: every finished attempt is kept in `<root>.attempts/` until the dataset is
    # written, so a recording that is stopped resumes where it was; true keeps them afterwards too (a longer
    # recording of the same settings reuses them).
    keep_attempts: bool = False


def generate(cfg: GenerateConfig, report: ExpertReport | None = None):
    """Write the dataset and return it; `report` (PushT, Kitchen, Ant) is filled with what the expert achieved over
    all attempts."""
    if cfg.env not in ENVS:
        raise ValueError(f"--env must be one of {tuple(ENVS)}, got {cfg.env!r}")
    defaults = ENV_DEFAULTS[cfg.env]
    obs_type = check_obs_type(cfg.obs_type or defaults.obs_type, ENVS[cfg.env], f"--obs_type of --env={cfg.env}")
    if cfg.episodes_per_task < 1:
        raise ValueError(f"--episodes_per_task must be >= 1, got {cfg.episodes_per_task}")
    if cfg.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    noise = defaults.noise if cfg.noise is None else cfg.noise
    if cfg.env != "pusht" and cfg.perturbation_labels != "executed":
        raise ValueError(f"--perturbation_labels is pusht's (--env={cfg.env} has no perturbation steps)")
    if cfg.env == "ant_multimodal" and noise != 0:
        raise ValueError("--noise is not an ant_multimodal setting: its expert's variety is the planner's sampling")
    if cfg.env == "kitchen" and noise < 0:
        raise ValueError(f"--noise (kitchen: the grasp waypoints' jitter in m) must be >= 0, got {noise}")
    if cfg.env == "libero" and noise < 0:
        raise ValueError(f"--noise (libero: the std of the arm actions' noise) must be >= 0, got {noise}")
    if cfg.env != "libero" and (cfg.suite is not None or cfg.task_ids is not None):
        raise ValueError(f"--suite and --task_ids are libero's (--env={cfg.env} has no LIBERO suite)")
    if cfg.env == "libero" and cfg.tasks is not None:
        raise ValueError("--tasks is not a libero setting: name the suite's tasks by --task_ids")
    episode_length = cfg.episode_length or defaults.episode_length
    image_size = cfg.image_size or defaults.image_size
    tasks = list(cfg.tasks or defaults.tasks)
    report = report if report is not None else ExpertReport()
    report.score = defaults.score
    stores: list[AttemptStore] = []
    if cfg.env == "pusht":
        episodes = pusht_episodes(cfg.episodes_per_task, cfg.seed, noise, episode_length, obs_type, report,
                                  cfg.perturbation_labels)
        fps, features, robot_type = PUSHT_FPS, pusht_features(obs_type, rewards=True), "2d pointer"
    elif cfg.env == "maze":
        episodes = maze_episodes(cfg.episodes_per_task, cfg.seed, noise, episode_length, obs_type, image_size)
        fps, features, robot_type = MAZE_FPS, maze_features(obs_type, image_size), "point_mass"
    elif cfg.env == "metaworld":
        episodes = metaworld_episodes(tasks, cfg.episodes_per_task, cfg.seed, noise, episode_length,
                                      obs_type, image_size)
        fps, features, robot_type = 80, metaworld_features(obs_type, image_size), "sawyer"
    elif cfg.env == "libero":
        from lerobot_quest.data.convert.libero import LIBERO_FPS, libero_features
        from lerobot_quest.data.libero import LiberoExpert, check_task_ids

        suite = cfg.suite or LIBERO_DEFAULT_SUITE
        task_ids = check_task_ids(suite, cfg.task_ids)
        check_root(cfg.root, cfg.overwrite)  # before any attempt is played or stored
        # One store per task (a recording of other task ids reuses the tasks it shares with this one).
        stores = [AttemptStore(attempts_folder(cfg.root) / f"task_{task_id}",
                               {"env": cfg.env, "suite": suite, "task_id": task_id, "episode_length": episode_length,
                                "noise": noise, "image_size": image_size})
                  for task_id in task_ids]
        experts = [functools.partial(LiberoExpert, suite, task_id, image_size, episode_length, noise)
                   for task_id in task_ids]
        episodes = _tasks_in_turn(experts, task_ids, stores, cfg, report, suite)
        features = {**libero_features((image_size, image_size, 3)), **REWARD_FEATURES}
        fps, robot_type = LIBERO_FPS, "panda"
    else:
        if cfg.env == "kitchen":
            try:
                tasks = list(check_tasks(tasks))
            except ValueError as error:
                raise ValueError(f"--tasks: {error}") from None
            make_expert = functools.partial(KitchenExpert, obs_type=obs_type, episode_length=episode_length,
                                            image_size=image_size, tasks=tuple(tasks), jitter=noise)
            fps, features, robot_type = KITCHEN_FPS, kitchen_features(obs_type, image_size), "franka"
        else:
            make_expert = functools.partial(AntExpert, obs_type=obs_type, episode_length=episode_length,
                                            image_size=image_size)
            fps, features, robot_type = ANT_FPS, ant_features(obs_type, image_size), "ant"
        features = {**features, **REWARD_FEATURES}
        check_root(cfg.root, cfg.overwrite)  # before any attempt is played or stored
        # The stored attempts are those of the same reset seeds and these settings (the frames hold the obs type's
        # features).
        settings = {"env": cfg.env, "episode_length": episode_length, "tasks": tasks, "noise": noise,
                    "obs_type": obs_type, "image_size": image_size}
        stores = [AttemptStore(attempts_folder(cfg.root), settings)]
        episodes = expert_episodes(make_expert, cfg.episodes_per_task, cfg.seed, stores[0], report, cfg.workers,
                                   desc=f"{cfg.env} demos")
    dataset = write_dataset(cfg.root, cfg.repo_id, fps=fps, features=features, episodes=episodes,
                            overwrite=cfg.overwrite, robot_type=robot_type, video=cfg.video)
    if stores and not cfg.keep_attempts:
        for store in stores:
            store.remove()
        if cfg.env == "libero":
            attempts_folder(cfg.root).rmdir()  # the per-task stores' folder, empty now
    if report.attempts:
        print(report)
    logging.info("wrote %d episodes (%d frames) to %s", dataset.num_episodes, dataset.num_frames, cfg.root)
    return dataset


def _tasks_in_turn(experts: list[Callable[[], EpisodeExpert]], task_ids: list[int], stores: list[AttemptStore],
                   cfg: GenerateConfig, report: ExpertReport, suite: str) -> Iterator[list[Frame]]:
    """`episodes_per_task` episodes of each task in turn, each task's attempts in its own store; `report` sums
    the tasks' own reports, which are logged as each task ends."""
    for make_expert, task_id, store in zip(experts, task_ids, stores):
        task_report = ExpertReport(score=report.score)
        yield from expert_episodes(make_expert, cfg.episodes_per_task, cfg.seed, store, task_report, cfg.workers,
                                   desc=f"{suite} task {task_id}")
        report.merge(task_report)


@exits_on_missing_extra("lerobot-quest-generate")
def main() -> None:
    init_logging()
    cfg = draccus.parse(GenerateConfig)
    try:
        generate(cfg)
    except (ValueError, FileExistsError) as error:
        raise SystemExit(f"lerobot-quest-generate: {error}") from error


if __name__ == "__main__":
    main()
