# QueST sized for a laptop CPU (state inputs, minutes of training). Use with:
#   lerobot-train --policy="include configs/policy/quest_cpu.yaml" --dataset.repo_id=... [--policy.<field>=...]
type: quest
device: cpu
push_to_hub: false
# Replan after a quarter of the chunk, the paper's ratio (8 of 32). Replanning after half of it (8 of 16) cost
# 5-shot success on held-out MetaWorld tasks: 75 vs 40 %, multitask 92 vs 94 % (BENCHMARKS.md, medium run).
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
  # after 4 of 16 actions samples 2 of the 8 codes; reconstructs and succeeds as well (BENCHMARKS.md).
  decoder_cross_attention: block_causal
tokenizer_steps: 1500
# Ours, not the paper's: VQ-BeT's offset head (a continuous correction of the decoded chunk, trained beside the
# prior). On the authors' ML45 split at this size (45 tasks x 20 demos, BENCHMARKS.md) it raised multitask success
# from 65.2 to 85.9 % and 5-shot success on their 5 held-out tasks from 47.6 +- 4.1 to 72.3 +- 2.7 % (3 seeds, ahead
# on each); in the 5-task medium mode 84 -> 98 % and 28.0 -> 37.3 %. --policy.offset_head=false is the paper's QueST.
offset_head: true
embed_dim: 128
n_layers: 3
n_heads: 4
dropout: 0.1
top_k: 5
temperature: 1.0
optimizer_lr: 0.0005
