"""A four-goal point-mass maze (`--env.type=maze`): the cheap multimodal benchmark, with a scripted expert.

A force-driven ball (gymnasium-robotics' PointMaze dynamics: 0.01 s Euler steps, gear 100, speed clipped to 5)
starts near the centre of an open 3x3-cell arena and must visit the four corner cells in any order, like VQ-BeT's
multimodal Ant. Layout:

- `observation.state` float32 (4,) = [x, y, vx, vy].
- `observation.environment_state` float32 (4,) = which corner goals were already reached (0/1, `MAZE_GOALS`
  order), as for `ant_multimodal`: a memoryless policy cannot otherwise know which corners remain.
- `action` float32 (2,): force along x and y, in [-1, 1].

One control step holds the action for `MAZE_FRAME_SKIP` physics steps: 0.1 s, `MAZE_FPS` = 10.
"""

from __future__ import annotations

MAZE_FRAME_SKIP = 10
MAZE_FPS = 10
MAZE_GOALS = ((-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))
MAZE_GOAL_NAMES = [f"goal_{i}_reached" for i in range(len(MAZE_GOALS))]
MAZE_STATE_DIM, MAZE_ACTION_DIM = 4, 2


def maze_features() -> dict:
    """LeRobotDataset features of a maze dataset."""
    return {
        "observation.state": {"dtype": "float32", "shape": (MAZE_STATE_DIM,), "names": ["x", "y", "vx", "vy"]},
        "observation.environment_state": {"dtype": "float32", "shape": (len(MAZE_GOALS),), "names": MAZE_GOAL_NAMES},
        "action": {"dtype": "float32", "shape": (MAZE_ACTION_DIM,), "names": ["fx", "fy"]},
    }
