# QueST as in the paper for LIBERO (appendix B, Tables 3-4): T=32, downsampling 4, FSQ [8,5,5,5], GPT 6x6x384,
# two 128x128 cameras + proprioception, top-k 5, replan every 8 steps, AdamW 1e-4 / wd 1e-4, cosine to 1e-5.
# The paper trains stage 1 for 100 epochs at batch 256 and stage 2 for ~20 epochs at batch 128; lerobot-train
# has one batch size per run, so use --batch_size=128 and size the stages in steps, e.g. for LIBERO-90
# (~0.9M frames): --policy.tokenizer_steps=100000 --steps=250000.
#   lerobot-train --policy="include configs/policy/quest_libero.yaml" --dataset.repo_id=... --batch_size=128
# The paper's task conditioning is a frozen CLIP text embedding; here the learned per-task embedding is used.
type: quest
n_obs_steps: 1
n_action_steps: 8
tokenizer:
  type: fsq
  chunk_size: 32
  downsample_factor: 4
  fsq_levels: [8, 5, 5, 5]
  hidden_dim: 256
  n_heads: 4
  encoder_layers: 2
  decoder_layers: 4
  dropout: 0.1
tokenizer_steps: 100000
embed_dim: 384
n_layers: 6
n_heads: 6
dropout: 0.1
resnet_layers: 2
num_keypoints: 128
image_feature_dim: 256
low_dim_feature_dim: 128
random_shift: 2
task_encoder: embedding
top_k: 5
temperature: 1.0
optimizer_lr: 0.0001
optimizer_weight_decay: 0.0001
scheduler_min_lr_ratio: 0.1
