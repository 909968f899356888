"""Franka Kitchen for `lerobot-train` / `lerobot-eval` (`--env.type=kitchen`): gymnasium-robotics' FrankaKitchen-v1.

Dataset / observation layout (what the converters write and this env returns):

- `observation.state` float32 (30,) = [9 robot joint qpos | 21 object qpos]. This is relay-kitchen/BeT
  `observations_seq.npy[..., :30]`, and Minari/D4RL kitchen `observation[:9]` + `observation[18:39]` (the 59-d
  FrankaKitchen-v1 observation is [9 robot qpos | 9 robot qvel | 21 object qpos | 20 object qvel]). Indices
  9.. are the object joints in the order of `KITCHEN_OBJECT_NAMES`, so gymnasium-robotics' `OBS_ELEMENT_INDICES`
  (which entries each task is judged on) index this vector.
- `action` float32 (9,): joint velocity targets of the 7 arm joints and the 2 fingers, in [-1, 1].
- `observation.image` uint8 (H, W, 3), only with `obs_type=pixels_state`.
- With `obs_type=environment_state_agent_pos` (named as LeRobot's PushT names its state setting) the same 30
  numbers come split: `observation.state` (9,) the robot joints, `observation.environment_state` (21,) the object
  joints. LeRobot's diffusion and ACT refuse inputs with neither a camera nor an environment state, so this is
  the layout they can train on from the state alone.

The control period is 0.08 s (12.5 Hz, frame_skip 40 x 2 ms). LeRobotDataset stores fps as an int, so datasets
say `KITCHEN_FPS` = 12 (FrankaKitchen-v1's own `render_fps`); the policies index frames, not seconds, so the
rounding changes nothing but the timestamps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.configs.types import PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_quest.envs.arena import fast_render_settings
from lerobot_quest.envs.common import (FEATURES_MAP, OBS_TYPES, check_obs_type, clipped_action, env_policy_features,
                                       image_feature, make_vector_env)
from lerobot_quest.envs.multigoal import GoalProgress
from lerobot_quest.extras import require

KITCHEN_FPS = 12
KITCHEN_ROBOT_NAMES = [f"panda0_joint{i}" for i in range(1, 8)] + ["r_gripper_finger_joint", "l_gripper_finger_joint"]
KITCHEN_OBJECT_NAMES = [
    "knob_joint_1", "bottom_right_burner", "knob_joint_2", "bottom_left_burner", "knob_joint_3", "top_right_burner",
    "knob_joint_4", "top_left_burner", "light_switch", "light_joint", "slide_cabinet", "left_hinge_cabinet",
    "right_hinge_cabinet", "microwave", "kettle_x", "kettle_y", "kettle_z", "kettle_qw", "kettle_qx", "kettle_qy",
    "kettle_qz",
]
KITCHEN_STATE_NAMES = KITCHEN_ROBOT_NAMES + KITCHEN_OBJECT_NAMES
KITCHEN_STATE_DIM = len(KITCHEN_STATE_NAMES)  # 30
KITCHEN_ACTION_DIM = 9
# Slices of FrankaKitchen-v1's 59-d `observation` (and D4RL/Minari's) that make up `observation.state`.
KITCHEN_OBS59_ROBOT_QPOS = slice(0, 9)
KITCHEN_OBS59_OBJECT_QPOS = slice(18, 39)
# All seven tasks, and the four of the BeT / VQ-BeT relay-kitchen demonstrations (each demo does 4 of the 7).
KITCHEN_TASKS = ("microwave", "kettle", "light switch", "slide cabinet", "hinge cabinet", "top burner",
                 "bottom burner")
KITCHEN_DEFAULT_IMAGE_SIZE = 112  # VQ-BeT's image-kitchen resolution
KITCHEN_SPLIT_STATE = "environment_state_agent_pos"  # robot joints as the state, object joints as the env state
KITCHEN_OBS_TYPES = (*OBS_TYPES, KITCHEN_SPLIT_STATE)
KITCHEN_ROBOT_DIM = len(KITCHEN_ROBOT_NAMES)  # 9
DEFAULT_EPISODE_LENGTH = 280  # FrankaKitchen-v1's and VQ-BeT's limit


def kitchen_task_description(tasks: Sequence[str] = KITCHEN_TASKS) -> str:
    """The task string the env reports for `tasks` (and that kitchen datasets should store, so the two match)."""
    return ", ".join(tasks)


def kitchen_features(obs_type: str = "state", image_size: int = KITCHEN_DEFAULT_IMAGE_SIZE) -> dict:
    """LeRobotDataset features of a kitchen dataset (`obs_type` one of `KITCHEN_OBS_TYPES`)."""
    check_obs_type(obs_type, KITCHEN_OBS_TYPES)
    features = {
        "observation.state": {"dtype": "float32", "shape": (KITCHEN_STATE_DIM,), "names": KITCHEN_STATE_NAMES},
        "action": {"dtype": "float32", "shape": (KITCHEN_ACTION_DIM,), "names": KITCHEN_ROBOT_NAMES},
    }
    if obs_type == KITCHEN_SPLIT_STATE:
        features["observation.state"] = {"dtype": "float32", "shape": (KITCHEN_ROBOT_DIM,),
                                         "names": KITCHEN_ROBOT_NAMES}
        features["observation.environment_state"] = {"dtype": "float32", "shape": (len(KITCHEN_OBJECT_NAMES),),
                                                     "names": KITCHEN_OBJECT_NAMES}
    if obs_type == "pixels_state":
        features["observation.image"] = image_feature(image_size, image_size)
    return features


class KitchenStateEnv(gym.Env):
    """FrankaKitchen-v1 with the 30-d state above; reward = tasks newly completed this step, in any order."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": KITCHEN_FPS}

    def __init__(self, tasks: Sequence[str] = KITCHEN_TASKS, obs_type: str = "state",
                 episode_length: int = DEFAULT_EPISODE_LENGTH, image_size: int = KITCHEN_DEFAULT_IMAGE_SIZE):
        super().__init__()
        check_obs_type(obs_type, KITCHEN_OBS_TYPES)
        self.tasks = check_tasks(tasks)
        self.obs_type = obs_type
        self.task_description = kitchen_task_description(self.tasks)
        self._max_episode_steps = episode_length
        require("gymnasium_robotics", "kitchen", "Franka Kitchen (gymnasium-robotics)")
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

        self._env = KitchenEnv(tasks_to_complete=list(self.tasks), render_mode="rgb_array", width=image_size,
                               height=image_size)
        fast_render_settings(self._env.model)
        self.progress = GoalProgress(len(self.tasks))
        self._steps = 0
        spaces_dict = {"agent_pos": spaces.Box(-np.inf, np.inf, (KITCHEN_STATE_DIM,), np.float64)}
        if obs_type == KITCHEN_SPLIT_STATE:
            spaces_dict = {"agent_pos": spaces.Box(-np.inf, np.inf, (KITCHEN_ROBOT_DIM,), np.float64),
                           "environment_state": spaces.Box(-np.inf, np.inf, (len(KITCHEN_OBJECT_NAMES),), np.float64)}
        if obs_type == "pixels_state":
            spaces_dict["pixels"] = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = spaces.Dict(spaces_dict)
        self.action_space = spaces.Box(-1.0, 1.0, (KITCHEN_ACTION_DIM,), np.float32)

    def _observation(self, raw: dict) -> dict[str, np.ndarray]:
        obs59 = raw["observation"]
        obs = {"agent_pos": np.concatenate([obs59[KITCHEN_OBS59_ROBOT_QPOS], obs59[KITCHEN_OBS59_OBJECT_QPOS]])}
        if self.obs_type == KITCHEN_SPLIT_STATE:
            obs = {"agent_pos": obs59[KITCHEN_OBS59_ROBOT_QPOS], "environment_state": obs59[KITCHEN_OBS59_OBJECT_QPOS]}
        if self.obs_type == "pixels_state":
            obs["pixels"] = self.render()
        return obs

    def _info(self) -> dict[str, Any]:
        return {**self.progress.info(), "tasks_completed": [self.tasks[i] for i in self.progress.order]}

    def render(self) -> np.ndarray:
        return self._env.render()

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        raw, _ = self._env.reset(seed=seed)
        self.progress.reset()
        self._steps = 0
        return self._observation(raw), self._info()

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        action = clipped_action("kitchen", action, 1.0)
        raw, _, _, _, info = self._env.step(action)
        self._steps += 1
        reward = float(self.progress.mark(self.tasks.index(task) for task in info["step_task_completions"]))
        terminated = self.progress.complete
        truncated = self._steps >= self._max_episode_steps and not terminated
        return self._observation(raw), reward, terminated, truncated, self._info()

    def set_joint_positions(self, qpos: np.ndarray) -> None:
        """Set the 30 joint positions (robot + objects) directly, e.g. to put a task's object at its goal."""
        self._env.robot_env.set_state(np.asarray(qpos, dtype=np.float64), self._env.data.qvel.copy())

    def close(self) -> None:
        self._env.close()


