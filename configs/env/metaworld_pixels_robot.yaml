# MetaWorld as the QueST authors observe it (their metaworld_utils.py make_obs / metaworld_base.yaml): the 128x128
# corner2 camera, at their camera position, and the hand position + gripper of this and the previous frame (8),
# no object or goal state; 500 steps, their horizon. Record demonstrations with the same observation:
#   lerobot-quest-generate --env=metaworld --obs_type=pixels_robot_state --image_size=128 --tasks=... --root=...
#   lerobot-eval --env="include configs/env/metaworld_pixels_robot.yaml" --env.task=reach-v3 --policy.path=...
type: metaworld_state
task: button-press-v3
episode_length: 500
obs_type: pixels_robot_state
image_size: 128
