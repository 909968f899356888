"""Entry point LeRobot's plugin scan imports (it imports every `lerobot_policy_*` distribution by name)."""

import lerobot_quest  # noqa: F401
