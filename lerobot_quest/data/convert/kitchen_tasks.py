"""Which Franka Kitchen tasks a demonstration completes, in order: the kitchen converters' task strings."""

from __future__ import annotations

import numpy as np
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import BONUS_THRESH, OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES


def completed_tasks(state: np.ndarray) -> list[str]:
    """Tasks whose object joints come within FrankaKitchen-v1's completion threshold, ordered by first completion.

    `state` is (T, 30) `observation.state` (robot + object qpos), which gymnasium-robotics' task indices address;
    the test is gymnasium-robotics' own (the one the `kitchen` env scores with), and the strings read like the
    env's `task_description` ("microwave, kettle").
    """
    first_step = {}
    for task, indices in OBS_ELEMENT_INDICES.items():
        distance = np.linalg.norm(state[:, indices] - OBS_ELEMENT_GOALS[task], axis=1)
        done = np.flatnonzero(distance < BONUS_THRESH)
        if done.size:
            first_step[task] = done[0]
    return sorted(first_step, key=first_step.get)


def kitchen_task(state: np.ndarray, fixed: str, from_completions: bool) -> str:
    """The completed tasks in order ("microwave, kettle, light switch") if `from_completions`, else `fixed`."""
    if not from_completions:
        return fixed
    return ", ".join(completed_tasks(state)) or "no task completed"
