"""MetaWorld multitask and few-shot benchmark: quest and quest_vqbet against LeRobot's diffusion, same data and budget.

Protocol (QueST paper §5.2-5.3, scaled to the machine): scripted-expert demonstrations of ML45 training tasks
(state inputs: the 39-d MetaWorld state and the hand/gripper position), one task-conditioned multitask
policy per peer trained with `lerobot-train` for the same number of steps at the same batch size, evaluated on
every task with seeded episodes; then each pretrained checkpoint is fine-tuned (`--policy.path`) on 5
demonstrations of held-out ML45 test tasks and evaluated on those. LeRobot's `vqbet` needs exactly one camera,
so it cannot take these state inputs (see `benchmarks/vqbet_comparison.py` for it on pixels).

    .venv/bin/python benchmarks/metaworld_ml45.py             # quick mode (default; ~25-35 min on 2 idle cores)
    .venv/bin/python benchmarks/metaworld_ml45.py --full      # 10 tasks x 100 demos, paper-sized QueST, longer runs

Writes benchmarks/results/metaworld_ml45.{md,json,png}.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import harness

from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.envs.metaworld import MetaWorldStateEnvConfig

SEED = 0
EVAL_SEED = 1000
PAPER = {"multitask": 91.7, "fewshot": 72.0}  # QueST on ML45 (paper Fig. 3), for reference
TARGETS = {"multitask": 92.0, "fewshot": 75.0, "margin": 10.0}


@dataclass(frozen=True)
class Mode:
    tasks: tuple[str, ...]
    held_out: tuple[str, ...]
    demos: int  # scripted demonstrations per training task
    steps: int  # lerobot-train steps per peer, tokenizer stage included
    tokenizer_steps: int
    batch_size: int
    episodes: int  # evaluation episodes per task
    shots: int
    finetune_steps: int
    quest_preset: str
    episode_length: int = 200  # evaluation steps before an episode counts as failed
    diffusion_args: tuple[str, ...] = field(default_factory=tuple)


MODES = {
    "quick": Mode(tasks=("button-press-v3", "reach-v3", "door-open-v3", "drawer-close-v3", "plate-slide-v3"),
                  held_out=("door-lock-v3", "door-unlock-v3"), demos=20, steps=1500, tokenizer_steps=600,
                  batch_size=32, episodes=10, shots=5, finetune_steps=400, quest_preset="quest_cpu.yaml",
                  diffusion_args=harness.DIFFUSION_CPU_ARGS),
    "full": Mode(tasks=("button-press-v3", "reach-v3", "door-open-v3", "drawer-close-v3", "plate-slide-v3",
                        "window-open-v3", "drawer-open-v3", "push-v3", "faucet-open-v3", "coffee-button-v3"),
                 held_out=("bin-picking-v3", "box-close-v3", "hand-insert-v3", "door-lock-v3", "door-unlock-v3"),
                 demos=100, steps=30000, tokenizer_steps=10000, batch_size=64, episodes=50, shots=5,
                 finetune_steps=3000, quest_preset="quest_metaworld.yaml"),
}


def finetune_args(name: str, checkpoint: Path) -> list[str]:
    # QueST fine-tunes its decoder with the L1 loss on decoded predicted codes (paper Eq. 7); the others as LeRobot does.
    quest = harness.base_peer(name) == "quest"
    return [f"--policy.path={checkpoint}", *(["--policy.decoder_l1_weight=10"] if quest else [])]


PEERS = ("quest", "quest_vqbet", "diffusion")
ABLATIONS = tuple(harness.VARIANTS)  # run only when asked for with --peers


def record(tasks: tuple[str, ...], episodes: int, root: Path, seed: int) -> Path:
    generate(GenerateConfig(tasks=list(tasks), episodes_per_task=episodes, root=root, repo_id=f"local/{root.name}",
                            seed=seed))
    return root


def evaluate(checkpoint: Path, tasks: tuple[str, ...], mode: Mode) -> dict[str, float]:
    env = MetaWorldStateEnvConfig(task=",".join(tasks), episode_length=mode.episode_length)
    info = harness.evaluate(checkpoint, env, mode.episodes,
                            batch_size=min(mode.episodes, 5), seed=EVAL_SEED)
    return harness.success_per_task(info, list(tasks))


def mean(values) -> float:
    values = list(values)
    return sum(values) / len(values)


def markdown(meta: dict, mode: Mode, results: dict) -> str:
    lines = ["# MetaWorld multitask and few-shot (state inputs)", "", harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: {len(mode.tasks)} ML45 training tasks x {mode.demos} scripted demonstrations, "
             f"{mode.steps} lerobot-train steps at batch {mode.batch_size} per peer (quest/quest_vqbet: "
             f"{mode.tokenizer_steps} of them train the tokenizer), {mode.episodes} seeded episodes per task; "
             f"few-shot: {mode.shots} demonstrations of each held-out task, {mode.finetune_steps} fine-tuning "
             f"steps from the multitask checkpoint. LeRobot vqbet: not run (needs exactly one camera).", "",
             "## Multitask success (%)", ""]
    peers = list(results)
    rows = [[task, *(results[p]["multitask"][task] for p in peers)] for task in mode.tasks]
    rows.append(["**overall**", *(mean(results[p]["multitask"].values()) for p in peers)])
    rows.append(["final training loss", *(results[p]["train"]["final_loss"] for p in peers)])
    rows.append(["train wall time (min)", *(results[p]["train"]["wall_s"] / 60 for p in peers)])
    lines += harness.md_table(["task", *peers], rows)
    lines += ["", f"## {mode.shots}-shot success on held-out tasks (%)", ""]
    rows = [[task, *(results[p]["fewshot"][task] for p in peers)] for task in mode.held_out]
    rows.append(["**overall**", *(mean(results[p]["fewshot"].values()) for p in peers)])
    lines += harness.md_table(["task", *peers], rows)
    lines += ["", "## Targets", ""]
    lines += harness.md_table(["target", "measured", "met"], targets(results))
    lines += ["", f"Paper (QueST, ML45, 45 tasks x 100 demos, GPU): multitask {PAPER['multitask']} %, "
              f"5-shot {PAPER['fewshot']} %.", ""]
    return "\n".join(lines)


def targets(results: dict) -> list[list[object]]:
    rows = []
    peers = [p for p in results if not p.startswith("quest")]
    for setting in ("multitask", "fewshot"):
        best_peer = max((mean(results[p][setting].values()) for p in peers), default=None)
        for ours in ("quest", "quest_vqbet"):
            if ours not in results:
                continue
            value = mean(results[ours][setting].values())
            if best_peer is not None:
                rows.append([f"{ours} {setting} >= best LeRobot peer + {TARGETS['margin']:.0f} points",
                             f"{value:.1f} vs {best_peer:.1f}", "yes" if value >= best_peer + TARGETS["margin"] else "**no**"])
            rows.append([f"{ours} {setting} >= {TARGETS[setting]:.0f} %", f"{value:.1f}",
                         "yes" if value >= TARGETS[setting] else "**no**"])
    return rows


def plot(mode: Mode, results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [len(mode.tasks) + 1,
                                                                                     len(mode.held_out) + 1]})
    for ax, setting, tasks in ((axes[0], "multitask", mode.tasks), (axes[1], "fewshot", mode.held_out)):
        labels = [*tasks, "overall"]
        width = 0.8 / len(results)
        for i, (peer, result) in enumerate(results.items()):
            values = [result[setting][t] for t in tasks] + [mean(result[setting].values())]
            ax.bar([x + (i - (len(results) - 1) / 2) * width for x in range(len(labels))], values, width, label=peer)
        ax.set_xticks(range(len(labels)), [label.removesuffix("-v3") for label in labels], rotation=30, fontsize=8)
        ax.set_ylim(0, 100)
        ax.set_ylabel("success (%)")
        ax.set_title(setting)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--peers", nargs="+", choices=PEERS + ABLATIONS, default=list(PEERS))
    parser.add_argument("--tasks", nargs="+", help="training tasks (overrides the mode's)")
    parser.add_argument("--held-out", nargs="+", help="few-shot tasks (overrides the mode's)")
    parser.add_argument("--work-dir", type=Path, help="keep datasets and checkpoints here (default: a temp dir)")
    args = parser.parse_args()
    mode = harness.resolve_mode(args, MODES, tasks=args.tasks and tuple(args.tasks),
                                held_out=args.held_out and tuple(args.held_out))
    meta = harness.machine_info(mode=args.mode, seed=SEED, eval_seed=EVAL_SEED, **{k: v for k, v in vars(mode).items()})
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_metaworld_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        train_data = record(mode.tasks, mode.demos, work / "mw_train", SEED)
        shot_data = record(mode.held_out, mode.shots, work / "mw_shots", SEED + 1)
        results = {}
        for peer in args.peers:
            print(f"... {peer}: multitask training", flush=True)
            policy_args = harness.peer_args(peer, mode.tokenizer_steps, mode.quest_preset, mode.diffusion_args)
            trained = harness.train(policy_args, train_data, work / f"{peer}_multitask", mode.steps,
                                    mode.batch_size, SEED)
            multitask = evaluate(trained.checkpoint, mode.tasks, mode)
            print(f"... {peer}: {mode.shots}-shot fine-tuning", flush=True)
            tuned = harness.train(finetune_args(peer, trained.checkpoint), shot_data, work / f"{peer}_fewshot",
                                  mode.finetune_steps, mode.batch_size, SEED)
            fewshot = evaluate(tuned.checkpoint, mode.held_out, mode)
            results[peer] = {"train": vars(trained), "finetune": vars(tuned), "multitask": multitask,
                             "fewshot": fewshot}
            print(f"    multitask {multitask} / few-shot {fewshot}", flush=True)
        harness.write_results(args.results_dir, "metaworld_ml45", meta, {"results": results},
                              markdown(meta, mode, results))
        plot(mode, results, args.results_dir / "metaworld_ml45.png")
    finally:
        if args.work_dir is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