def joint_positions(state: np.ndarray, environment_state: np.ndarray | None = None) -> np.ndarray:
    """The 30 joint positions (robot | objects) of an observation or of frames (..., 30), whichever layout
    recorded them: `environment_state_agent_pos` splits them into the state and the environment state."""
    return state if environment_state is None else np.concatenate([state, environment_state], axis=-1)


def task_distances(states: np.ndarray, tasks: Sequence[str] = KITCHEN_TASKS) -> np.ndarray:
    """(T, 30) observed states -> (T, len(tasks)): each task's distance to its goal as a fraction of the env's
    completion threshold (< 1: complete), by FrankaKitchen-v1's own criterion (`OBS_ELEMENT_INDICES` of the
    state, `OBS_ELEMENT_GOALS`, `BONUS_THRESH`). Observed states carry the env's observation noise (at most
    5e-5 on the objects), so a distance within that of 1 may judge otherwise than the env did."""
    require("gymnasium_robotics", "kitchen", "Franka Kitchen (gymnasium-robotics)")
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import BONUS_THRESH, OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    states = np.asarray(states, dtype=np.float64)
    return np.stack([np.linalg.norm(states[:, OBS_ELEMENT_INDICES[task]] - OBS_ELEMENT_GOALS[task], axis=1)
                     for task in check_tasks(tasks)], axis=1) / BONUS_THRESH


