"""MetaWorld multitask and few-shot benchmark: quest and quest_vqbet against LeRobot's diffusion, same data and budget.

Protocol (QueST paper §5.2-5.3, scaled to the machine): scripted-expert demonstrations of ML45 training tasks
(state inputs: the 39-d MetaWorld state and the hand/gripper position), one task-conditioned multitask
policy per peer trained with `lerobot-train` for the same number of steps at the same batch size, evaluated on
every task with seeded episodes; then each pretrained checkpoint is fine-tuned (`--policy.path`) on 5
demonstrations of each held-out task and evaluated on those, once per few-shot seed (`seeds`: seed s draws other
demonstrations, fine-tunes with another seed and evaluates other episodes; tables give mean ± std across seeds,
the last checkpoint, and the best of the few-shot checkpoints beside it, labelled). The medium, large and full
modes hold out the authors' five tasks (their ML45_PRISE split: box-close, disassemble, hand-insert,
pick-place-wall, stick-pull); large and full pretrain on the other 45. LeRobot's `vqbet` needs exactly one camera,
so it cannot take these state inputs (see `benchmarks/vqbet_comparison.py` for it on pixels).

`--obs-type pixels_robot_state` runs the same protocol from the camera, as the QueST authors observe MetaWorld:
the corner2 camera (`--image-size`, default 128, theirs) and the hand position + gripper of this and the previous
frame, no object or goal state, in the demonstrations and in the evaluation env alike. `--shots 0` leaves out
the few-shot part (multitask only). `--replan-ablation K` adds rows of quest's checkpoints evaluated replanning K
times a chunk (quick mode: 2; 16 = after every action of quest_cpu.yaml's chunk), multitask and few-shot.
`--pretrain-seed S` pretrains with lerobot-train seed S (default 0) on the same demonstrations and evaluation
episodes, kept as runs of their own beside seed 0's: a second pretraining seed for the multitask spread.
`--combine A.json B.json ... --name N` trains nothing: it writes the tables of separate calls' results files (the
same demonstrations and evaluation episodes; budgets and pretraining seeds may differ), each peer's runs at one
budget a row with mean ± std over their pretraining seeds. `--num-workers K` gives lerobot-train K loader
processes: a run alone on the 2 cores loads its batches beside its updates (LeRobot diffusion: 0.38 s a step
instead of 1.4 here).

Budgets are in epochs of the dataset they train on (the authors count epochs): the two-stage peers spend
`tokenizer_epochs` on their tokenizer and `prior_epochs` on the prior, the others train for the sum. Every
`curve_every` epochs a checkpoint is saved, and each one past the tokenizer stage is evaluated: success
against epochs, one line per peer (is the peer still improving at the end of its budget?).

    .venv/bin/python benchmarks/metaworld_ml45.py             # quick mode (default; ~25-35 min on 2 idle cores)
    .venv/bin/python benchmarks/metaworld_ml45.py --medium    # 5 tasks x 50 demos, 3 few-shot seeds (~2 h, see MODES)
    .venv/bin/python benchmarks/metaworld_ml45.py --large --peers quest --work-dir W   # 45 tasks, hours, in pieces
    .venv/bin/python benchmarks/metaworld_ml45.py --full      # the paper's 45 tasks x 100 demos, paper-sized QueST
    .venv/bin/python benchmarks/metaworld_ml45.py --medium --obs-type pixels_robot_state --shots 0   # from the camera

Everything is kept in a `--work-dir` (recordings, runs, and each evaluation beside its checkpoint): a run that
stops continues where it stopped (a training run from its last checkpoint), and peers can run in separate
processes, then one last call with every peer writes the tables from what is kept. Processes on one work dir
wait for each other's runs rather than redo them; `--jobs N` fine-tunes a peer's few-shot seeds in N processes
(one core each).

Writes benchmarks/results/<name>.{md,json,png} and <name>_curve.png; <name> is
metaworld_ml45[_<mode>][_<obs type>] unless `--name` says otherwise.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import multiprocessing
import shutil
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import harness

from lerobot_quest.envs.common import has_camera
from lerobot_quest.envs.metaworld import METAWORLD_OBS_TYPES, MetaWorldStateEnvConfig
from lerobot_quest.extras import pyplot

SEED = 0
EVAL_SEED = 1000
SHOT_SEED = 1
PAPER = {"multitask": 91.7, "fewshot": 71.9}  # QueST on ML45 (paper Fig. 3), for reference
TARGETS = {"multitask": 90.0, "reach": 80.0, "fewshot": 72.0, "margin": 10.0}
# issue 19: quest multitask from the authors' camera observation (5 tasks, no object state).
CAMERA_MULTITASK_TARGET = 85.0

# The QueST authors' few-shot split, ML45_PRISE (quest/utils/metaworld_utils.py; "all our results are based on
# PRISE version", pairlab/QueST issue #3): pretraining on 45 of MetaWorld's 50 tasks, few-shot on the other 5.
ML45_PRISE_HELD_OUT = ("box-close-v3", "disassemble-v3", "hand-insert-v3", "pick-place-wall-v3", "stick-pull-v3")
ML45_PRISE_TRAIN = (
    "assembly-v3", "basketball-v3", "bin-picking-v3", "button-press-topdown-v3", "button-press-topdown-wall-v3",
    "button-press-v3", "button-press-wall-v3", "coffee-button-v3", "coffee-pull-v3", "coffee-push-v3",
    "dial-turn-v3", "door-close-v3", "door-lock-v3", "door-open-v3", "door-unlock-v3", "drawer-close-v3",
    "drawer-open-v3", "faucet-close-v3", "faucet-open-v3", "hammer-v3", "handle-press-side-v3", "handle-press-v3",
    "handle-pull-side-v3", "handle-pull-v3", "lever-pull-v3", "peg-insert-side-v3", "peg-unplug-side-v3",
    "pick-out-of-hole-v3", "pick-place-v3", "plate-slide-back-side-v3", "plate-slide-back-v3",
    "plate-slide-side-v3", "plate-slide-v3", "push-back-v3", "push-v3", "push-wall-v3", "reach-v3",
    "reach-wall-v3", "shelf-place-v3", "soccer-v3", "stick-push-v3", "sweep-into-v3", "sweep-v3",
    "window-close-v3", "window-open-v3",
)


@dataclass(frozen=True)
class Mode:
    tasks: tuple[str, ...]
    held_out: tuple[str, ...]
    demos: int  # scripted demonstrations per training task
    tokenizer_epochs: int  # two-stage peers: epochs on the tokenizer, then prior_epochs on the prior
    prior_epochs: int
    batch_size: int
    episodes: int  # multitask evaluation episodes per task
    shots: int
    finetune_epochs: int  # epochs of the few-shot data, from the multitask checkpoint
    quest_preset: str
    curve_every: int = 0  # evaluate a checkpoint every this many epochs past the tokenizer stage (0: the last)
    save_every: int = 0  # save a checkpoint every this many epochs, to resume from (0: curve_every's)
    # Few-shot seeds: seed s draws other demonstrations of the held-out tasks, fine-tunes with another seed and
    # evaluates on other episodes; the tables give mean and std across seeds.
    seeds: int = 1
    shot_episodes: int = 0  # few-shot evaluation episodes per held-out task (0: `episodes`)
    finetune_curve_every: int = 0  # evaluate a few-shot checkpoint every this many epochs (0: the last)
    # Few-shot ablations, each a row fine-tuned from its peer's checkpoint (FINETUNE_VARIANTS).
    finetune_variants: tuple[str, ...] = ()
    # Also evaluate quest replanning this many times a chunk, as an ablation row (0: no row; its chunk size: replan
    # after every action). The main rows replan REPLAN (4) times a chunk.
    replan_ablation: int = 2
    episode_length: int = 200  # evaluation steps before an episode counts as failed
    demo_length: int = 200  # expert steps before a demonstration counts as failed (and is not kept)
    demo_noise: float = 0.1  # std of the Gaussian noise on the expert's actions (the authors': 0.2)
    diffusion_args: tuple[str, ...] = field(default_factory=tuple)
    obs_type: str = "state"  # what the demonstrations record and the evaluation env returns (--obs-type)
    image_size: int = 128  # camera size of the pixels_* obs types (the authors': 128)
    # lerobot-train's seed of the multitask pretraining; another seed is another run (and its own few-shot runs) in
    # the same --work-dir, on the same demonstrations and evaluation episodes.
    pretrain_seed: int = 0
    # lerobot-train's data loader processes (its --num_workers): a run alone on the machine loads its batches
    # beside the updates instead of between them (LeRobot's loader takes 0.3-0.7 s a batch here). Another value is
    # another lerobot-train command, so a kept run is reused only at the value it was trained with.
    num_workers: int = 0


QUICK_TASKS = ("button-press-v3", "reach-v3", "door-open-v3", "drawer-close-v3", "plate-slide-v3")
MODES = {
    # ~3 tokenizer + ~4.5 prior epochs of 100 demos (1500 steps at batch 32), 17 few-shot epochs (400 steps), on two
    # of MetaWorld's own ML45 test tasks, one seed.
    "quick": Mode(tasks=QUICK_TASKS, held_out=("door-lock-v3", "door-unlock-v3"), demos=20, tokenizer_epochs=3,
                  prior_epochs=4, batch_size=32, episodes=10, shots=5, finetune_epochs=17,
                  quest_preset="quest_cpu.yaml", diffusion_args=harness.DIFFUSION_CPU_ARGS),
    # Sized for the 2-core machine (about 2 h with the peers split over two processes, see
    # docs/benchmarks/metaworld.md): 250 demos (~16k frames, ~500 steps per epoch at batch 32), 3 + 9 epochs;
    # few-shot on the authors' 5 held-out tasks with 3 seeds, 40 epochs (60 and 200 gave the same success on
    # door-lock/unlock, docs/benchmarks/archive.md).
    "medium": Mode(tasks=QUICK_TASKS, held_out=ML45_PRISE_HELD_OUT, demos=50, tokenizer_epochs=3,
                   prior_epochs=9, batch_size=32, episodes=10, shots=5, finetune_epochs=40,
                   quest_preset="quest_cpu.yaml", curve_every=3, seeds=3, finetune_curve_every=20,
                   finetune_variants=("no_decoder_l1",), replan_ablation=0,
                   diffusion_args=harness.DIFFUSION_TINY_ARGS),
    # The authors' split and protocol at the size of 2 cores: the 45 training tasks x 20 demonstrations (69k
    # frames, 2170 steps an epoch at batch 32), so that 3 + 6 epochs of a two-stage peer fit about an hour; their
    # demonstration noise and episode length; 20 episodes per training task, 50 per held-out task, 3 seeds, 60
    # few-shot epochs (a checkpoint every 20; the 25 demonstrations are ~2.9k frames, ~90 steps an epoch). Several
    # hours: run it in pieces with a kept --work-dir.
    "large": Mode(tasks=ML45_PRISE_TRAIN, held_out=ML45_PRISE_HELD_OUT, demos=20, tokenizer_epochs=3,
                  prior_epochs=6, batch_size=32, episodes=20, shots=5, finetune_epochs=60,
                  quest_preset="quest_cpu.yaml", curve_every=3, seeds=3, shot_episodes=50, finetune_curve_every=20,
                  finetune_variants=("no_decoder_l1",), replan_ablation=0, episode_length=500, demo_length=500,
                  demo_noise=0.2, diffusion_args=harness.DIFFUSION_TINY_ARGS),
    # The paper's: 45 tasks x 100 demos, 100 epochs per stage and 200 few-shot epochs (the authors' train_*.yaml),
    # paper-sized QueST, 50 episodes a task, 5 seeds. A GPU's job.
    "full": Mode(tasks=ML45_PRISE_TRAIN, held_out=ML45_PRISE_HELD_OUT, demos=100, tokenizer_epochs=100,
                 prior_epochs=100, batch_size=64, episodes=50, shots=5, finetune_epochs=200,
                 quest_preset="quest_metaworld.yaml", curve_every=25, seeds=5, finetune_curve_every=20,
                 finetune_variants=("no_decoder_l1",), replan_ablation=0, episode_length=500, demo_length=500,
                 demo_noise=0.2),
}


def shot_seeds(seed: int) -> dict[str, int]:
    """The seeds of few-shot run `seed`: the held-out demonstrations' resets, fine-tuning, evaluation resets (each
    range disjoint from the others and from the training demonstrations' resets 0..3 x demos)."""
    return {"demos": SHOT_SEED + 100 * seed, "train": SEED + seed, "eval": EVAL_SEED + 1000 * seed}


