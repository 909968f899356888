"""A four-goal point-mass maze (`--env.type=maze`): the cheap multimodal benchmark, with a scripted expert.

A force-driven ball (gymnasium-robotics' PointMaze dynamics: 0.01 s Euler steps, gear 100, speed clipped to 5)
starts near the centre of an open 3x3-cell arena and must visit the four corner cells in any order, like VQ-BeT's
multimodal Ant. Layout:

- `observation.state` float32 (4,) = [x, y, vx, vy].
- `observation.environment_state` float32 (4,) = which corner goals were already reached (0/1, `MAZE_GOALS`
  order), as for `ant_multimodal`: a memoryless policy cannot otherwise know which corners remain.
- `action` float32 (2,): force along x and y, in [-1, 1].
- `observation.image` uint8 (H, W, 3), a top-down view, only with `obs_type=pixels_state`.

One control step holds the action for `MAZE_FRAME_SKIP` physics steps: 0.1 s, `MAZE_FPS` = 10.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from lerobot.envs.configs import EnvConfig

from lerobot_quest.envs.arena import GOAL_COLOURS, add_goal_markers, add_walls, fast_render_settings
from lerobot_quest.envs.common import check_obs_type, clipped_action
from lerobot_quest.extras import require
from lerobot_quest.envs.multigoal import (GoalProgress, MultiGoalEnvConfig, goal_dataset_features, goal_observation_space,
                                          points_within)

MAZE_FRAME_SKIP = 10
MAZE_FPS = 10
MAZE_GOALS = ((-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))
MAZE_GOAL_NAMES = [f"goal_{i}_reached" for i in range(len(MAZE_GOALS))]
MAZE_STATE_DIM, MAZE_ACTION_DIM = 4, 2
# The task string the env reports (and the expert's datasets store).
MAZE_TASK_DESCRIPTION = "reach all four corners of the maze"
MAZE_REACH_RADIUS = 0.25
MAZE_HALF_WIDTH = 1.5  # the arena's inner walls are at x, y = +-1.5 (three 1x1 cells)
MAZE_START_HALF_RANGE = 0.25  # start xy uniform in the centre cell's middle [-0.25, 0.25]^2
MAZE_MAX_SPEED = 5.0  # PointMaze's velocity clip
DEFAULT_EPISODE_LENGTH = 100


def maze_features(obs_type: str = "state", image_size: int = 64) -> dict:
    """LeRobotDataset features of a maze dataset (`obs_type` "state" or "pixels_state")."""
    return goal_dataset_features(["x", "y", "vx", "vy"], MAZE_GOAL_NAMES, ["fx", "fy"], obs_type, image_size)


class _PointMass(MujocoEnv):
    """gymnasium-robotics' point mass in a walled arena with the four goal markers and a top-down camera."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": MAZE_FPS}

    def __init__(self, image_size: int):
        robotics = Path(require("gymnasium_robotics", "kitchen", "the point-mass maze (gymnasium-robotics)").__file__)
        point_xml = robotics.parent / "envs" / "assets" / "point" / "point.xml"
        super().__init__(str(point_xml), MAZE_FRAME_SKIP, observation_space=None, render_mode="rgb_array",
                         width=image_size, height=image_size, camera_name="top")

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        spec = mujoco.MjSpec.from_file(self.fullpath)
        w, t = MAZE_HALF_WIDTH, 0.25
        add_walls(spec, [((0, w + t, 0.2), (w + 2 * t, t, 0.2)), ((0, -w - t, 0.2), (w + 2 * t, t, 0.2)),
                         ((w + t, 0, 0.2), (t, w, 0.2)), ((-w - t, 0, 0.2), (t, w, 0.2))])
        add_goal_markers(spec, MAZE_GOALS, MAZE_REACH_RADIUS, GOAL_COLOURS)
        spec.worldbody.add_camera(name="top", pos=[0, 0, 4.5], quat=[1, 0, 0, 0], fovy=45)
        model = spec.compile()
        fast_render_settings(model)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def do_simulation(self, ctrl, n_frames) -> None:
        for _ in range(n_frames):  # PointMaze clips the speed before every physics step
            self.data.qvel[:] = np.clip(self.data.qvel, -MAZE_MAX_SPEED, MAZE_MAX_SPEED)
            super().do_simulation(ctrl, 1)

    def reset_model(self) -> np.ndarray:
        start = self.np_random.uniform(-MAZE_START_HALF_RANGE, MAZE_START_HALF_RANGE, size=2)
        self.set_state(start, np.zeros(2))
        return self.state

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel]).astype(np.float64)


class FourGoalMazeEnv(gym.Env):
    """Visit the four corner goals in any order; +1 reward per newly reached goal, success when all four are."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": MAZE_FPS}

    def __init__(self, obs_type: str = "state", episode_length: int = DEFAULT_EPISODE_LENGTH, image_size: int = 64):
        super().__init__()
        check_obs_type(obs_type)
        self.obs_type = obs_type
        self.task_description = MAZE_TASK_DESCRIPTION
        self._max_episode_steps = episode_length
        self._sim = _PointMass(image_size)
        self.goals = np.array(MAZE_GOALS)
        self.progress = GoalProgress(len(MAZE_GOALS))
        self._steps = 0
        self.observation_space = goal_observation_space(MAZE_STATE_DIM, len(MAZE_GOALS), obs_type, image_size)
        self.action_space = spaces.Box(-1.0, 1.0, (MAZE_ACTION_DIM,), np.float32)

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {"agent_pos": self._sim.state, "environment_state": self.progress.reached}
        if self.obs_type == "pixels_state":
            obs["pixels"] = self.render()
        return obs

    def render(self) -> np.ndarray:
        return self._sim.render()

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._sim.reset(seed=seed)
        self.progress.reset()
        self.progress.mark(points_within(self._sim.state, self.goals, MAZE_REACH_RADIUS))
        self._steps = 0
        return self._observation(), self.progress.info()

    def set_position(self, xy: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Put the ball at `xy` (goals are only counted by the next step), e.g. to test the bookkeeping."""
        self._sim.set_state(np.asarray(xy, dtype=np.float64),
                            np.zeros(2) if velocity is None else np.asarray(velocity, dtype=np.float64))

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        action = clipped_action("maze", action, 1.0)
        self._sim.do_simulation(action, MAZE_FRAME_SKIP)
        self._steps += 1
        reward = float(self.progress.mark(points_within(self._sim.state, self.goals, MAZE_REACH_RADIUS)))
        terminated = self.progress.complete
        truncated = self._steps >= self._max_episode_steps and not terminated
        return self._observation(), reward, terminated, truncated, self.progress.info()

    @property
    def state(self) -> np.ndarray:
        """[x, y, vx, vy], what the scripted expert reads."""
        return self._sim.state

    def close(self) -> None:
        self._sim.close()


@EnvConfig.register_subclass("maze")
@dataclass
class MazeEnvConfig(MultiGoalEnvConfig):
    env_class: ClassVar[Callable[..., gym.Env]] = FourGoalMazeEnv
    action_dim: ClassVar[int] = MAZE_ACTION_DIM
    state_dim: ClassVar[int] = MAZE_STATE_DIM
    n_goals: ClassVar[int] = len(MAZE_GOALS)

    task: str = "four_goal_maze"
    fps: int = MAZE_FPS
    # The expert needs about 30 steps.
    episode_length: int = DEFAULT_EPISODE_LENGTH
