# QueST sized for a laptop CPU (state inputs, minutes of training). Use with:
#   lerobot-train --policy="include configs/policy/quest_cpu.yaml" --dataset.repo_id=... [--policy.<field>=...]
type: quest
device: cpu
push_to_hub: false
# Replan after a quarter of the chunk, the paper's ratio (8 of 32). Replanning after half of it (8 of 16) cost
# 5-shot success on held-out MetaWorld tasks (the ablation: docs/benchmarks/archive.md, MetaWorld medium 2026-12-15).
n_action_steps: 4
tokenizer:
  type: fsq
  chunk_size: 16
  downsample_factor: 2
  fsq_levels: [8, 5, 5, 5]
  hidden_dim: 64
  n_heads: 4
  encoder_layers: 1
  decoder_layers: 2
  dropout: 0.1
  # Decoded actions attend only to the codes of their own and earlier blocks (the paper: all codes): replanning
  # after 4 of 16 actions samples 2 of the 8 codes; reconstructs and succeeds as well (docs/benchmarks/archive.md,
  # MetaWorld quick 2026-12-13).
  decoder_cross_attention: block_causal
tokenizer_steps: 1500
embed_dim: 128
n_layers: 3
n_heads: 4
dropout: 0.1
top_k: 5
temperature: 1.0
optimizer_lr: 0.0005
