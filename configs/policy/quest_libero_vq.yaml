# QueST with a vector-quantised instead of an FSQ tokenizer on LIBERO: the QueST paper's FSQ-vs-VQ ablation
# (section 5.5: "a VQ layer of nearly the same codebook size") by configuration alone. The prior, sizes and
# recipe are quest_libero.yaml's; the tokenizer is the rvq one with one quantiser of 1024 codes per block of 4
# actions, so a 32-action chunk is again 8 codes from ~1000. (The paper kept QueST's causal conv/attention
# encoder around the VQ layer; the rvq tokenizer encodes each block with its own MLP, also causal.)
# Setting num_quantizers: 2 with codebook_size: 32 gives the residual-VQ variant (32 x 32 ~ 1024 combinations
# per block, 16 codes per chunk).
#   lerobot-train --policy="include configs/policy/quest_libero_vq.yaml" --dataset.repo_id=... --batch_size=128
# Command-line overrides of a tokenizer field need the type too: --policy.tokenizer.type=rvq
# --policy.tokenizer.codebook_size=512.
type: quest
n_obs_steps: 1
n_action_steps: 8
tokenizer:
  type: rvq
  chunk_size: 32
  block_size: 4
  hidden_dim: 256
  n_hidden_layers: 2
  latent_dim: 256
  num_quantizers: 1
  codebook_size: 1024
  ema_decay: 0.8
  commitment_weight: 5.0
  kmeans_init: true
  dead_code_threshold: 0.1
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