class FinetuneVariant(NamedTuple):
    """A few-shot ablation (`--finetune-variants`): a row fine-tuned from the same checkpoint as its peer's."""

    peer: str  # the base peer it applies to (its pretraining variants included)
    label: str  # what the row changed, for the tables
    flags: tuple[str, ...]  # they replace the peer's few-shot flags (QUEST_FINETUNE for quest, none otherwise)


FINETUNE_VARIANTS = {
    # The decoder frozen, as the authors' README says for MetaWorld (l1_loss_scale 0).
    "no_decoder_l1": FinetuneVariant("quest", "no decoder fine-tuning", ()),
    "decoder_l1_encoded": FinetuneVariant("quest", "decoder fine-tuned on sampled and encoded codes",
                                          (*harness.QUEST_FINETUNE, "--policy.decoder_l1_codes=sampled+encoded")),
    # The prior kept; the held-out tasks' new embeddings trained (and the decoder).
    "task_only": FinetuneVariant("quest", "only task embeddings and decoder fine-tuned",
                                 (*harness.QUEST_FINETUNE, "--policy.stage2_trains=task")),
    # The authors' few-shot lr (train_fewshot.yaml: 1e-4, cosine to 1e-5); without it a run keeps its pretraining
    # preset's (quest_cpu.yaml: 5e-4). quest_vqbet fine-tunes at its own 5.5e-5.
    "authors_lr": FinetuneVariant("quest", "fine-tuned at the authors' lr 1e-4 (the rest: the preset's 5e-4)",
                                  (*harness.QUEST_FINETUNE, "--policy.optimizer_lr=1e-4")),
    # The decoder's L1 ten times heavier, as heavy as quest_vqbet's offset loss (weight 100 on the same normalised
    # actions): does quest transfer better when its per-action correction weighs as much?
    "decoder_l1_100": FinetuneVariant("quest", "decoder L1 weight 100 (the rest: 10)",
                                      ("--policy.decoder_l1_weight=100",)),
    # The decoder L1's gradient passed to the prior too (straight-through), as quest_vqbet's offset loss reaches
    # its GPT: the one thing quest_vqbet's fine-tuning has that quest's has not (heads_only,
    # docs/benchmarks/metaworld.md).
    "decoder_l1_to_prior": FinetuneVariant("quest", "decoder L1 also trains the prior (straight-through codes)",
                                           (*harness.QUEST_FINETUNE, "--policy.decoder_l1_to_prior=true")),
    # quest_vqbet's per-action correction, its offset head, kept as pretrained: the counterpart of quest's frozen
    # decoder (is fine-tuning it what makes quest_vqbet transfer better?).
    "no_offset_loss": FinetuneVariant("quest_vqbet", "offset head not fine-tuned (offset loss 0)",
                                      ("--policy.offset_loss_weight=0",)),
    # The other half of that question: the GPT (and observation encoder) kept as pretrained, the code and offset
    # heads fine-tuned: how much of the transfer do the heads' new corrections carry alone?
    "heads_only": FinetuneVariant("quest_vqbet", "only the code and offset heads fine-tuned (GPT frozen)",
                                  ("--policy.stage2_trains=heads",)),
}


