"""State-based MetaWorld for `lerobot-train` / `lerobot-eval` (`--env.type=metaworld_state`).

LeRobot's own `metaworld` env renders 480x480 pixels on every step, which is slow on a CPU. This one
returns MetaWorld's 39-d state (`environment_state`) and the hand position + gripper (`agent_pos`), with
pixels from the `corner2` camera optional, and offers the task's scripted expert for demonstrations.
`obs_type="pixels_robot_state"` is the QueST authors' MetaWorld observation instead: the camera and the hand
position + gripper of this and the previous frame, no object or goal state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.configs.types import PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_quest.envs.common import (FEATURES_MAP, OBS_TYPES, check_obs_type, clipped_action, env_policy_features,
                                       has_camera, image_feature, make_vector_env)
from lerobot_quest.extras import require

STATE_DIM, AGENT_POS_DIM, ACTION_DIM = 39, 4, 4
# The QueST authors' observation (quest/utils/metaworld_utils.py, MetaWorldWrapper.make_obs, and
# config/task/metaworld_base.yaml): the corner2 camera and `robot_states` = MetaWorld's state[:4] (hand position,
# gripper opening) and state[18:22] (the same of the previous frame, which MetaWorld's reset sets to the current
# one), nothing of the objects or the goal.
AUTHORS_OBS_TYPE = "pixels_robot_state"
METAWORLD_OBS_TYPES = (*OBS_TYPES, AUTHORS_OBS_TYPE)
ROBOT_STATE_INDEX = (0, 1, 2, 3, 18, 19, 20, 21)
HAND_NAMES = ["hand_x", "hand_y", "hand_z", "gripper"]
# Where the authors (and LeRobot's own metaworld env) put the corner2 camera: nearer the table than MetaWorld's
# xml (1.3, -0.2, 1.1), same orientation. Used with `pixels_robot_state` only.
AUTHORS_CORNER2_POS = (0.75, 0.075, 0.7)


def state_dims(obs_type: str) -> tuple[int, int]:
    """(agent_pos, environment_state) sizes of a MetaWorld obs type; 0: no environment_state."""
    if check_obs_type(obs_type, METAWORLD_OBS_TYPES) == AUTHORS_OBS_TYPE:
        return len(ROBOT_STATE_INDEX), 0
    return AGENT_POS_DIM, STATE_DIM


def task_description(task: str) -> str:
    """The natural-language description LeRobot's MetaWorld env reports (and datasets store) for a task."""
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    return TASK_DESCRIPTIONS.get(task, task)


def expert_policy(task: str):
    """MetaWorld's scripted expert for `task` (`get_action(state) -> action`)."""
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING

    if task not in TASK_POLICY_MAPPING:
        raise ValueError(f"no scripted MetaWorld expert for task {task!r}")
    return TASK_POLICY_MAPPING[task]()


def metaworld_features(obs_type: str, image_size: int) -> dict:
    """LeRobotDataset features of MetaWorld recordings: the env's observations for `obs_type` (one of
    METAWORLD_OBS_TYPES), so a policy trained on them is evaluated with `--env.obs_type` the same."""
    if check_obs_type(obs_type, METAWORLD_OBS_TYPES) == AUTHORS_OBS_TYPE:
        features = {"observation.state": {"dtype": "float32", "shape": (len(ROBOT_STATE_INDEX),),
                                          "names": HAND_NAMES + [f"prev_{name}" for name in HAND_NAMES]}}
    else:
        features = {
            "observation.state": {"dtype": "float32", "shape": (AGENT_POS_DIM,), "names": HAND_NAMES},
            "observation.environment_state": {"dtype": "float32", "shape": (STATE_DIM,), "names": None},
        }
    features["action"] = {"dtype": "float32", "shape": (ACTION_DIM,), "names": ["dx", "dy", "dz", "grip"]}
    if has_camera(obs_type):
        features["observation.image"] = image_feature(image_size, image_size)
    return features


