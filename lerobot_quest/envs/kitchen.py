"""Franka Kitchen for `lerobot-train` / `lerobot-eval` (`--env.type=kitchen`), on gymnasium-robotics' `FrankaKitchen-v1`.

Dataset / observation layout (what the converters write and this env returns):

- `observation.state` float32 (30,) = [9 robot joint qpos | 21 object qpos]. This is relay-kitchen/BeT
  `observations_seq.npy[..., :30]`, and Minari/D4RL kitchen `observation[:9]` + `observation[18:39]` (the 59-d
  FrankaKitchen-v1 observation is [9 robot qpos | 9 robot qvel | 21 object qpos | 20 object qvel]). Indices
  9.. are the object joints in the order of `KITCHEN_OBJECT_NAMES`, so `KITCHEN_TASK_INDICES` index this vector.
- `action` float32 (9,): joint velocity targets of the 7 arm joints and the 2 fingers, in [-1, 1].
- `observation.image` uint8 (H, W, 3), only with `obs_type=pixels_state`.

The control period is 0.08 s (12.5 Hz, frame_skip 40 x 2 ms). LeRobotDataset stores fps as an int, so datasets
say `KITCHEN_FPS` = 12 (FrankaKitchen-v1's own `render_fps`); the policies index frames, not seconds, so the
rounding changes nothing but the timestamps.
"""

from __future__ import annotations

OBS_TYPES = ("state", "pixels_state")
KITCHEN_FPS = 12
KITCHEN_ROBOT_NAMES = [f"panda0_joint{i}" for i in range(1, 8)] + ["r_gripper_finger_joint", "l_gripper_finger_joint"]
KITCHEN_OBJECT_NAMES = [
    "knob_joint_1", "bottom_right_burner", "knob_joint_2", "bottom_left_burner", "knob_joint_3", "top_right_burner",
    "knob_joint_4", "top_left_burner", "light_switch", "light_joint", "slide_cabinet", "left_hinge_cabinet",
    "right_hinge_cabinet", "microwave", "kettle_x", "kettle_y", "kettle_z", "kettle_qw", "kettle_qx", "kettle_qy",
    "kettle_qz",
]
KITCHEN_STATE_NAMES = KITCHEN_ROBOT_NAMES + KITCHEN_OBJECT_NAMES
KITCHEN_STATE_DIM = len(KITCHEN_STATE_NAMES)  # 30
KITCHEN_ACTION_DIM = 9
# Slices of FrankaKitchen-v1's 59-d `observation` (and D4RL/Minari's) that make up `observation.state`.
KITCHEN_OBS59_ROBOT_QPOS = slice(0, 9)
KITCHEN_OBS59_OBJECT_QPOS = slice(18, 39)
# All seven tasks, and the four of the BeT / VQ-BeT relay-kitchen demonstrations (each demo does 4 of the 7).
KITCHEN_TASKS = ("microwave", "kettle", "light switch", "slide cabinet", "hinge cabinet", "top burner",
                 "bottom burner")
KITCHEN_DEFAULT_IMAGE_SIZE = 112  # VQ-BeT's image-kitchen resolution


def kitchen_features(obs_type: str = "state", image_size: int = KITCHEN_DEFAULT_IMAGE_SIZE) -> dict:
    """LeRobotDataset features of a kitchen dataset (`obs_type` "state" or "pixels_state")."""
    if obs_type not in OBS_TYPES:
        raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
    features = {
        "observation.state": {"dtype": "float32", "shape": (KITCHEN_STATE_DIM,), "names": KITCHEN_STATE_NAMES},
        "action": {"dtype": "float32", "shape": (KITCHEN_ACTION_DIM,), "names": KITCHEN_ROBOT_NAMES},
    }
    if obs_type == "pixels_state":
        features["observation.image"] = {"dtype": "image", "shape": (image_size, image_size, 3),
                                         "names": ["height", "width", "channel"]}
    return features
