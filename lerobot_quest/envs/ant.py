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

Timestep 0.02 s x frame_skip 5 = 0.1 s per step: `ANT_FPS` = 10.
"""

from __future__ import annotations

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


def ant_features() -> dict:
    """LeRobotDataset features of a multimodal-Ant dataset."""
    return {
        "observation.state": {"dtype": "float32", "shape": (ANT_STATE_DIM,), "names": ANT_STATE_NAMES},
        "observation.environment_state": {"dtype": "float32", "shape": (len(ANT_GOALS),), "names": ANT_GOAL_NAMES},
        "action": {"dtype": "float32", "shape": (ANT_ACTION_DIM,), "names": ANT_ACTUATORS},
    }
