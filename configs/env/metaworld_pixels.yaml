# MetaWorld with the corner2 camera (128x128, the QueST paper's setting) plus the hand position and state.
type: metaworld_state
task: button-press-v3
episode_length: 500
obs_type: pixels_state
image_size: 128
