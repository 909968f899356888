"""VQ-BeT's multimodal Ant for `lerobot-train` / `lerobot-eval` (`--env.type=ant_multimodal`), on gymnasium's Ant-v5.

The authors' env (`envs/antenv/ant_maze_multimodal.py` in jayLEE0301/vq_bet_official) returns a 41-d observation:
`qpos[:15] + qvel[:14]` (29, `ob_save.npy`) followed by 12 goal dims (`goal_save.npy`): the four goal corners
flattened (8, constant (0,0),(16,0),(0,16),(16,16); the authors mask dims 29:37 out) and the four reached-goal
flags (4, 0/1, in goal order). Our layout keeps the meaningful parts under LeRobot names:

- `observation.state` float32 (29,) = [torso x, y, z, qw, qx, qy, qz, 8 joint angles | 6 torso velocities,
  8 joint velocities] = ob_save (41-d obs[:29]), joints in the MJCF order hip_1, ankle_1, ..., hip_4, ankle_4.
- `observation.environment_state` float32 (4,) = which goals were already reached (0/1, in `ANT_GOALS` order) =
  goal_save[..., 8:12] (41-d obs[37:41]). A memoryless policy cannot otherwise know which corners remain.
- `action` float32 (8,): motor torques in [-30, 30], actuators in the MJCF order hip_4, ankle_4, hip_1, ankle_1,
  hip_2, ankle_2, hip_3, ankle_3.
- `observation.image` uint8 (H, W, 3), a top-down view of the arena, only with `obs_type=pixels_state`.

Timestep 0.02 s x frame_skip 5 = 0.1 s per step: `ANT_FPS` = 10.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from lerobot.envs.configs import EnvConfig

from lerobot_quest.envs.arena import GOAL_COLOURS, add_goal_markers, add_walls, fast_render_settings
from lerobot_quest.envs.common import check_obs_type, clipped_action
from lerobot_quest.envs.multigoal import (GoalProgress, MultiGoalEnvConfig, goal_dataset_features, goal_observation_space,
                                          points_within)

ANT_FPS = 10
ANT_GOALS = ((0.0, 0.0), (16.0, 0.0), (0.0, 16.0), (16.0, 16.0))
ANT_JOINTS = ["hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4"]
ANT_ACTUATORS = ["hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3"]
ANT_STATE_NAMES = (["x", "y", "z", "qw", "qx", "qy", "qz"] + ANT_JOINTS
                   + ["vx", "vy", "vz", "wx", "wy", "wz"] + [f"{j}_vel" for j in ANT_JOINTS])
ANT_STATE_DIM = len(ANT_STATE_NAMES)  # 29
ANT_ACTION_DIM = len(ANT_ACTUATORS)  # 8
ANT_GOAL_NAMES = [f"goal_{i}_reached" for i in range(len(ANT_GOALS))]
# Where the parts of our layout sit in the authors' 41-d observation.
ANT_OBS41_STATE = slice(0, 29)
ANT_OBS41_GOAL_CORNERS = slice(29, 37)
ANT_OBS41_GOALS_REACHED = slice(37, 41)
# The task string the env reports (and that ant datasets should store, so the two match).
ANT_TASK_DESCRIPTION = "reach all four corners of the arena"
ANT_REACH_RADIUS = 1.5
ANT_START_RANGE = (7.0, 9.0)  # start xy uniform in [7, 9]^2, the arena's centre
ANT_EPISODE_LENGTH = 1200
ANT_TIMESTEP, ANT_FRAME_SKIP, ANT_TORQUE_LIMIT = 0.02, 5, 30.0
ANT_SOLIMP = (0.8, 0.8, 0.01)  # the authors' default geom solimp (gymnasium's ant.xml keeps MuJoCo's 0.9 0.95 0.001)
ANT_WALL_FRICTION = (2.0, 0.1, 0.002)
# The authors' arena: the ring of 8x8 wall blocks around the open 3x3-block square [-4, 20]^2.
ANT_WALL_CENTRES = [(x, y) for x in (-8, 0, 8, 16, 24) for y in (-8, 0, 8, 16, 24) if x in (-8, 24) or y in (-8, 24)]


def ant_features(obs_type: str = "state", image_size: int = 64) -> dict:
    """LeRobotDataset features of a multimodal-Ant dataset (`obs_type` "state" or "pixels_state")."""
    return goal_dataset_features(ANT_STATE_NAMES, ANT_GOAL_NAMES, ANT_ACTUATORS, obs_type, image_size)


class MultimodalAntEnv(AntEnv):
    """Ant-v5 in VQ-BeT's walled arena: reach the four corner goals in any order within 1200 steps.

    Reward is +1 per newly reached goal (lerobot-eval's sum_reward = goals reached); the episode ends, with
    `is_success`, when all four are reached. The ant is never terminated for being "unhealthy".
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": ANT_FPS}

    def __init__(self, obs_type: str = "state", episode_length: int = ANT_EPISODE_LENGTH, image_size: int = 64):
        check_obs_type(obs_type)
        super().__init__(frame_skip=ANT_FRAME_SKIP, terminate_when_unhealthy=False,
                         exclude_current_positions_from_observation=False, include_cfrc_ext_in_observation=False,
                         render_mode="rgb_array", width=image_size, height=image_size, camera_name="topview")
        self.metadata = MultimodalAntEnv.metadata  # AntEnv overwrites it with its own
        self.obs_type = obs_type
        self.task_description = ANT_TASK_DESCRIPTION
        self._max_episode_steps = episode_length
        self.goals = np.array(ANT_GOALS)
        self.progress = GoalProgress(len(ANT_GOALS))
        self._steps = 0
        self.observation_space = goal_observation_space(ANT_STATE_DIM, len(ANT_GOALS), obs_type, image_size)

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """Gymnasium's ant.xml with the authors' physics (timestep 0.02, direct +-30 torques, softer contacts),
        walls and goal markers."""
        spec = mujoco.MjSpec.from_file(self.fullpath)
        spec.option.timestep = ANT_TIMESTEP
        for actuator in spec.actuators:
            actuator.gear[0] = 1.0
            actuator.ctrlrange = [-ANT_TORQUE_LIMIT, ANT_TORQUE_LIMIT]
        add_walls(spec, [((x, y, 0.0), (4.0, 4.0, 4.0)) for x, y in ANT_WALL_CENTRES], friction=ANT_WALL_FRICTION)
        for geom in spec.geoms:  # the authors' default contact softness, on every geom (floor and walls included)
            geom.solimp[:3] = ANT_SOLIMP
        add_goal_markers(spec, ANT_GOALS, ANT_REACH_RADIUS, GOAL_COLOURS)
        spec.worldbody.add_camera(name="topview", pos=[8.0, 8.0, 36.0], quat=[1, 0, 0, 0], fovy=45)
        model = spec.compile()
        fast_render_settings(model)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def reset_model(self) -> np.ndarray:
        noise = self._reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, size=self.model.nq)
        qvel = self.init_qvel + noise * self.np_random.standard_normal(self.model.nv)
        qpos[:2] = self.np_random.uniform(*ANT_START_RANGE, size=2)
        self.set_state(qpos, qvel)
        return self.state

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed, options=options)
        self.progress.reset()
        self._steps = 0
        return self._observation(), self.progress.info()

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {"agent_pos": self.state, "environment_state": self.progress.reached}
        if self.obs_type == "pixels_state":
            obs["pixels"] = self.render()
        return obs

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        action = clipped_action("ant_multimodal", action, ANT_TORQUE_LIMIT)
        self.do_simulation(action, self.frame_skip)
        self._steps += 1
        reward = float(self.progress.mark(points_within(self.data.qpos[:2], self.goals, ANT_REACH_RADIUS)))
        terminated = self.progress.complete
        truncated = self._steps >= self._max_episode_steps and not terminated
        return self._observation(), reward, terminated, truncated, self.progress.info()

    @property
    def state(self) -> np.ndarray:
        """qpos[:15] + qvel[:14], the authors' 29-d observation."""
        return np.concatenate([self.data.qpos[:15], self.data.qvel[:14]]).astype(np.float64)


@EnvConfig.register_subclass("ant_multimodal")
@dataclass
class AntMultimodalEnvConfig(MultiGoalEnvConfig):
    env_class: ClassVar[Callable[..., gym.Env]] = MultimodalAntEnv
    action_dim: ClassVar[int] = ANT_ACTION_DIM
    state_dim: ClassVar[int] = ANT_STATE_DIM
    n_goals: ClassVar[int] = len(ANT_GOALS)

    task: str = "ant_multimodal"
    fps: int = ANT_FPS
    # VQ-BeT evaluates 1200 steps.
    episode_length: int = ANT_EPISODE_LENGTH
