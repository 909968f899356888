# MetaWorld with the corner2 camera (128x128, the QueST paper's size) plus the hand position and MetaWorld's 39-d
# state (object and goal positions too). The authors' observation, without the object state, is
# metaworld_pixels_robot.yaml.
type: metaworld_state
task: button-press-v3
episode_length: 500
obs_type: pixels_state
image_size: 128