class MetaWorldStateEnv(gym.Env):
    """One MetaWorld task; object and goal positions are drawn from the reset seed."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(self, task: str, obs_type: str = "state", episode_length: int = 200, image_size: int = 128,
                 camera_name: str = "corner2"):
        super().__init__()
        agent_pos_dim, env_state_dim = state_dims(obs_type)
        ALL_V3_ENVIRONMENTS = require("metaworld.env_dict", "metaworld", "MetaWorld").ALL_V3_ENVIRONMENTS  # noqa: N806

        if task not in ALL_V3_ENVIRONMENTS:
            raise ValueError(f"env.task: unknown MetaWorld task {task!r} (e.g. {sorted(ALL_V3_ENVIRONMENTS)[:3]})")
        self.task = task
        self.task_description = task_description(task)
        self.obs_type = obs_type
        self.image_size = image_size
        self.camera_name = camera_name
        self._max_episode_steps = episode_length
        self._env = None  # built on first use (see `_ensure_env`)
        self._steps = 0
        spaces_dict = {"agent_pos": spaces.Box(-np.inf, np.inf, (agent_pos_dim,), np.float64)}
        if env_state_dim:
            spaces_dict["environment_state"] = spaces.Box(-np.inf, np.inf, (env_state_dim,), np.float64)
        if has_camera(obs_type):
            spaces_dict["pixels"] = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = spaces.Dict(spaces_dict)
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    def _ensure_env(self) -> gym.Env:
        """MetaWorld's env for the task, built on first use: an evaluation over many tasks creates every task's envs
        up front and steps them one task at a time, so only the task being evaluated holds MuJoCo's memory (as
        LeRobot's own MetaWorld env does; 45 tasks x 10 eager envs held ~10 GB)."""
        if self._env is None:
            import metaworld

            benchmark = metaworld.MT1(self.task, seed=0)
            env = benchmark.train_classes[self.task](render_mode="rgb_array", camera_name=self.camera_name,
                                                     width=self.image_size, height=self.image_size)
            env.set_task(benchmark.train_tasks[0])
            env._freeze_rand_vec = False  # new object/goal positions on every reset ...
            env.seeded_rand_vec = True  # ... drawn from the reset seed
            env.model.vis.quality.shadowsize = 0  # shadows dominate software-GL render time (videos too)
            if self.obs_type == AUTHORS_OBS_TYPE and self.camera_name == "corner2":
                env.model.cam_pos[env.model.camera("corner2").id] = AUTHORS_CORNER2_POS
            self._env = env
        return self._env

    def _observation(self, state: np.ndarray) -> dict[str, np.ndarray]:
        if self.obs_type == AUTHORS_OBS_TYPE:
            obs = {"agent_pos": state[list(ROBOT_STATE_INDEX)].astype(np.float64)}
        else:
            obs = {"agent_pos": state[:AGENT_POS_DIM].astype(np.float64),
                   "environment_state": state.astype(np.float64)}
        if has_camera(self.obs_type):
            obs["pixels"] = self.render()
        return obs

    def render(self) -> np.ndarray:
        image = self._ensure_env().render()
        return np.ascontiguousarray(np.flip(image, (0, 1)) if self.camera_name == "corner2" else image)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        env = self._ensure_env()
        if seed is not None:
            env.seed(seed)
        state, _ = env.reset(seed=seed)
        self._state = state
        self._steps = 0
        return self._observation(state), {"is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        action = clipped_action("metaworld_state", action, 1.0, np.float32)
        state, reward, _, _, info = self._ensure_env().step(action)
        self._state = state
        self._steps += 1
        success = bool(info.get("success", 0.0))
        truncated = self._steps >= self._max_episode_steps and not success
        return self._observation(state), float(reward), success, truncated, {"is_success": success,
                                                                              "task": self.task}

    @property
    def state(self) -> np.ndarray:
        """The raw 39-d MetaWorld state the scripted expert reads."""
        return self._state

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


@EnvConfig.register_subclass("metaworld_state")
@dataclass
class MetaWorldStateEnvConfig(EnvConfig):
    # One task or a comma-separated list (each becomes its own eval task), e.g. "button-press-v3,reach-v3".
    task: str = "button-press-v3"
    fps: int = 80
    # Steps before an episode is cut off (MetaWorld's own limit is 500).
    episode_length: int = 200
    # "state": agent_pos (hand position + gripper, 4) + environment_state (MetaWorld's 39-d state);
    # "pixels_state": also a corner2 camera image; "pixels_robot_state": the QueST authors' observation, the camera
    # (corner2 moved where they put it) + agent_pos of 8 (hand position + gripper of this and the previous frame),
    # no environment_state.
    obs_type: str = "state"
    image_size: int = 128
    camera_name: str = "corner2"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: dict(FEATURES_MAP))

    def __post_init__(self) -> None:
        self.features = env_policy_features(ACTION_DIM, *state_dims(self.obs_type), self.obs_type, self.image_size,
                                            METAWORLD_OBS_TYPES)

    @property
    def tasks(self) -> list[str]:
        tasks = [t.strip() for t in (self.task or "").split(",") if t.strip()]
        if not tasks:
            raise ValueError("env.task must name at least one MetaWorld task")
        return tasks

    @property
    def gym_kwargs(self) -> dict:
        return {"obs_type": self.obs_type, "episode_length": self.episode_length, "image_size": self.image_size,
                "camera_name": self.camera_name}

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        return {"metaworld_state": {
            task_id: make_vector_env(lambda task=task: MetaWorldStateEnv(task, **self.gym_kwargs), n_envs,
                                     use_async_envs)
            for task_id, task in enumerate(self.tasks)}}
