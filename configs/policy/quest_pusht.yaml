# QueST on PushT (LeRobot's `--env.type=pusht`, state or 96x96 image + agent position), sized for a CPU: the
# quest_cpu.yaml model (chunk 16 as 8 codes, block-causal decoder, 3 x 128 GPT) and the image encoder's
# defaults (ResNet-18 trunk from scratch, +-2 px shifts; PushT renders without lighting changes, so no colour
# jitter). Replans every 4 of 16 steps, a quarter of the chunk as in the paper (8 of 32). With VQ-BeT's offset head
# (not in the QueST paper): on state PushT it more than doubles the final coverage (the quest_offset column of
# BENCHMARKS.md's table; docs/benchmarks/pusht.md).
# Budget in epochs, as benchmarks/pusht.py counts it: 10 tokenizer + 40 prior epochs. lerobot-train counts steps at
# one batch size for both stages: steps = epochs x total_frames / batch_size (total_frames is in the dataset's
# meta/info.json). The values below are for 200 demonstrations of `lerobot-quest-generate --env=pusht` (~26k
# frames, about the size of the Hub's lerobot/pusht: 25.6k) at --batch_size=64, ~410 steps per epoch: 10 tokenizer
# epochs = 4100 steps, then 40 prior epochs, so --steps=20500.
#   lerobot-train --policy="include configs/policy/quest_pusht.yaml" --dataset.repo_id=local/pusht \
#     --dataset.root=data/pusht --env.type=pusht --batch_size=64 --steps=20500
type: quest
device: cpu
push_to_hub: false
n_obs_steps: 1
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
  decoder_cross_attention: block_causal
tokenizer_steps: 4100
embed_dim: 128
n_layers: 3
n_heads: 4
dropout: 0.1
random_shift: 2
color_jitter: 0.0
top_k: 5
temperature: 1.0
optimizer_lr: 0.0005
offset_head: true
