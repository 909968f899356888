"""QueST's transfer protocol on LIBERO-spatial: pretrain on 8 of its 10 tasks, fine-tune 5-shot on the other 2.

Every peer is pretrained once (lerobot-train seed 0) on our expert's demonstrations of tasks 0-7, as the multitask
benchmark trains (`libero_multitask.py`: the same peers, cameras, state and task strings); then, for each seed,
fine-tuned from that checkpoint (`--policy.path`) on 5 demonstrations of each held-out task (8: the bowl next to
the plate, 9: on the wooden cabinet), recorded afresh for the seed, and evaluated by LeRobot's evaluator on those
two tasks from LIBERO's shipped init states. quest fine-tunes as the authors' LIBERO recipe (its prior, and its
decoder through the L1 of decoded predicted codes, weight 10: paper §4.2, Table 7); the others as LeRobot
fine-tunes (every weight). The paper's protocol is LIBERO-90 -> LIBERO-LONG; this is its shape at a CPU's size.

    .venv/bin/python benchmarks/libero_transfer.py --work-dir W --record-only                  # the demonstrations
    .venv/bin/python benchmarks/libero_transfer.py --work-dir W --peers quest --only-seeds 0   # a piece of it

Needs the `[libero]` extra and `lerobot-quest-libero-setup` once. Writes benchmarks/results/libero_spatial_transfer
.{md,json,png} and its _curve.png (benchmarks/suite.py).
"""

from __future__ import annotations

import functools

from harness import QUEST_FINETUNE
from kitchen import QUEST_OFFSET
from libero_multitask import EPISODE_LENGTH, PEERS, SUITE, libero_env
from suite import Budget, Spec, TaskSuccess, Transfer, main

PRETRAIN_TASKS, HELD_OUT = tuple(range(8)), (8, 9)
# 10 demonstrations a pretraining task (80, ~11k frames: 6 epochs are ~2,100 updates), 5 a held-out task per seed.
MODES = {"quick": Budget(demos=10, epochs=6, tokenizer_epochs=2, batch_size=32, episodes=10, curve_every=0,
                         seeds=3, eval_batch=5, save_every=2, record_workers=2, num_workers=0, shots=5,
                         finetune_epochs=20, finetune_save_every=5)}
# QueST paper, Table 8 (LIBERO-90 -> LIBERO-LONG, 5-shot): the mean of its per-task success rates, in % (ACT: of
# the 8 tasks it reports).
PAPER = {"QueST": 67.3, "VQ-BeT": 36.5, "Diffusion Policy": 53.3, "ACT": 42.0}
NAME = f"{SUITE}_transfer"

SPECS = {NAME: Spec(
    name=NAME, title="LIBERO-spatial transfer: pretrained on tasks 0-7, 5-shot on tasks 8-9 (two cameras + state)",
    recipe={"env": "libero", "suite": SUITE, "task_ids": list(PRETRAIN_TASKS), "seed": 0},
    episode_length=EPISODE_LENGTH, env=functools.partial(libero_env, HELD_OUT), peers=PEERS, modes=MODES,
    metrics=TaskSuccess({i: f"task {i}" for i in HELD_OUT}), paper=PAPER,
    paper_source="QueST paper, Table 8 (pretrained on LIBERO-90, 5-shot on LIBERO-LONG's 10 tasks, mean success %; "
                 "50 human demonstrations a pretraining task, GPU budgets)",
    # The bars: quest >= quest_vqbet - 1 std and >= the LeRobot peers + 10 points; no absolute one.
    target=None, target_peer="quest", margin=10.0, ablations=QUEST_OFFSET,
    transfer=Transfer(recipe={"env": "libero", "suite": SUITE, "task_ids": list(HELD_OUT)},
                      flags={"quest": QUEST_FINETUNE}),
    notes=f"Pretraining tasks {PRETRAIN_TASKS[0]}-{PRETRAIN_TASKS[-1]} of {SUITE}, held out {HELD_OUT[0]} and "
          f"{HELD_OUT[1]}; every demonstration on a sampled layout, the evaluation on LIBERO's shipped init "
          "states 0..n-1.")}

if __name__ == "__main__":
    main(SPECS, __doc__)
