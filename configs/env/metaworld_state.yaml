# State-based MetaWorld (39-d state + hand position), fast on a CPU. Use with:
#   lerobot-eval --env="include configs/env/metaworld_state.yaml" --env.task=button-press-v3,reach-v3 ...
type: metaworld_state
task: button-press-v3
episode_length: 200
obs_type: state
# Size of the frames rendered for the eval videos (and of the camera with obs_type: pixels_state).
image_size: 64
