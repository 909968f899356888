# VQ-BeT on PushT (paper Table 13 + the authors' train_pusht / pretrain_pusht configs): observation window 5,
# action chunk 5 (replanned every step with the uniform average of the overlapping chunks), residual VQ with
# 2 layers x 16 codes on a 512-wide latent (MLP 128 x 2), beta 0.1 (the authors' 5 x focal(primary) + 0.5 x
# focal(secondary)), GPT 6 x 6 x 120 with output 256, temperature-1 sampling, AdamW 5.5e-5 / wd 2e-4 without
# schedule, tokenizer Adam(W) 1e-3 / wd 1e-4.
# Offset weight: the authors use 10 on the L1 of raw pixel actions (0..512); the tokenizer here works on
# MIN_MAX-normalised actions ([-1, 1], about 250x smaller), so the same balance is ~10 x 250 = 2500.
# The authors train the VQ-VAE for 1001 epochs (batch 1024) and the BeT for 2000 (paper) / 5000 (config)
# epochs at batch 512. lerobot-train has one batch size per run and steps instead of epochs: each sample holds
# n_obs_steps chunks for the tokenizer, so with --batch_size=512 on lerobot/pusht (25.6k frames) stage 1 is
# ~1001 x 25.6k / (512 x 5) = 10k steps and 2000 prior epochs are ~100k steps:
#   lerobot-train --policy="include configs/policy/quest_vqbet_pusht.yaml" --dataset.repo_id=lerobot/pusht \
#     --env.type=pusht --eval.use_async_envs=false --batch_size=512 --steps=110000
# State PushT: the dataset's observation.state + observation.environment_state are used as they come. Image
# PushT: observation.image goes through the ResNet-18 trunk below (the authors used a frozen ImageNet ResNet-18).
# Goal-conditioned PushT: give the dataset an `observation.goal` of shape (5, dim) (the goal window) and add
# --policy.goal_features='[observation.goal]'.
type: quest_vqbet
n_obs_steps: 5
n_action_steps: 1
temporal_ensemble: true
tokenizer:
  type: rvq
  chunk_size: 5
  hidden_dim: 128
  n_hidden_layers: 2
  latent_dim: 512
  num_quantizers: 2
  codebook_size: 16
  ema_decay: 0.8
  commitment_weight: 5.0
  recon_loss_weight: 1.0
  kmeans_init: true
  dead_code_threshold: 0.1
tokenizer_steps: 10000
embed_dim: 120
n_layers: 6
n_heads: 6
dropout: 0.1
gpt_output_dim: 256
head_hidden_dims: [1024, 1024]
autoregressive_codes: false
focal_gamma: 2.0
code_loss_weight: 5.0
beta: 0.1
offset_loss_weight: 2500.0
temperature: 1.0
optimizer_lr: 5.5e-5
optimizer_weight_decay: 2.0e-4
optimizer_tokenizer_lr: 1.0e-3
optimizer_tokenizer_weight_decay: 1.0e-4
scheduler_min_lr_ratio: 1.0
