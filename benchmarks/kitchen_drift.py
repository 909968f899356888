"""Why a Kitchen policy fails: open-loop fit against closed-loop drift, for one checkpoint of benchmarks/kitchen.py.

    python benchmarks/kitchen_drift.py --checkpoint W/kitchen_state_quick/quest_vqbet_seed0/checkpoints/last/pretrained_model \
        --dataset W/kitchen_state_200demos

Open loop: the policy's actions on the demonstrations' own observations (select_action, its queue replanning as in
an evaluation) against the recorded ones, mean absolute error in the env's action units, beside the error of
always predicting the mean action. Closed loop: rollouts in the env from evaluation seeds, and at every step the
distance of the observed 30-d state to the nearest recorded frame (RMS over the dimensions, each scaled by its
standard deviation over the recording), beside the same distance for held-out demonstrations (each episode against
all others). A policy that fits open loop but drifts far beyond the held-out distance meets states its data never
shows: compounding error, not underfitting.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.utils import preprocess_observation

from lerobot_quest.data.kitchen import KITCHEN_EPISODE_LENGTH
from lerobot_quest.envs.kitchen import (KITCHEN_SPLIT_STATE, KitchenEnvConfig, joint_positions,
                                       kitchen_task_description)

import harness

EVAL_SEED = 1000  # benchmarks/suite.py's first evaluation seed
CHECK_STEPS = (20, 60, 120, 240)  # and the last step


def nearest(frames: np.ndarray, states: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Each state's scaled RMS distance to its nearest frame."""
    return np.array([np.sqrt((((frames - s) / scale) ** 2).mean(1)).min() for s in states])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--dataset", type=Path, required=True, help="the recording the checkpoint was trained on")
    parser.add_argument("--episodes", type=int, default=6, help="demonstrations replayed open loop, and held out")
    parser.add_argument("--rollouts", type=int, default=2, help="closed-loop episodes (seeds 1000+)")
    parser.add_argument("--rollout-length", type=int, default=KITCHEN_EPISODE_LENGTH, help="steps a rollout")
    parser.add_argument("--out", type=Path, help="write the numbers as JSON here")
    args = parser.parse_args()
    torch.manual_seed(0)
    policy, pre, post = harness.load_policy(args.checkpoint)
    dataset = LeRobotDataset(f"local/{args.dataset.name}", root=args.dataset)
    columns = dataset.hf_dataset.with_format("numpy")
    frames = joint_positions(np.asarray(columns["observation.state"]),
                             np.asarray(columns["observation.environment_state"]))
    episode_of = np.asarray(columns["episode_index"])
    scale = frames.std(0) + 1e-3
    mean_action = torch.as_tensor(dataset.meta.stats["action"]["mean"], dtype=torch.float32)
    chosen = np.random.default_rng(0).choice(dataset.meta.total_episodes, args.episodes, replace=False)

    errors, baseline, held_out = [], [], []
    for episode in chosen:
        held_out.append(nearest(frames[episode_of != episode], frames[episode_of == episode], scale))
        policy.reset()
        for index in np.flatnonzero(episode_of == episode):
            item = dataset[int(index)]
            batch = {k: v.unsqueeze(0) for k, v in item.items() if k.startswith("observation.")}
            with torch.no_grad():
                action = post(policy.select_action(pre({**batch, "task": [item["task"]]})))[0]
            errors.append((action - item["action"]).abs().mean().item())
            baseline.append((mean_action - item["action"]).abs().mean().item())

    env_cfg = KitchenEnvConfig(obs_type=KITCHEN_SPLIT_STATE, episode_length=args.rollout_length)
    env = next(iter(next(iter(env_cfg.create_envs(n_envs=1).values())).values()))
    drift = []
    for seed in range(EVAL_SEED, EVAL_SEED + args.rollouts):
        observation, _ = env.reset(seed=[seed])
        policy.reset()
        states = []
        for _ in range(args.rollout_length):
            batch = preprocess_observation(observation)
            states.append(joint_positions(batch["observation.state"][0].numpy(),
                                          batch["observation.environment_state"][0].numpy()))
            with torch.no_grad():
                action = post(policy.select_action(pre({**batch, "task": [kitchen_task_description()]})))
            observation, *_ = env.step(action.numpy())
        drift.append(nearest(frames, np.stack(states), scale))
    env.close()

    held = np.concatenate(held_out)
    result = {"checkpoint": str(args.checkpoint), "open_loop_mae": float(np.mean(errors)),
              "mean_action_mae": float(np.mean(baseline)), "frames": len(errors),
              "held_out_distance": {"mean": float(held.mean()), "p90": float(np.percentile(held, 90))},
              "rollout_distance": {step: float(np.mean([d[step] for d in drift]))
                                   for step in (*CHECK_STEPS, args.rollout_length - 1) if step < args.rollout_length}}
    print(f"open loop: |action - recorded| {result['open_loop_mae']:.3f} (the mean action: "
          f"{result['mean_action_mae']:.3f}) over {len(errors)} frames of {args.episodes} demonstrations")
    print(f"nearest recorded frame: held-out demonstrations {held.mean():.2f} (p90 {np.percentile(held, 90):.2f}); "
          f"rollouts ({args.rollouts}) at step " + ", ".join(f"{s}: {d:.2f}" for s, d in
                                                             result["rollout_distance"].items()))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
