# The four-goal point-mass maze: visit the four corners in any order within 100 steps (10 s); sum_reward =
# corners reached. Demos: lerobot-quest-generate --env=maze --episodes_per_task=200 --root=data/maze ... Use with:
#   lerobot-eval --env="include configs/env/maze.yaml" --policy.path=... --eval.n_episodes=50
type: maze
episode_length: 100
obs_type: state
# Size of the frames rendered for the eval videos (and of the camera with obs_type: pixels_state).
image_size: 64
