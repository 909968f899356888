# VQ-BeT on Franka Kitchen (paper Table 13 + the authors' train_kitchen / pretrain_kitchen configs): observation
# window 10, one action per chunk, residual VQ 2 x 16 codes on a 512-wide latent, beta 0.1 (5 x focal(primary)
# + 0.5 x focal(secondary)), offset weight 100, GPT 6 x 6 x 120, AdamW 5.5e-5 / wd 2e-4 without schedule.
# The authors' offset weight multiplies the L1 of raw actions; here actions are MIN_MAX-normalised, which
# divides them by the dataset's half range (max - min) / 2. Kitchen's actions are joint velocities inside the
# env's [-1, 1] box, so a dataset that spans it keeps the authors' 100; one whose actions span much less
# needs 100 x its half range to keep their balance (PushT and Ant presets: rescaled the same way).
# The authors train the VQ-VAE for 301 epochs and the BeT for 1000 epochs, both at batch 2048; in lerobot-train
# steps that is about epochs x frames / batch_size for the prior, and a tenth of that for stage 1 (each sample
# holds n_obs_steps = 10 one-step chunks):
#   lerobot-train --policy="include configs/policy/quest_vqbet_kitchen.yaml" --dataset.repo_id=... \
#     --batch_size=2048 --policy.tokenizer_steps=<301 x frames / 20480> --steps=<that + 1000 x frames / 2048>
# Goal-conditioned Kitchen (the paper's 3.78 of 4 tasks): the goal is the last 10 frames of the demonstration;
# write them into every frame as `observation.goal` of shape (10, 30) (the `kitchen` env's 30-d state) and add
# --policy.goal_features='[observation.goal]'.
type: quest_vqbet
n_obs_steps: 10
n_action_steps: 1
temporal_ensemble: true
tokenizer:
  type: rvq
  chunk_size: 1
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
tokenizer_steps: 20000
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
offset_loss_weight: 100.0
temperature: 1.0
optimizer_lr: 5.5e-5
optimizer_weight_decay: 2.0e-4
optimizer_tokenizer_lr: 1.0e-3
optimizer_tokenizer_weight_decay: 1.0e-4
scheduler_min_lr_ratio: 1.0
