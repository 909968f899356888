"""Robot configs registered for `--robot.type=...` on import (LeRobot finds the robot class beside its config)."""

from lerobot_quest.robots.config_pusht_sim import PushTSimConfig
from lerobot_quest.robots.pusht_sim import PushTSim

__all__ = ["PushTSim", "PushTSimConfig"]
