"""LIBERO's task strings and files in its release layout, recorded from the real env (`pip install -e ".[libero]"`).

- **Task strings.** LeRobot's `libero` env reports `task.language` of LIBERO's benchmark registry (built from the
  task's file name); the instruction inside a demonstration file (the BDDL `:language`) often differs, and a
  policy trained on it is refused by `lerobot-eval`. `task_languages` is the registry's table.
- **Recording.** No demonstration files ship offline; `record_release_file` drives LeRobot's own `LiberoEnv` and
  writes what LIBERO's `scripts/create_dataset.py` writes, so the converter and the end-to-end test run on the
  real layout. Building the env offline needs `lerobot-quest-libero-setup` once (`envs/libero_setup.py`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lerobot_quest.envs.libero_setup import ensure_libero_config
from lerobot_quest.extras import require

h5py = require("h5py", "libero", "LIBERO")
ensure_libero_config()  # before hf-libero's first import, which otherwise asks on stdin
require("libero.libero", "libero", "LIBERO (hf-libero)")
import robosuite.macros as macros  # noqa: E402
import robosuite.utils.transform_utils as transforms  # noqa: E402
from lerobot.envs.libero import LiberoEnv  # noqa: E402
from libero.libero import benchmark, get_libero_path  # noqa: E402
from libero.libero.envs import bddl_utils  # noqa: E402

LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_90", "libero_10")


def task_languages() -> dict[str, str]:
    """Task name (the BDDL file's stem) -> the language string LeRobot's `libero` env reports, for all suites."""
    suites = benchmark.get_benchmark_dict()
    return {task.name: task.language for suite in LIBERO_SUITES for task in suites[suite]().tasks}


def record_release_file(path: Path, suite: str, task_id: int, episodes: int, steps: int, seed: int = 0,
                        image_size: int = 128) -> Path:
    """Record `episodes` rollouts of `steps` steps of one task into `path`, in the layout of LIBERO's released
    `<task>_demo.hdf5` files (`scripts/create_dataset.py`: cameras in robosuite's orientation, `ee_ori` as
    axis-angle, `problem_info` as LIBERO's BDDL parser gives it, each observation stored after its action as that
    script does). Actions are a smooth seeded random walk: the files exercise the data path, not a skill."""
    task_suite = benchmark.get_benchmark_dict()[suite]()
    task = task_suite.get_task(task_id)
    bddl_file = Path(get_libero_path("bddl_files")) / task.problem_folder / task.bddl_file
    bddl = bddl_file.read_text()
    rng = np.random.default_rng(seed)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as handle:
        data = handle.create_group("data")
        data.attrs["env_name"] = "Libero"
        data.attrs["problem_info"] = json.dumps(bddl_utils.get_problem_info(str(bddl_file)))
        data.attrs["macros_image_convention"] = macros.IMAGE_CONVENTION
        data.attrs["bddl_file_name"] = str(bddl_file)
        data.attrs["bddl_file_content"] = bddl
        for episode in range(episodes):
            env = LiberoEnv(task_suite, task_id, suite, obs_type="pixels_agent_pos", episode_index=episode,
                            observation_height=image_size, observation_width=image_size)
            try:
                env.reset(seed=seed + episode)
                columns: dict[str, list] = {key: [] for key in ("actions", "agentview_rgb", "eye_in_hand_rgb",
                                                                 "ee_pos", "ee_ori", "gripper_states",
                                                                 "joint_states")}
                action = np.zeros(7)
                for _ in range(steps):
                    action[:6] = np.clip(0.8 * action[:6] + rng.normal(0, 0.15, 6), -0.5, 0.5)
                    action[6] = 1.0 if rng.random() < 0.5 else -1.0
                    obs, *_ = env.step(action.astype(np.float32))
                    robot = obs["robot_state"]
                    columns["actions"].append(action.copy())
                    columns["agentview_rgb"].append(obs["pixels"]["image"])
                    columns["eye_in_hand_rgb"].append(obs["pixels"]["image2"])
                    columns["ee_pos"].append(robot["eef"]["pos"])
                    columns["ee_ori"].append(transforms.quat2axisangle(np.array(robot["eef"]["quat"])))
                    columns["gripper_states"].append(robot["gripper"]["qpos"])
                    columns["joint_states"].append(robot["joints"]["pos"])
            finally:
                env.close()
            demo = data.create_group(f"demo_{episode}")
            demo.attrs["num_samples"] = steps
            demo.create_dataset("actions", data=np.stack(columns.pop("actions")))
            obs_group = demo.create_group("obs")
            for key, values in columns.items():
                obs_group.create_dataset(key, data=np.stack(values))
            obs_group.create_dataset("ee_states", data=np.concatenate([obs_group["ee_pos"][()],
                                                                       obs_group["ee_ori"][()]], axis=1))
            dones = np.zeros(steps, dtype=np.uint8)
            dones[-1] = 1
            demo.create_dataset("dones", data=dones)
            demo.create_dataset("rewards", data=dones.copy())
    return path