def check_tasks(tasks: Sequence[str]) -> tuple[str, ...]:
    """The requested kitchen tasks, validated (a non-empty subset of `KITCHEN_TASKS`, no repeats)."""
    tasks = tuple(tasks)
    unknown = [t for t in tasks if t not in KITCHEN_TASKS]
    if not tasks or unknown or len(set(tasks)) != len(tasks):
        raise ValueError(f"env.tasks must be distinct names from {list(KITCHEN_TASKS)}, got {list(tasks)}")
    return tasks


@EnvConfig.register_subclass("kitchen")
@dataclass
class KitchenEnvConfig(EnvConfig):
    task: str = "franka_kitchen"
    # Tasks the episode asks for, in any order (VQ-BeT evaluates on all seven; its demos each complete four).
    tasks: list[str] = field(default_factory=lambda: list(KITCHEN_TASKS))
    fps: int = KITCHEN_FPS
    # Steps (0.08 s each) before an episode is cut off.
    episode_length: int = DEFAULT_EPISODE_LENGTH
    # "state": the 30-d joint positions; "pixels_state": also a camera image (shadows and reflections off);
    # "environment_state_agent_pos": the same 30 split into the robot's 9 (state) and the objects' 21 (env state).
    obs_type: str = "state"
    # Size of the rendered frames (eval videos, and the camera with obs_type: pixels_state).
    image_size: int = KITCHEN_DEFAULT_IMAGE_SIZE
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: dict(FEATURES_MAP))

    def __post_init__(self) -> None:
        check_tasks(self.tasks)
        split = self.obs_type == KITCHEN_SPLIT_STATE
        self.features = env_policy_features(KITCHEN_ACTION_DIM, KITCHEN_ROBOT_DIM if split else KITCHEN_STATE_DIM,
                                            len(KITCHEN_OBJECT_NAMES) if split else 0, self.obs_type,
                                            self.image_size, KITCHEN_OBS_TYPES)

    @property
    def gym_kwargs(self) -> dict:
        return {"tasks": list(self.tasks), "obs_type": self.obs_type, "episode_length": self.episode_length,
                "image_size": self.image_size}

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        return {"kitchen": {0: make_vector_env(lambda: KitchenStateEnv(**self.gym_kwargs), n_envs, use_async_envs)}}
