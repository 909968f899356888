"""A LeRobot `Robot` whose hardware is LeRobot's pusht simulator (gym-pusht, built as `--env.type=pusht` builds it).

`get_observation()` gives the env's observation under LeRobot's robot feature names (`x.pos` / `y.pos` for the
agent's position and the camera frame under `robot.camera`, which LeRobot's pipelines file as `observation.state`
and `observation.images.<camera>`); `send_action()` checks the target against the env's action space and steps
the simulator once, 1/10 s of simulated time (PushT's control rate). An episode ends when the env reports success
or after `episode_length` steps; the simulator then resets with the next seed, and the episode's outcome is
logged, kept in `episodes` and appended to `results_path`, so that a rollout can be scored.
"""

from __future__ import annotations

import json
import logging
import math
import time
from functools import cached_property

import numpy as np
from lerobot.lerobot_types import RobotAction, RobotObservation
from lerobot.robots.robot import Robot
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from lerobot_quest.envs.common import has_camera
from lerobot_quest.envs.pusht import PUSHT_FPS, make_pusht_env, pusht_features
from lerobot_quest.robots.config_pusht_sim import PushTSimConfig

logger = logging.getLogger(__name__)

# The agent's position (observation) and its target (action), in gym-pusht's 512x512 pixel frame. LeRobot's
# rollout keeps only scalar features named `*.pos` / `*.vel`, hence the suffix.
AXES = ("x.pos", "y.pos")


class PushTSim(Robot):
    config_class = PushTSimConfig
    name = "pusht_sim"

    def __init__(self, config: PushTSimConfig):
        super().__init__(config)
        self.config = config
        self.fps = PUSHT_FPS
        self.env = None
        self.episodes: list[dict] = []
        # LeRobot's recorders size their image writers by len(robot.cameras): the simulated camera, name -> shape.
        self.cameras = {config.camera: self._frame_shape} if has_camera(config.obs_type) else {}
        self._obs: dict | None = None

    # ---- features ----------------------------------------------------------------------------------------

    @cached_property
    def _frame_shape(self) -> tuple[int, int, int]:
        return tuple(pusht_features("pixels_agent_pos")["observation.image"]["shape"])

    @cached_property
    def _keypoint_names(self) -> list[str]:
        return [f"{n}.pos" for n in pusht_features("environment_state_agent_pos")["observation.environment_state"]["names"]]

    @property
    def observation_features(self) -> dict:
        features: dict = dict.fromkeys(AXES, float)
        if has_camera(self.config.obs_type):
            features[self.config.camera] = self._frame_shape
        else:
            features.update(dict.fromkeys(self._keypoint_names, float))
        return features

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(AXES, float)

    # ---- connection --------------------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self} is already connected")
        self.env = make_pusht_env(self.config.obs_type, self.config.episode_length)
        low, high = self.env.action_space.low, self.env.action_space.high
        self._bounds = {axis: (float(low[i]), float(high[i])) for i, axis in enumerate(AXES)}
        self._start_episode()
        logger.info(f"{self.name} connected: gym-pusht ({self.config.obs_type}), {self.fps} Hz, "
                    f"episodes of at most {self.config.episode_length} steps from seed {self.config.seed}")

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        logger.info(f"{self.name} is a simulator: nothing to calibrate")

    def configure(self) -> None:
        """Nothing to configure: the simulator is built on connect."""

    def disconnect(self) -> None:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        if self._steps:
            self._end_episode("disconnect")
        self.env.close()
        self.env = None

    # ---- episodes ----------------------------------------------------------------------------------------

    def _start_episode(self) -> None:
        self._seed = self.config.seed + len(self.episodes)
        self._obs, _ = self.env.reset(seed=self._seed)
        self._steps, self._reward, self._max_reward, self._coverage, self._success = 0, 0.0, 0.0, 0.0, False
        self._step_times: list[float] = []

    def _end_episode(self, ended: str) -> None:
        times = self._step_times
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else None
        result = {"episode": len(self.episodes), "seed": self._seed, "ended": ended, "success": self._success,
                  "steps": self._steps, "sum_reward": self._reward, "max_reward": self._max_reward,
                  "max_coverage": self._coverage,
                  "control_hz": rate}
        self.episodes.append(result)
        logger.info(f"{self.name} episode {result['episode']} (seed {self._seed}) ended by {ended} after "
                    f"{self._steps} steps: success={self._success}, max coverage {self._coverage:.3f}")
        if self.config.results_path is not None:
            self.config.results_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.config.results_path, "a") as f:
                f.write(json.dumps(result) + "\n")

    @property
    def steps(self) -> int:
        """Steps of the current episode so far."""
        return self._steps

    @property
    def success_rate(self) -> float | None:
        """Fraction of the episodes that ran to their end (success or timeout) that succeeded; None before any."""
        ended = [e for e in self.episodes if e["ended"] != "disconnect"]
        return sum(e["success"] for e in ended) / len(ended) if ended else None

    # ---- observation and action --------------------------------------------------------------------------

    def get_observation(self) -> RobotObservation:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        obs = self._obs
        observation: dict = {axis: float(obs["agent_pos"][i]) for i, axis in enumerate(AXES)}
        if has_camera(self.config.obs_type):
            observation[self.config.camera] = obs["pixels"]
        else:
            observation.update(zip(self._keypoint_names, map(float, obs["environment_state"]), strict=True))
        return observation

    def _checked_target(self, action: RobotAction) -> np.ndarray:
        """The action as the env's (2,) float32 target; a missing, extra, non-finite or out-of-range entry is
        refused with its name and the action space."""
        keys = set(action)
        if keys != set(AXES):
            raise ValueError(f"pusht_sim takes the actions {list(AXES)}; got {sorted(keys)} "
                             f"(missing {sorted(set(AXES) - keys)}, unknown {sorted(keys - set(AXES))})")
        for axis in AXES:
            value, (low, high) = float(action[axis]), self._bounds[axis]
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f"pusht_sim action {axis}={value} is outside its action space [{low}, {high}] "
                                 "(the agent's target in gym-pusht's pixel frame)")
        return np.array([float(action[axis]) for axis in AXES], dtype=np.float32)

    def send_action(self, action: RobotAction) -> RobotAction:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        target = self._checked_target(action)
        self._obs, reward, terminated, truncated, info = self.env.step(target)
        self._step_times.append(time.perf_counter())
        self._steps += 1
        self._reward += float(reward)
        self._max_reward = max(self._max_reward, float(reward))
        self._coverage = max(self._coverage, float(info["coverage"]))
        self._success = bool(info["is_success"])
        if terminated or truncated:
            self._end_episode("success" if self._success else "timeout")
            self._start_episode()
        return dict(zip(AXES, map(float, target), strict=True))
