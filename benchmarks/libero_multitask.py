"""LIBERO-spatial multitask from the two cameras + state: quest and quest_vqbet against LeRobot's diffusion and ACT.

The demonstrations are our scripted expert's (`lerobot-quest-generate --env=libero`: pick the black bowl, place it
on the plate), recorded on freshly sampled layouts (reset seeds 10^6+); every peer trains one policy on all the
tasks' episodes (conditioned on the task string, as LeRobot's LIBERO datasets are) for the same epochs and is
evaluated by LeRobot's evaluator on `--env.type=libero` with LIBERO's shipped init states (episode k: init state k,
seed 1000 + k): the scenes evaluated are never the ones recorded. Success is the env's own `is_success`.

A CPU renders a step of the two 128x128 cameras in ~0.3 s, so the quick mode is small: 3 of the suite's 10 tasks,
20 demonstrations and 10 evaluation episodes a task (the issue's 50 would take ~2.5 CPU-hours per checkpoint).

    .venv/bin/python benchmarks/libero_multitask.py --work-dir W                      # quick mode
    .venv/bin/python benchmarks/libero_multitask.py --work-dir W --peers act --only-seeds 0   # a piece of it

Needs the `[libero]` extra and `lerobot-quest-libero-setup` once. Writes benchmarks/results/libero_spatial.{md,json,
png} and libero_spatial_curve.png (benchmarks/suite.py).
"""

from __future__ import annotations

import functools

from kitchen import ACT, CAMERA, DIFFUSION, PRESETS, QUEST_OFFSET
from suite import Budget, Spec, TaskSuccess, main

from lerobot.envs.configs import LiberoEnv

SUITE, TASK_IDS, IMAGE_SIZE = "libero_spatial", (0, 1, 2), 128
# LeRobot's TASK_SUITE_MAX_STEPS for libero_spatial: the expert's limit and lerobot-eval's alike.
EPISODE_LENGTH = 280
PEERS = {"quest": (f"--policy=include {PRESETS / 'quest_libero.yaml'}",),
         "quest_vqbet": ("--policy.type=quest_vqbet",),
         "diffusion": (*DIFFUSION, *CAMERA, "--policy.use_group_norm=true", "--policy.crop_shape=[116,116]"),
         "act": (*ACT, *CAMERA)}
# Two trainings share the 2 cores (one each): the loader decodes in the training process (num_workers=0);
# checkpoints every 2 epochs let a run stopped with the session resume.
MODES = {"quick": Budget(demos=20, epochs=6, tokenizer_epochs=2, batch_size=32, episodes=10, curve_every=0,
                         seeds=3, eval_batch=5, save_every=2, record_workers=2, num_workers=0)}
# QueST paper, Table 10 (LIBERO-90 multitask): the mean of its 90 per-task success rates, in %.
PAPER = {"QueST": 89.5, "VQ-BeT": 80.1, "Diffusion Policy": 75.4, "ACT": 47.7}


def libero_env(task_ids: tuple[int, ...], length: int) -> LiberoEnv:
    """What `lerobot-eval --env.type=libero` evaluates on: the suite's tasks, LIBERO's shipped init states."""
    return LiberoEnv(task=SUITE, task_ids=list(task_ids), observation_height=IMAGE_SIZE, observation_width=IMAGE_SIZE,
                     episode_length=length)


SPECS = {SUITE: Spec(
    name=SUITE, title="LIBERO-spatial multitask (two 128x128 cameras + state)",
    recipe={"env": "libero", "suite": SUITE, "task_ids": list(TASK_IDS), "seed": 0},
    episode_length=EPISODE_LENGTH,
    env=functools.partial(libero_env, TASK_IDS),
    peers=PEERS, modes=MODES, metrics=TaskSuccess({i: f"task {i}" for i in TASK_IDS}), paper=PAPER,
    paper_source="QueST paper, Table 10 (LIBERO-90 multitask, mean success % over its 90 tasks; 50 human "
                 "demonstrations a task, GPU budgets)",
    target=80.0, target_peer="quest", margin=10.0,
    # quest with VQ-BeT's offset head (the transfer protocol names it; on ML45 and Kitchen it moved most).
    ablations=QUEST_OFFSET,
    notes=f"Tasks {', '.join(map(str, TASK_IDS))} of {SUITE} (the bowl between the plate and the ramekin, next to "
          "the ramekin, from the table centre: docs/data.md); recorded on sampled layouts, evaluated on LIBERO's "
          "shipped init states 0..n-1.")}

if __name__ == "__main__":
    main(SPECS, __doc__)
