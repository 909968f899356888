# QueST as in the paper for LIBERO (appendix B, Tables 3-4): T=32, downsampling 4, FSQ [8,5,5,5], GPT 6x6x384,
# two 128x128 cameras + proprioception, top-k 5, replan every 8 steps, AdamW 1e-4 / wd 1e-4, cosine to 1e-5,
# +-2 px shifts and colour jitter 0.3 (the authors' image augmentation).
# Budget in epochs, as the authors (train_autoencoder.yaml / train_prior.yaml / train_fewshot.yaml): stage 1
# 100 epochs, stage 2 20 epochs ("on libero: 20 for quest"), few-shot 100 epochs. lerobot-train counts steps
# at one batch size for both stages: steps = epochs x total_frames / batch_size (total_frames is in the
# dataset's meta/info.json). The values below are for LIBERO-90 at --batch_size=128 taken as 0.7M frames
# (4500 demonstrations of ~160 steps; 5470 steps per epoch): 100 epochs = 547000 tokenizer steps, then 20
# prior epochs = 109400 more, so --steps=656400. For another dataset recompute both.
#   lerobot-train --policy="include configs/policy/quest_libero.yaml" --dataset.repo_id=... --batch_size=128 \
#     --steps=656400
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
tokenizer_steps: 547000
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
