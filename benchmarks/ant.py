"""Multimodal Ant: quest and quest_vqbet against LeRobot's diffusion and ACT (VQ-BeT's protocol).

The demonstrations are our model-predictive expert's (`lerobot-quest-generate --env=ant_multimodal`: the four
corners in one of the 24 orders drawn uniformly per episode); every peer trains on the same ones for the same
epochs and is evaluated by LeRobot's evaluator on `--env.type=ant_multimodal` (1200 steps) on the same seeded
episodes. The goal order is read off the reached-goal flags the env observes.

    .venv/bin/python benchmarks/ant.py --work-dir W --record-only    # the demonstrations (~1 h)
    .venv/bin/python benchmarks/ant.py --work-dir W --peers quest_vqbet --only-seeds 0

Writes benchmarks/results/ant[_<mode>].{md,json,png} and <name>_curve.png (benchmarks/suite.py).
"""

from __future__ import annotations

import numpy as np
from kitchen import ACT, DIFFUSION, PAPER_SOURCE, PRESETS, QUEST_OFFSET, REPLAN
from suite import Budget, MultiGoal, Spec, main

from lerobot_quest.envs.ant import ANT_EPISODE_LENGTH, ANT_GOALS, AntMultimodalEnvConfig

PEERS = {"quest": (f"--policy=include {PRESETS / 'quest_cpu.yaml'}",),
         "quest_vqbet": (f"--policy=include {PRESETS / 'quest_vqbet_ant.yaml'}",),
         "diffusion": DIFFUSION, "act": ACT}
# 200 demonstrations are ~126k frames (~630 steps each): 2k updates an epoch at batch 64, against Kitchen's 680, so
# the quick mode trains 4 epochs (one on the tokenizer); quest_vqbet's preset sees a window of 100 frames.
MODES = {"quick": Budget(demos=200, epochs=4, tokenizer_epochs=1, batch_size=64, episodes=50, curve_every=2,
                         record_workers=2)}
# The paper's window of 100 frames makes a prior update ~3.7 s on one CPU core (a 6-layer GPT over 110 tokens, and
# 100 frames loaded a sample): quest_vqbet seeing the last 10, as on Kitchen, is what this CPU can train.
# With it, the prior's learning rate 10x the paper's (as Kitchen's quest_vqbet_lr10x: the paper's 5.5e-5 is for 300
# epochs at batch 2048).
OBS10 = ("--policy.n_obs_steps=10",)
ABLATIONS = {"quest_vqbet_obs10": ("quest_vqbet", OBS10),
             "quest_vqbet_obs10_lr10x": ("quest_vqbet", (*OBS10, "--policy.optimizer_lr=5.5e-4")), **QUEST_OFFSET}


def goal_flags(columns: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The env's reached-goal flags, and each corner's distance from the torso."""
    xy = columns["observation.state"][:, :2]
    return columns["observation.environment_state"], np.linalg.norm(xy[:, None] - np.array(ANT_GOALS)[None], axis=2)


SPECS = {"ant": Spec(name="ant", title="Multimodal Ant", recipe={"env": "ant_multimodal", "seed": 0},
                     episode_length=ANT_EPISODE_LENGTH,
                     env=lambda length: AntMultimodalEnvConfig(episode_length=length), peers=PEERS, modes=MODES,
                     metrics=MultiGoal(goal_flags, n_goals=4, n_orders_from=4), paper_source=PAPER_SOURCE,
                     # VQ-BeT paper Table 2 (unconditional); Table 9: VQ-BeT's p4-entropy 4.20 bits.
                     paper={"VQ-BeT": 3.22, "DiffusionPolicy-T": 2.90, "DiffusionPolicy-C": 3.12, "BeT": 2.73},
                     target=2.8, ablations=ABLATIONS, inference_ablations=REPLAN)}

if __name__ == "__main__":
    main(SPECS, __doc__)
