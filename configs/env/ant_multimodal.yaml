# VQ-BeT's multimodal Ant (gymnasium Ant-v5 in the authors' walled arena): reach the four corner goals in any
# order within 1200 steps; sum_reward = goals reached (the paper's 3.22 of 4). Use with:
#   lerobot-eval --env="include configs/env/ant_multimodal.yaml" --policy.path=... --eval.n_episodes=100
type: ant_multimodal
episode_length: 1200
obs_type: state
# Size of the frames rendered for the eval videos (top-down view of the whole arena).
image_size: 96
