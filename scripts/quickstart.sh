#!/usr/bin/env bash
# The main job on an embedded default, from a fresh machine:
#   1. record MetaWorld scripted-expert demonstrations as a LeRobotDataset (lerobot-quest-generate),
#   2. train QueST through both stages with lerobot-train (CPU preset configs/policy/quest_cpu.yaml),
#   3. evaluate it with lerobot-eval on the state-based MetaWorld env and print the success rates.
# Budget: 5 tokenizer + 15 prior epochs of the ~9.7k recorded frames at batch 32 (1500 + 4500 steps). The
# evaluation records its rollouts as a LeRobotDataset (--eval.recording=true) instead of rendering 10 videos,
# which takes ~10x longer than the rollouts themselves with software OpenGL; all episodes of a task run in one
# batch (LeRobot 0.6.1's recording cannot take a second batch of the same task: its folders already exist).
# Environment overrides: TASKS, EPISODES, STEPS, TOKENIZER_STEPS, EVAL_EPISODES, OUT.
# Each stage prints its wall time as it ends (benchmarks/quickstart.py reads those lines).
set -euo pipefail
cd "$(dirname "$0")/.."
stage() { local name=$1 start=$SECONDS; shift; "$@"; echo "quickstart: $name took $((SECONDS - start)) s"; }
start=$SECONDS
source scripts/setup.sh metaworld
echo "quickstart: setup took $((SECONDS - start)) s"

TASKS=${TASKS:-button-press-v3,reach-v3,door-open-v3}
EPISODES=${EPISODES:-50}
STEPS=${STEPS:-6000}
TOKENIZER_STEPS=${TOKENIZER_STEPS:-1500}
EVAL_EPISODES=${EVAL_EPISODES:-10}
OUT=${OUT:-outputs/quickstart}

rm -rf "$OUT/train" "$OUT/eval"
stage generate lerobot-quest-generate --env=metaworld --tasks="[$TASKS]" --episodes_per_task="$EPISODES" \
  --root="$OUT/data" --repo_id=local/quickstart --overwrite=true
stage train lerobot-train --policy="include configs/policy/quest_cpu.yaml" --policy.tokenizer_steps="$TOKENIZER_STEPS" \
  --dataset.repo_id=local/quickstart --dataset.root="$OUT/data" \
  --steps="$STEPS" --batch_size=32 --num_workers=1 --log_freq=500 --save_freq="$STEPS" \
  --output_dir="$OUT/train"
stage eval lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --policy.device=cpu \
  --env="include configs/env/metaworld_state.yaml" --env.task="$TASKS" \
  --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size="$EVAL_EPISODES" --eval.use_async_envs=false --eval.recording=true \
  --output_dir="$OUT/eval"
python scripts/eval_summary.py "$OUT/eval/eval_info.json" "$TASKS"
