"""Franka Kitchen, state and image: quest and quest_vqbet against LeRobot's diffusion and ACT (VQ-BeT's protocol).

The demonstrations are our scripted expert's (`lerobot-quest-generate --env=kitchen`: 4 of the 7 tasks, in one of
the 840 orders drawn uniformly per episode); every peer trains on the same ones for the same epochs and is
evaluated by LeRobot's evaluator on `--env.type=kitchen` (all seven tasks scored, as VQ-BeT evaluates) on the same
seeded episodes, as long as the recording's. The state setting records the 30 joint positions split into the
robot's (`observation.state`) and the objects' (`observation.environment_state`): LeRobot's diffusion and ACT refuse
inputs with neither an environment state nor a camera. The image setting adds the 112x112 camera to the 30-d state
(VQ-BeT's image Kitchen), from the same episodes (the expert reads the joint positions, never the camera).

    .venv/bin/python benchmarks/kitchen.py --work-dir W                      # state, quick mode
    .venv/bin/python benchmarks/kitchen.py --setting kitchen_image --work-dir W
    .venv/bin/python benchmarks/kitchen.py --work-dir W --peers quest_vqbet --only-seeds 0   # a piece of it

Writes benchmarks/results/<setting>[_<mode>].{md,json,png} and <name>_curve.png (benchmarks/suite.py).
"""

from __future__ import annotations

import harness
import numpy as np
from suite import Budget, MultiGoal, Spec, main

from lerobot_quest.data.kitchen import KITCHEN_EPISODE_LENGTH
from lerobot_quest.envs.kitchen import KITCHEN_SPLIT_STATE, KitchenEnvConfig, joint_positions, task_distances

PRESETS = harness.CONFIGS / "policy"
# LeRobot's peers as benchmarks/pusht.py configures them (diffusion's CPU-sized U-Net, ACT at half its width).
DIFFUSION = ("--policy.type=diffusion", "--policy.n_obs_steps=2", "--policy.horizon=16", "--policy.n_action_steps=8",
             "--policy.drop_n_last_frames=7", *harness.DIFFUSION_CPU_ARGS)
ACT = ("--policy.type=act", "--policy.chunk_size=16", "--policy.n_action_steps=8", "--policy.dim_model=256",
       "--policy.dim_feedforward=1600", "--policy.n_encoder_layers=2", "--policy.n_vae_encoder_layers=2")
CAMERA = ("--policy.pretrained_backbone_weights=null",)  # nothing downloaded: a ResNet-18 from scratch
PEERS = {"quest": (f"--policy=include {PRESETS / 'quest_cpu.yaml'}",),
         "quest_vqbet": (f"--policy=include {PRESETS / 'quest_vqbet_kitchen.yaml'}",),
         "diffusion": DIFFUSION, "act": ACT}
IMAGE_PEERS = {**PEERS, "diffusion": (*DIFFUSION, *CAMERA, "--policy.use_group_norm=true",
                                      "--policy.crop_shape=[100,100]"), "act": (*ACT, *CAMERA)}
# `long`: the same recording and tokenizer stage, three times the epochs (ACT rose from 0.10 to 0.98 tasks between
# quick mode's epochs 8 and 10; does quest rise too?).
MODES = {"quick": Budget(demos=200, epochs=10, tokenizer_epochs=2, batch_size=64, episodes=50, curve_every=4),
         "long": Budget(demos=200, epochs=30, tokenizer_epochs=2, batch_size=64, episodes=50, curve_every=10)}
# Image Kitchen at a capped budget: rendering the camera costs ~100 ms a step (recording and evaluation alike) and
# a camera frame through a ResNet-18 is most of an update, so a quarter of the demonstrations (the first 50 of the
# state recording's reset seeds) at batch 32, and 20 evaluation episodes a checkpoint.
IMAGE_MODES = {"quick": Budget(demos=50, epochs=10, tokenizer_epochs=2, batch_size=32, episodes=20, curve_every=5)}
# VQ-BeT paper Table 2 (unconditional, 566 human demonstrations); Table 9: VQ-BeT's p4-entropy 4.07 (image 3.32) bits.
PAPER = {"VQ-BeT": 3.66, "DiffusionPolicy-T": 3.44, "DiffusionPolicy-C": 2.62, "BeT": 3.07}
PAPER_IMAGE = {"VQ-BeT": 2.98, "DiffusionPolicy-T": 3.01, "DiffusionPolicy-C": 3.11, "BeT": 2.48}
PAPER_SOURCE = "VQ-BeT paper, Table 2 (expected goals of 4, on the released demonstrations)"


def task_flags(columns: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Each of the seven tasks judged by the env's own criterion on the frames' 30 joint positions."""
    distances = task_distances(joint_positions(columns["observation.state"],
                                               columns.get("observation.environment_state")))
    return distances < 1.0, distances


# Why ours fall behind ACT here (docs/benchmarks/kitchen_ant.md): a policy that sees its last 10 states can fit a
# smooth expert by continuing its motion, and then continues its own mistakes; quest_vqbet's prior learning rate
# (the paper's 5.5e-5 is for 1000 epochs at batch 2048, ~80k updates; the quick mode gives it 5.5k at batch 64);
# quest without VQ-BeT's offset head (`quest_offset`: +20 points on ML45, 3x PushT's coverage; shared with Ant).
QUEST_OFFSET = {"quest_offset": ("quest", ("--policy.offset_head=true",))}
ABLATIONS = {"quest_vqbet_obs1": ("quest_vqbet", ("--policy.n_obs_steps=1",)),
             "quest_vqbet_lr10x": ("quest_vqbet", ("--policy.optimizer_lr=5.5e-4",)), **QUEST_OFFSET}
# quest replans after 4 of its 16 actions where ACT executes 8: the same checkpoints replanning after 8 or 16.
# (The committed quest_replan8 / quest_replan16 results trained a run of their own with the flag, before inference
# ablations reused their peer's: n_action_steps is read at inference only.)
REPLAN = {f"{peer}_replan{k}": (peer, {"n_action_steps": k}) for peer in ("quest", "quest_offset") for k in (8, 16)}


def spec(name: str, obs_type: str, peers: dict, modes: dict, paper: dict, title: str) -> Spec:
    return Spec(name=name, title=title, recipe={"env": "kitchen", "obs_type": obs_type, "seed": 0},
                episode_length=KITCHEN_EPISODE_LENGTH,
                env=lambda length: KitchenEnvConfig(obs_type=obs_type, episode_length=length),
                peers=peers, modes=modes, metrics=MultiGoal(task_flags, n_goals=4, n_orders_from=7), paper=paper,
                paper_source=PAPER_SOURCE, target=3.0, ablations=ABLATIONS, inference_ablations=REPLAN,
                notes=f"Episodes of {KITCHEN_EPISODE_LENGTH} steps, recording and evaluation alike (the env's "
                      "default 280 would cut 5 % of the expert's 4-task episodes short).")


SPECS = {
    "kitchen_state": spec("kitchen_state", KITCHEN_SPLIT_STATE, PEERS, MODES, PAPER, "Franka Kitchen, state"),
    "kitchen_image": spec("kitchen_image", "pixels_state", IMAGE_PEERS, IMAGE_MODES, PAPER_IMAGE,
                          "Franka Kitchen, image (112x112 camera + 30-d state)"),
}

if __name__ == "__main__":
    main(SPECS, __doc__)