def finetune_args(name: str, checkpoint: Path, variant: str = "fewshot") -> list[str]:
    """lerobot-train flags of a few-shot run of peer `name` ("fewshot", or one of its FINETUNE_VARIANTS)."""
    if variant != "fewshot":
        flags = FINETUNE_VARIANTS[variant].flags
    else:
        flags = harness.QUEST_FINETUNE if harness.base_peer(name) == "quest" else ()
    return [f"--policy.path={checkpoint}", *flags]


PEERS = ("quest", "quest_vqbet", "diffusion")
ABLATIONS = tuple(harness.VARIANTS)  # run only when asked for with --peers


# LeRobot's diffusion from a camera: no ImageNet weights offline, so a ResNet-18 from scratch with GroupNorm.
DIFFUSION_CAMERA_ARGS = ("--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true")


def record(tasks: tuple[str, ...], episodes: int, root: Path, seed: int, mode: Mode) -> Path:
    """Scripted demonstrations with the mode's observation; the same recording in a kept `--work-dir` is reused."""
    settings = {"tasks": list(tasks), "episodes_per_task": episodes, "seed": seed, "noise": mode.demo_noise,
                "episode_length": mode.demo_length}
    if mode.obs_type != "state":
        settings.update(obs_type=mode.obs_type, image_size=mode.image_size)
    return harness.record(settings, root)[0]


