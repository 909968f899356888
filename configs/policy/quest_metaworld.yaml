# QueST as in the paper for MetaWorld ML45 (appendix B): same sizes as LIBERO, one 128x128 corner2 camera + state.
# top-k 5, replan every 8 steps, AdamW 1e-4 / wd 1e-4, cosine to 1e-5, +-2 px shifts and colour jitter 0.3.
# Budget in epochs, as the authors (train_autoencoder.yaml / train_prior.yaml / train_fewshot.yaml): stage 1
# 100 epochs, stage 2 100 epochs, few-shot 200 epochs ("200 for metaworld"). lerobot-train counts steps at one
# batch size for both stages: steps = epochs x total_frames / batch_size (total_frames is in the dataset's
# meta/info.json). The values below are for ML45 as lerobot-quest-generate records it (45 tasks x 100
# demonstrations of ~65 steps = ~292k frames) at --batch_size=128, 2280 steps per epoch: 100 tokenizer epochs
# = 228000 steps, then 100 prior epochs, so --steps=456000. For another dataset recompute both; for 5-shot
# fine-tuning (`--policy.path`) on the held-out tasks' demonstrations, --steps = 200 x their frames / batch_size.
#   lerobot-train --policy="include configs/policy/quest_metaworld.yaml" --dataset.repo_id=... --batch_size=128 \
#     --steps=456000
# Task conditioning: a learned embedding per task (as the authors do for MetaWorld).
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
tokenizer_steps: 228000
embed_dim: 384
n_layers: 6
n_heads: 6
dropout: 0.1
resnet_layers: 2
num_keypoints: 128
image_feature_dim: 256
low_dim_feature_dim: 128
random_shift: 2
color_jitter: 0.3
task_encoder: embedding
top_k: 5
temperature: 1.0
optimizer_lr: 0.0001
optimizer_weight_decay: 0.0001
scheduler_min_lr_ratio: 0.1
