# VQ-BeT on multimodal Ant (paper Table 13 + the authors' train_ant / pretrain_ant configs): observation window
# 100, one action per chunk, residual VQ 2 x 10 codes on a 512-wide latent, beta 0.6 (5 x focal(primary) + 3 x
# focal(secondary)), GPT 6 x 6 x 120 over up to 110 tokens, AdamW 5.5e-5 / wd 2e-4 without schedule.
# Loss weights rescaled to normalised actions: the authors' reconstruction (0.033, their
# encoder_loss_multiplier) and offset (0.1) weights multiply L1 losses of raw torques in +-30; the tokenizer
# here works on MIN_MAX-normalised actions ([-1, 1], 30x smaller), so the same balance against the focal and
# commitment losses is 0.033 x 30 = 1.0 and 0.1 x 30 = 3.0 (their 0.033 is 1/30 undoing that range).
# The authors train the VQ-VAE for 301 epochs and the BeT for 300 epochs at batch 1024; with lerobot-train use
# --batch_size=1024 and steps of about epochs x frames / batch_size (stage 1 needs ~100x fewer: each sample holds
# n_obs_steps = 100 one-step chunks).
#   lerobot-train --policy="include configs/policy/quest_vqbet_ant.yaml" --dataset.repo_id=... --batch_size=1024
# Goal-conditioned Ant (the paper's 3.22 of 4 goals): the goal is the last 10 frames of the demonstration with the
# robot's own dimensions masked; write them as `observation.goal` of shape (10, obs_dim) and add
# --policy.goal_features='[observation.goal]'.
type: quest_vqbet
n_obs_steps: 100
n_action_steps: 1
temporal_ensemble: true
tokenizer:
  type: rvq
  chunk_size: 1
  hidden_dim: 128
  n_hidden_layers: 2
  latent_dim: 512
  num_quantizers: 2
  codebook_size: 10
  ema_decay: 0.8
  commitment_weight: 5.0
  recon_loss_weight: 1.0
  kmeans_init: true
  dead_code_threshold: 0.1
tokenizer_steps: 5000
embed_dim: 120
n_layers: 6
n_heads: 6
dropout: 0.1
gpt_output_dim: 256
head_hidden_dims: [1024, 1024]
autoregressive_codes: false
focal_gamma: 2.0
code_loss_weight: 5.0
beta: 0.6
offset_loss_weight: 3.0
temperature: 1.0
optimizer_lr: 5.5e-5
optimizer_weight_decay: 2.0e-4
optimizer_tokenizer_lr: 1.0e-3
optimizer_tokenizer_weight_decay: 1.0e-4
scheduler_min_lr_ratio: 1.0
