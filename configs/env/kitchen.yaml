# Franka Kitchen (gymnasium-robotics FrankaKitchen-v1), VQ-BeT's unconditional setting: all seven tasks can be
# completed, in any order, within 280 steps; sum_reward = tasks completed (the demos each complete four). Use with:
#   lerobot-eval --env="include configs/env/kitchen.yaml" --policy.path=... --eval.n_episodes=100
# For image kitchen set obs_type: pixels_state (a 112x112 camera, VQ-BeT's size; shadows and reflections off).
type: kitchen
tasks: [microwave, kettle, light switch, slide cabinet, hinge cabinet, top burner, bottom burner]
episode_length: 280
obs_type: state
# Size of the frames rendered for the eval videos (and of the camera with obs_type: pixels_state).
image_size: 112
