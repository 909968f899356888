"""`--robot.type=pusht_sim`: LeRobot's pusht simulator behind LeRobot's `Robot` interface, so the robot-facing CLIs
(`lerobot-rollout`, the async `robot_client`) run a policy on a task it can solve, with no hardware."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.robots.config import RobotConfig

from lerobot_quest.envs.common import check_obs_type
from lerobot_quest.envs.pusht import PUSHT_OBS_TYPES


@RobotConfig.register_subclass("pusht_sim")
@dataclass
class PushTSimConfig(RobotConfig):
    # pixels_agent_pos: the 96x96 camera + the agent's position; environment_state_agent_pos: the T's 16 keypoints
    # after the agent's position, all in observation.state (LeRobot's robot features put every scalar there).
    obs_type: str = "pixels_agent_pos"
    # The camera's name: LeRobot files it as `observation.images.<camera>`.
    camera: str = "top"
    # Steps before an episode times out and the simulator resets (lerobot-eval's pusht default).
    episode_length: int = 300
    # Reset seed of the first episode, +1 per episode: lerobot-eval's pusht episodes start at seed 1000 too.
    seed: int = 1000
    # One JSON line per episode (success, steps, coverage, achieved control rate), appended as each one ends;
    # how a rollout through LeRobot's CLIs is scored.
    results_path: Path | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        check_obs_type(self.obs_type, PUSHT_OBS_TYPES, "robot.obs_type")
        if self.episode_length < 1:
            raise ValueError(f"robot.episode_length must be >= 1, got {self.episode_length}")
        if not self.camera or "/" in self.camera or "." in self.camera:
            raise ValueError(f"robot.camera must be a plain name (no '.' or '/'), got {self.camera!r}")