def evaluate(checkpoint: Path, tasks: tuple[str, ...], mode: Mode, episodes: int, seed: int,
             replan: int | None = None) -> dict[str, float]:
    """Success per task, cached beside the checkpoint; `replan`: a QueST checkpoint replans after chunk_size /
    replan actions."""
    settings = {"tasks": list(tasks), "episodes": episodes, "seed": seed, "replan": replan,
                "episode_length": mode.episode_length, "obs_type": mode.obs_type, "image_size": mode.image_size}

    def run() -> dict[str, float]:
        env = MetaWorldStateEnvConfig(task=",".join(tasks), episode_length=mode.episode_length,
                                      obs_type=mode.obs_type, image_size=mode.image_size)
        overrides = None
        if replan is not None:
            chunk = json.loads((checkpoint / "config.json").read_text())["tokenizer"]["chunk_size"]
            overrides = {"n_action_steps": max(1, chunk // replan)}
        info = harness.evaluate(checkpoint, env, episodes, batch_size=min(episodes, 10), seed=seed,
                                policy_overrides=overrides)
        return harness.success_per_task(info, list(tasks))

    return harness.cached_json(checkpoint.parent / f"metaworld_eval_{harness.digest(settings)}.json", run)


def mean(values) -> float:
    values = list(values)
    return sum(values) / len(values)


def spread(values: list[float]) -> tuple[float, float | None]:
    """Mean and standard deviation across seeds (None with one seed)."""
    return mean(values), statistics.stdev(values) if len(values) > 1 else None


def shown(values: list[float]) -> str:
    average, std = spread(values)
    return f"{average:.1f}" if std is None else f"{average:.1f} ± {std:.1f}"


def run_dir(work: Path, name: str, mode: Mode) -> Path:
    """Where run `name` of the mode's pretraining seed is kept (seed 0: the name alone, as before the flag)."""
    return work / (f"{name}_pretrain{mode.pretrain_seed}" if mode.pretrain_seed else name)


def budget(mode: Mode, spe: int, shot_spe: int) -> str:
    text = (f"two-stage peers {mode.tokenizer_epochs} tokenizer + {mode.prior_epochs} prior epochs "
            f"({mode.tokenizer_epochs * spe} + {mode.prior_epochs * spe} lerobot-train steps at batch "
            f"{mode.batch_size}), the others {mode.tokenizer_epochs + mode.prior_epochs} epochs, lerobot-train seed "
            f"{mode.pretrain_seed}")
    if mode.shots:
        text += f"; few-shot {mode.finetune_epochs} epochs ({mode.finetune_epochs * shot_spe} steps)"
    return text


def inputs(mode: Mode) -> str:
    """The observation of the mode, in words."""
    if mode.obs_type == "pixels_robot_state":
        return (f"{mode.image_size}x{mode.image_size} corner2 camera + hand/gripper of this and the previous frame, "
                f"no object or goal state: the QueST authors' MetaWorld observation")
    if mode.obs_type == "pixels_state":
        return f"{mode.image_size}x{mode.image_size} corner2 camera + hand/gripper + the 39-d MetaWorld state"
    return "state inputs"


def shot_episodes(mode: Mode) -> int:
    return mode.shot_episodes or mode.episodes


def markdown(meta: dict, mode: Mode, results: dict) -> str:
    seeds = f"{mode.seeds} seed{'s' if mode.seeds > 1 else ''}"
    lines = [f"# MetaWorld multitask{' and few-shot' if mode.shots else ''} ({inputs(mode)})", "",
             harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: {len(mode.tasks)} ML45 training tasks x {mode.demos} scripted demonstrations "
             f"(expert noise {mode.demo_noise}, {meta['train_frames']} frames), {meta['budget']}; {mode.episodes} "
             f"seeded episodes of at most {mode.episode_length} steps per task"
             + (f"; few-shot: {mode.shots} demonstrations of each held-out task, fine-tuned from the multitask "
                f"checkpoint and evaluated on {shot_episodes(mode)} episodes per task, {seeds} (mean ± std across "
                f"seeds of the demonstrations, the fine-tuning and the evaluation episodes)" if mode.shots else "")
             + "." + ("" if has_camera(mode.obs_type) else " LeRobot vqbet: not run (needs exactly one camera)."), "",
             "## Multitask success (%)", ""]
    peers = list(results)
    multitask = {peer: results[peer]["multitask"] for peer in peers}
    multitask.update({f"{peer}, {variant_label(key)}": success for peer in peers
                      for key, success in results[peer]["variants"].items()})
    rows = [[task, *(c[task] for c in multitask.values())] for task in mode.tasks]
    rows.append(["**overall**", *(mean(c.values()) for c in multitask.values())])
    runs = {label: results[label.split(",")[0]]["train"] for label in multitask}
    rows.append(["final training loss", *(r["final_loss"] for r in runs.values())])
    rows.append(["train wall time (min)", *(r["wall_s"] / 60 for r in runs.values())])
    lines += harness.md_table(["task", *multitask], rows)
    epochs = sorted({e for p in peers for e in results[p]["curve"]}, key=float)
    if len(epochs) > 1:
        lines += ["", "## Multitask success (%) against training epochs", ""]
        rows = [[e, *(results[p]["curve"].get(e) for p in peers)] for e in epochs]
        lines += harness.md_table(["epochs", *peers], rows)
    if mode.shots:
        fewshot = fewshot_columns(results)
        lines += ["", f"## {mode.shots}-shot success on held-out tasks (%, {seeds}, last checkpoint)", ""]
        rows = [[task, *(shown([run["success"][task] for run in r]) for r in fewshot.values())]
                for task in mode.held_out]
        rows.append(["**overall**", *(shown(overall(r)) for r in fewshot.values())])
        rows.append(["best checkpoint (chosen on the evaluation episodes, as the paper picks among 10)",
                     *(shown(best(r)) for r in fewshot.values())])
        rows.append(["fine-tuning wall time (min, per seed)",
                     *(mean(run["train"]["wall_s"] / 60 for run in r) if r[0].get("train") else None
                       for r in fewshot.values())])
        lines += harness.md_table(["task", *fewshot], rows)
        epochs = sorted({e for r in fewshot.values() for run in r for e in run.get("curve", {})}, key=float)
        if len(epochs) > 1:
            lines += ["", f"## {mode.shots}-shot success (%, overall, {seeds}) against fine-tuning epochs", ""]
            rows = [[e, *(shown([run["curve"][e] for run in r]) if e in r[0].get("curve", {}) else None
                          for r in fewshot.values())] for e in epochs]
            lines += harness.md_table(["epochs", *fewshot], rows)
    lines += ["", "## Targets", ""]
    lines += harness.md_table(["target", "measured", "met"], targets(results, mode))
    lines += ["", f"Paper (QueST, ML45, 45 tasks x 100 demos, GPU): multitask {PAPER['multitask']} %, "
              f"5-shot {PAPER['fewshot']} %.", ""]
    return "\n".join(lines)


def fewshot_columns(results: dict) -> dict[str, list[dict]]:
    """The few-shot runs (one per seed) of every peer, each peer followed by its variants ("peer, what changed")."""
    return {peer if key == "fewshot" else f"{peer}, {variant_label(key)}": runs
            for peer, result in results.items() for key, runs in result["fewshot"].items()}


def overall(runs: list[dict]) -> list[float]:
    """Success over the held-out tasks, per seed."""
    return [mean(run["success"].values()) for run in runs]


def best(runs: list[dict]) -> list[float]:
    """Success of the best few-shot checkpoint, per seed (chosen on the evaluation episodes themselves)."""
    return [max(run["curve"].values()) if run.get("curve") else mean(run["success"].values()) for run in runs]


def target_row(name: str, measured: float, goal: float, text: str | None = None) -> list[object]:
    return [name, text or f"{measured:.1f}", "yes" if measured >= goal else "**no**"]


def targets(results: dict, mode: Mode) -> list[list[object]]:
    rows = []
    lerobot_peers = [p for p in results if not p.startswith("quest")]
    scores = {"multitask": {p: mean(r["multitask"].values()) for p, r in results.items()}}
    if mode.shots:
        scores["fewshot"] = {p: mean(overall(r["fewshot"]["fewshot"])) for p, r in results.items()}
    for setting, score in scores.items():
        best_peer = max((score[p] for p in lerobot_peers), default=None)
        for ours in ("quest", "quest_vqbet"):
            if ours in score and best_peer is not None:
                rows.append(target_row(f"{ours} {setting} >= best LeRobot peer + {TARGETS['margin']:.0f} points",
                                       score[ours], best_peer + TARGETS["margin"],
                                       f"{score[ours]:.1f} vs {best_peer:.1f}"))
    if "quest" not in results:
        return rows
    quest = results["quest"]
    goal = CAMERA_MULTITASK_TARGET if has_camera(mode.obs_type) else TARGETS["multitask"]
    rows.append(target_row(f"quest multitask >= {goal:.0f} %", scores["multitask"]["quest"], goal))
    if "reach-v3" in quest["multitask"]:
        rows.append(target_row(f"quest reach-v3 >= {TARGETS['reach']:.0f} %", quest["multitask"]["reach-v3"],
                               TARGETS["reach"]))
    if mode.shots:
        fewshot = overall(quest["fewshot"]["fewshot"])
        rows.append(target_row(f"quest few-shot >= {TARGETS['fewshot']:.0f} %", mean(fewshot), TARGETS["fewshot"],
                               shown(fewshot)))
        if "quest_vqbet" in results:
            other = overall(results["quest_vqbet"]["fewshot"]["fewshot"])
            average, std = spread(other)
            rows.append(target_row("quest few-shot >= quest_vqbet few-shot - 1 std", mean(fewshot),
                                   average - (std or 0), f"{shown(fewshot)} vs {shown(other)}"))
    return rows


# What results files must share to sit in one table (`--combine`): the demonstrations and the evaluation
# episodes. Their budgets and pretraining seeds may differ: those are what a combined table compares.
COMPARABLE = ("seed", "eval_seed", "tasks", "held_out", "demos", "demo_noise", "demo_length", "train_frames",
              "batch_size", "episodes", "episode_length", "shot_episodes", "obs_type", "image_size")
# What older files left out: the mode's fields that have defaults (files before --pretrain-seed pretrained at 0).
value = harness.meta_reader(Mode)


def epochs_label(meta: dict, peer: str) -> str:
    """A peer's pretraining budget in a results file, as a two-stage peer splits it or as the others train."""
    tokenizer, prior = value(meta, "tokenizer_epochs"), value(meta, "prior_epochs")
    two_stage = harness.base_peer(peer).startswith("quest")
    return f"{tokenizer} + {prior} epochs" if two_stage else f"{tokenizer + prior} epochs"


def combine(paths: list[Path]) -> tuple[dict, dict[str, dict]]:
    """The meta and runs of earlier calls, each peer's runs at one budget grouped over their pretraining seeds
    (`{"peer (budget)": {"peer": ..., "pretrain_seeds": [...], "runs": [result per seed]}}`), in the files' order;
    `combined_from` names the files. A pretraining in two files (the same multitask success: a later call
    fine-tuned from it) is one run with the few-shot runs of both. Files measured on other demonstrations or
    episodes are refused, and so is a run twice with other results (the same peer, budget and pretraining seed)."""
    loaded = harness.comparable_results(paths, "metaworld_ml45.py", COMPARABLE, value)
    shots = {value(payload["meta"], "shots") for payload in loaded} - {0}
    if len(shots) > 1:
        raise SystemExit(f"--combine: the files' few-shot runs take {sorted(shots)} demonstrations; one table "
                         "holds one number of shots")
    groups: dict[str, dict] = {}
    for path, payload in zip(paths, loaded):
        meta = payload["meta"]
        seed = value(meta, "pretrain_seed")
        for peer, result in payload["results"].items():
            label = f"{peer} ({epochs_label(meta, peer)})"
            group = groups.setdefault(label, {"peer": peer, "pretrain_seeds": [], "runs": []})
            if seed not in group["pretrain_seeds"]:
                group["pretrain_seeds"].append(seed)
                group["runs"].append(result)
                continue
            # The same pretraining seen by two calls (a later one fine-tuning from it): its few-shot runs joined,
            # where both have a variant's the one with more seeds (its first seeds the other's, reused).
            kept = group["runs"][group["pretrain_seeds"].index(seed)]
            joined = {key: max(kept["fewshot"].get(key, []), result["fewshot"].get(key, []), key=len)
                      for key in {**kept["fewshot"], **result["fewshot"]}}
            reused = all(list(map(measured, joined[key][:len(runs)])) == list(map(measured, runs))
                         for call in (kept, result) for key, runs in call["fewshot"].items())
            if kept["multitask"] != result["multitask"] or not reused:
                raise SystemExit(f"--combine: {path} has {label} at pretraining seed {seed} again (an earlier file "
                                 "has other results for it)")
            kept["fewshot"] = joined
    meta = harness.combined_meta(paths, loaded, shots=max(shots, default=0), peers=[g["peer"] for g in groups.values()],
                                 budget="each run's own (the tables)")
    return meta, groups


def measured(run: dict) -> dict:
    """A run's measurements, without how it was trained (wall time, paths): what a rerun of it reproduces."""
    return {key: v for key, v in run.items() if key != "train"}


def multitask_per_seed(group: dict) -> list[float]:
    """A group's multitask success over its tasks, one value per pretraining seed."""
    return [mean(r["multitask"].values()) for r in group["runs"]]


def pooled_fewshot(group: dict) -> dict[str, list[dict]]:
    """A group's few-shot columns (its own runs, then its variants'), each the runs of every few-shot seed of every
    pretraining seed."""
    columns: dict[str, list[dict]] = {}
    for result in group["runs"]:
        for key, runs in result["fewshot"].items():
            columns.setdefault("" if key == "fewshot" else variant_label(key), []).extend(runs)
    return columns


def combined_fewshot(groups: dict[str, dict]) -> dict[str, list[dict]]:
    """The few-shot columns of a combined table: every group's, then its variants' ("group, what changed")."""
    return {f"{label}, {key}" if key else label: runs for label, group in groups.items()
            for key, runs in pooled_fewshot(group).items()}


def combined_markdown(meta: dict, mode: Mode, groups: dict[str, dict]) -> str:
    files = ", ".join(f"`{Path(p).name}`" for p in meta["combined_from"])
    lines = [f"# MetaWorld multitask{' and few-shot' if mode.shots else ''} ({inputs(mode)}), combined", "",
             harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`, combined from {files}: {len(mode.tasks)} ML45 training tasks x {mode.demos} "
             f"scripted demonstrations (expert noise {mode.demo_noise}, {meta['train_frames']} frames), the same "
             f"{mode.episodes} seeded episodes of at most {mode.episode_length} steps per task in every file; each "
             "run's budget in its name, mean ± std over its pretraining seeds (lerobot-train's seed).", "",
             "## Multitask success (%) over pretraining seeds", ""]
    rows = []
    for label, group in groups.items():
        per_seed = multitask_per_seed(group)
        high = mean(sum(v >= 90 for v in r["multitask"].values()) for r in group["runs"])
        low = mean(sum(v <= 20 for v in r["multitask"].values()) for r in group["runs"])
        rows.append([label, ", ".join(map(str, group["pretrain_seeds"])), ", ".join(f"{v:.1f}" for v in per_seed),
                     f"**{shown(per_seed)}**", f"{high:g} / {low:g}",
                     ", ".join(f"{r['train']['wall_s'] / 60:.0f}" for r in group["runs"])])
    lines += harness.md_table(["run", "pretraining seeds", "overall per seed", "mean ± std",
                               f"tasks at >= 90 % / <= 20 % (of {len(mode.tasks)}, mean over seeds)",
                               "train wall (min, per seed)"], rows)
    lines += ["", "## Multitask success (%) per task, mean over pretraining seeds", ""]
    lines += harness.md_table(["task", *groups], [[task, *(mean(r["multitask"][task] for r in g["runs"])
                                                          for g in groups.values())] for task in mode.tasks])
    fewshot = combined_fewshot(groups)
    if fewshot:
        lines += ["", f"## {mode.shots}-shot success on held-out tasks (%, last checkpoint; mean ± std over every "
                  "few-shot seed of every pretraining seed)", ""]
        rows = [[task, *(shown([run["success"][task] for run in runs]) for runs in fewshot.values())]
                for task in mode.held_out]
        rows.append(["**overall**", *(shown(overall(runs)) for runs in fewshot.values())])
        rows.append(["runs", *(len(runs) for runs in fewshot.values())])
        lines += harness.md_table(["task", *fewshot], rows)
    lines += ["", "## Targets", ""]
    lines += harness.md_table(["target", "measured", "met"], combined_targets(mode, groups))
    return "\n".join(lines + [""])


def combined_targets(mode: Mode, groups: dict[str, dict]) -> list[list[object]]:
    """The issue's targets for every quest run (its variants included) of a combined table, each at its budget."""
    multitask = {label: multitask_per_seed(group) for label, group in groups.items()}
    lerobot = {label: mean(v) for label, v in multitask.items() if not groups[label]["peer"].startswith("quest")}
    goal = CAMERA_MULTITASK_TARGET if has_camera(mode.obs_type) else TARGETS["multitask"]
    rows = []
    for label, group in groups.items():
        if harness.base_peer(group["peer"]) != "quest":
            continue
        ours = mean(multitask[label])
        rows.append(target_row(f"{label} multitask >= {goal:.0f} %", ours, goal, shown(multitask[label])))
        for other, theirs in lerobot.items():
            rows.append(target_row(f"{label} multitask >= {other} + {TARGETS['margin']:.0f} points", ours,
                                   theirs + TARGETS["margin"], f"{ours:.1f} vs {theirs:.1f}"))
        runs = pooled_fewshot(group).get("")
        if runs:
            rows.append(target_row(f"{label} few-shot >= {TARGETS['fewshot']:.0f} %", mean(overall(runs)),
                                   TARGETS["fewshot"], shown(overall(runs))))
    return rows


def plot(mode: Mode, multitask: dict[str, list[dict]], fewshot: dict[str, list[dict]], path: Path) -> None:
    """Success per task and overall, each bar the mean over its runs (seeds) with their std: `multitask` and
    `fewshot` map a column to its runs' success per task (no few-shot panel where `fewshot` is empty)."""
    plt = pyplot("the benchmark's plots")

    panels = [("multitask", mode.tasks, multitask)] + ([("fewshot", mode.held_out, fewshot)] if fewshot else [])
    many = len(mode.tasks) > 12  # the 45 tasks: overall only, next to the held-out tasks
    fig, axes = plt.subplots(1, len(panels), figsize=(13 if fewshot else 7, 4.5), squeeze=False,
                             gridspec_kw={"width_ratios": [1 if many and setting == "multitask" else len(tasks) + 1
                                                           for setting, tasks, _ in panels]})
    for ax, (setting, tasks, runs) in zip(axes[0], panels):
        labels = ["overall"] if many and setting == "multitask" else [*tasks, "overall"]
        width = 0.8 / len(runs)
        for i, (peer, seeds) in enumerate(runs.items()):
            per_seed = [[s[t] for t in labels[:-1]] + [mean(s.values())] for s in seeds]
            values = [spread(list(column)) for column in zip(*per_seed)]
            ax.bar([x + (i - (len(runs) - 1) / 2) * width for x in range(len(labels))], [v for v, _ in values],
                   width, yerr=[s or 0 for _, s in values], capsize=2, label=peer)
        ax.set_xticks(range(len(labels)), [label.removesuffix("-v3") for label in labels], rotation=30, fontsize=8)
        ax.set_ylim(0, 100)
        ax.set_ylabel("success (%)")
        ax.set_title(setting if setting == "multitask" else f"{mode.shots}-shot, mean ± std over seeds")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_curve(results: dict, path: Path) -> None:
    """Multitask success against training epochs, and few-shot success against fine-tuning epochs (mean across
    seeds, with its std), every peer on the same axes."""
    plt = pyplot("the benchmark's plots")

    fewshot = fewshot_columns(results)
    curves = any(len(run.get("curve", {})) > 1 for runs in fewshot.values() for run in runs)
    fig, axes = plt.subplots(1, 2 if curves else 1, figsize=(13 if curves else 6.5, 4.5), squeeze=False)
    ax = axes[0][0]
    for peer, result in results.items():
        epochs = sorted(result["curve"], key=float)
        ax.plot([float(e) for e in epochs], [result["curve"][e] for e in epochs], marker="o", label=peer)
    ax.set_xlabel("training epochs (tokenizer stage included)")
    ax.set_ylabel("multitask success (%)")
    if curves:
        ax = axes[0][1]
        for label, runs in fewshot.items():
            epochs = sorted(runs[0].get("curve", {}), key=float)
            if len(epochs) > 1:
                values = [spread([run["curve"][e] for run in runs]) for e in epochs]
                ax.errorbar([float(e) for e in epochs], [v for v, _ in values], yerr=[s or 0 for _, s in values],
                            marker="o", capsize=3, label=label)
        ax.set_xlabel("few-shot fine-tuning epochs")
        ax.set_ylabel("held-out success (%)")
    for ax in axes[0]:
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# QueST checkpoints are evaluated replanning after a quarter of their chunk (the paper's 8 of 32, quest_cpu.yaml's
# 4 of 16), and as an ablation `replan_ablation` times a chunk (quick mode: after half of it, quest_cpu.yaml's 8 of
# 16 before the medium run measured both).
REPLAN = 4


def replan_key(mode: Mode) -> str:
    """The results key of the replanning ablation."""
    return f"replan_{mode.replan_ablation}"


def variant_label(key: str) -> str:
    """What a variant row changed, for the tables."""
    if key.startswith("replan_"):
        return f"replanning {key.removeprefix('replan_')} times a chunk (the rest: {REPLAN})"
    return FINETUNE_VARIANTS[key].label


def pretrain(peer: str, mode: Mode, data: Path, work: Path, spe: int) -> dict:
    """Multitask training, evaluated at every curve point; `spe`: steps per epoch of the dataset."""
    quest = harness.base_peer(peer) == "quest"
    two_stage = harness.base_peer(peer).startswith("quest")
    replan = REPLAN if quest else None
    total = (mode.tokenizer_epochs + mode.prior_epochs) * spe
    first_epoch = mode.tokenizer_epochs if two_stage else 0  # checkpoints before it hold an untrained prior
    print(f"... {peer}: multitask training, {total} steps", flush=True)
    policy_args = harness.peer_args(peer, mode.tokenizer_epochs * spe, mode.quest_preset, mode.diffusion_args)
    out = run_dir(work, f"{peer}_multitask", mode)
    trained = harness.train(policy_args, data, out, total, mode.batch_size, mode.pretrain_seed,
                            save_freq=harness.save_freq(mode.save_every, mode.curve_every, spe),
                            num_workers=mode.num_workers)
    curve, multitask = {}, {}
    for step, checkpoint in harness.curve_checkpoints(out, mode.curve_every * spe).items():
        epoch = round(step / spe, 2)
        if epoch > first_epoch or step == total:
            multitask = evaluate(checkpoint, mode.tasks, mode, mode.episodes, EVAL_SEED, replan)
            curve[epoch] = mean(multitask.values())
            print(f"    {peer} after {epoch} epochs: {multitask}", flush=True)
    variants = {}
    if quest and mode.replan_ablation:
        variants[replan_key(mode)] = evaluate(trained.checkpoint, mode.tasks, mode, mode.episodes, EVAL_SEED,
                                              mode.replan_ablation)
    return {"train": vars(trained), "multitask": multitask, "curve": curve, "variants": variants}


def finetune(peer: str, key: str, seed: int, pretrained: Path, mode: Mode, work: Path) -> dict:
    """One few-shot run (`key`: "fewshot", or one of the peer's FINETUNE_VARIANTS) of seed `seed`: its success per
    held-out task at the last checkpoint and overall success against fine-tuning epochs."""
    seeds = shot_seeds(seed)
    data = record(mode.held_out, mode.shots, work / f"mw_shots_seed{seed}", seeds["demos"], mode)
    spe = harness.steps_per_epoch(data, mode.batch_size)
    replan = REPLAN if harness.base_peer(peer) == "quest" else None
    print(f"... {peer}: {mode.shots}-shot fine-tuning ({key}, seed {seed})", flush=True)
    total = mode.finetune_epochs * spe
    out = run_dir(work, f"{peer}_{key}_seed{seed}", mode)
    tuned = harness.train(finetune_args(peer, pretrained, key), data, out, total, mode.batch_size, seeds["train"],
                          save_freq=mode.finetune_curve_every * spe or None, num_workers=mode.num_workers)
    episodes = shot_episodes(mode)
    evaluations = {round(step / spe, 2): evaluate(checkpoint, mode.held_out, mode, episodes, seeds["eval"], replan)
                   for step, checkpoint in harness.checkpoints(out).items()}  # the last step's included
    curve = {epoch: mean(per_task.values()) for epoch, per_task in evaluations.items()}
    success = evaluations[max(evaluations)]
    print(f"    {peer} {key} seed {seed}: {success}", flush=True)
    run = {"success": success, "curve": curve, "train": vars(tuned)}
    if key == "fewshot" and replan is not None and mode.replan_ablation:
        run[replan_key(mode)] = evaluate(tuned.checkpoint, mode.held_out, mode, episodes, seeds["eval"],
                                         mode.replan_ablation)
    return run


def finetune_keys(peer: str, mode: Mode) -> list[str]:
    """The few-shot runs of a peer: its own fine-tuning, then the mode's variants that name its base peer."""
    return ["fewshot", *(v for v in mode.finetune_variants if FINETUNE_VARIANTS[v].peer == harness.base_peer(peer))]


def run_peer(peer: str, mode: Mode, data: Path, work: Path, spe: int, jobs: int = 1) -> dict:
    """Multitask pretraining, then every few-shot run of every seed from its final checkpoint, `jobs` at once."""
    result = pretrain(peer, mode, data, work, spe)
    keys = finetune_keys(peer, mode)
    # Seed by seed, every run of a seed together: a call stopped early leaves its variants paired on its first seeds.
    pending = [(key, seed) for seed in range(mode.seeds) for key in keys] if mode.shots else []
    tune = functools.partial(finetune, peer, pretrained=Path(result["train"]["checkpoint"]), mode=mode, work=work)
    if jobs > 1 and pending:  # spawned: the parent holds torch's threads, which a forked child must not inherit
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=harness.die_with_parent) as pool:
            done = list(pool.map(tune, *zip(*pending)))
    else:
        done = [tune(key, seed) for key, seed in pending]
    runs = {key: [run for (k, _), run in zip(pending, done) if k == key] for key in keys} if pending else {}
    replanned = replan_key(mode)
    if runs and replanned in runs["fewshot"][0]:
        runs[replanned] = [{"success": run.pop(replanned)} for run in runs["fewshot"]]
    result["fewshot"] = runs
    return result


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--peers", nargs="+", choices=PEERS + ABLATIONS, default=list(PEERS))
    parser.add_argument("--tasks", nargs="+", help="training tasks (overrides the mode's)")
    parser.add_argument("--held-out", nargs="+", help="few-shot tasks (overrides the mode's)")
    parser.add_argument("--work-dir", type=Path, help="keep datasets, checkpoints and evaluations here, so that a "
                                                      "run continues where it stopped (default: a temp dir)")
    parser.add_argument("--obs-type", choices=METAWORLD_OBS_TYPES, default="state",
                        help="observation of the demonstrations and the evaluation env (pixels_robot_state: the "
                             "QueST authors', camera + hand/gripper of two frames)")
    parser.add_argument("--finetune-variants", nargs="*", choices=list(FINETUNE_VARIANTS),
                        help="few-shot ablations, each of the peer it names (default: the mode's)")
    parser.add_argument("--name", help="results file name (default: metaworld_ml45[_<mode>][_<obs type>])")
    parser.add_argument("--jobs", type=int, default=1, help="few-shot runs of a peer trained and evaluated at once, "
                                                            "each in its own process (one core each)")
    parser.add_argument("--combine", nargs="+", type=Path, metavar="RESULTS_JSON",
                        help="train nothing: write the tables of these calls' results files side by side, each peer's "
                             "runs at one budget as mean ± std over their pretraining seeds (the same demonstrations "
                             "and evaluation episodes)")
    args = parser.parse_args()
    if args.combine:
        if not args.name:
            parser.error("--combine needs --name (the files it reads keep theirs)")
        meta, groups = combine(args.combine)
        mode = harness.mode_from_meta(Mode, meta)
        harness.write_results(args.results_dir, args.name, meta, {"results": groups},
                              combined_markdown(meta, mode, groups))
        plot(mode, {label: [r["multitask"] for r in g["runs"]] for label, g in groups.items()},
             {label: [run["success"] for run in runs] for label, runs in combined_fewshot(groups).items()},
             args.results_dir / f"{args.name}.png")
        return
    mode = harness.resolve_mode(args, MODES, tasks=args.tasks and tuple(args.tasks),
                                held_out=args.held_out and tuple(args.held_out),
                                finetune_variants=None if args.finetune_variants is None
                                else tuple(args.finetune_variants))
    if has_camera(args.obs_type):
        mode = dataclasses.replace(mode, obs_type=args.obs_type,
                                   diffusion_args=(*mode.diffusion_args, *DIFFUSION_CAMERA_ARGS))
    name = args.name or "_".join(["metaworld_ml45", *([args.mode] if args.mode != "quick" else []),
                                  *([args.obs_type] if args.obs_type != "state" else [])])
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_metaworld_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        train_data = record(mode.tasks, mode.demos, work / "mw_train", SEED, mode)
        spe = harness.steps_per_epoch(train_data, mode.batch_size)
        shot_spe = harness.steps_per_epoch(record(mode.held_out, mode.shots, work / "mw_shots_seed0",
                                                  shot_seeds(0)["demos"], mode), mode.batch_size) if mode.shots else 0
        meta = harness.machine_info(mode=args.mode, seed=SEED, eval_seed=EVAL_SEED, peers=args.peers,
                                    train_frames=harness.dataset_frames(train_data),
                                    budget=budget(mode, spe, shot_spe), **vars(mode))
        results = {peer: run_peer(peer, mode, train_data, work, spe, args.jobs) for peer in args.peers}
        harness.write_results(args.results_dir, name, meta, {"results": results}, markdown(meta, mode, results))
        plot(mode, {p: [r["multitask"]] for p, r in results.items()},
             {p: [run["success"] for run in r["fewshot"]["fewshot"]] for p, r in results.items() if r["fewshot"]},
             args.results_dir / f"{name}.png")
        plot_curve(results, args.results_dir / f"{name}_curve.png")
    finally:
        if args.work_dir is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
