"""MetaWorld multitask and few-shot benchmark: quest and quest_vqbet against LeRobot's diffusion, same data and budget.

Protocol (QueST paper §5.2-5.3, scaled to the machine): scripted-expert demonstrations of ML45 training tasks
(state inputs: the 39-d MetaWorld state and the hand/gripper position), one task-conditioned multitask
policy per peer trained with `lerobot-train` for the same number of steps at the same batch size, evaluated on
every task with seeded episodes; then each pretrained checkpoint is fine-tuned (`--policy.path`) on 5
demonstrations of held-out ML45 test tasks and evaluated on those. LeRobot's `vqbet` needs exactly one camera,
so it cannot take these state inputs (see `benchmarks/vqbet_comparison.py` for it on pixels).

`--obs-type pixels_robot_state` runs the same protocol from the camera, as the QueST authors observe MetaWorld:
the corner2 camera (`--image-size`, default 128, theirs) and the hand position + gripper of this and the previous
frame, no object or goal state, in the demonstrations and in the evaluation env alike. `--shots 0` leaves out
the few-shot part (multitask only).

Budgets are in epochs of the dataset they train on (the authors count epochs): the two-stage peers spend
`tokenizer_epochs` on their tokenizer and `prior_epochs` on the prior, the others train for the sum. Every
`curve_every` epochs a checkpoint is saved, and each one past the tokenizer stage is evaluated: success
against epochs, one line per peer (is the peer still improving at the end of its budget?).

    .venv/bin/python benchmarks/metaworld_ml45.py             # quick mode (default; ~25-35 min on 2 idle cores)
    .venv/bin/python benchmarks/metaworld_ml45.py --medium    # 5 tasks x 50 demos, sized for 2 cores (see MODES)
    .venv/bin/python benchmarks/metaworld_ml45.py --full      # 10 tasks x 100 demos, paper-sized QueST, longer runs
    .venv/bin/python benchmarks/metaworld_ml45.py --medium --obs-type pixels_robot_state --shots 0   # from the camera

Writes benchmarks/results/<name>.{md,json,png} and <name>_curve.png; <name> is
metaworld_ml45[_<mode>][_<obs type>] unless `--name` says otherwise.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import harness

from lerobot_quest.envs.common import has_camera
from lerobot_quest.envs.metaworld import METAWORLD_OBS_TYPES, MetaWorldStateEnvConfig

SEED = 0
EVAL_SEED = 1000
PAPER = {"multitask": 91.7, "fewshot": 72.0}  # QueST on ML45 (paper Fig. 3), for reference
TARGETS = {"multitask": 90.0, "reach": 80.0, "fewshot": 70.0, "margin": 10.0}
# issue 19: quest multitask from the authors' camera observation (5 tasks, no object state).
CAMERA_MULTITASK_TARGET = 85.0


@dataclass(frozen=True)
class Mode:
    tasks: tuple[str, ...]
    held_out: tuple[str, ...]
    demos: int  # scripted demonstrations per training task
    tokenizer_epochs: int  # two-stage peers: epochs on the tokenizer, then prior_epochs on the prior
    prior_epochs: int
    batch_size: int
    episodes: int  # evaluation episodes per task
    shots: int
    finetune_epochs: int  # epochs of the few-shot data, from the multitask checkpoint
    quest_preset: str
    curve_every: int = 0  # evaluate a checkpoint every this many epochs past the tokenizer stage (0: the last)
    # Also fine-tune quest without the decoder L1 loss (paper Eq. 7), as an ablation row.
    ablate_decoder_finetune: bool = False
    episode_length: int = 200  # evaluation steps before an episode counts as failed
    diffusion_args: tuple[str, ...] = field(default_factory=tuple)
    obs_type: str = "state"  # what the demonstrations record and the evaluation env returns (--obs-type)
    image_size: int = 128  # camera size of the pixels_* obs types (the authors': 128)


QUICK_TASKS = ("button-press-v3", "reach-v3", "door-open-v3", "drawer-close-v3", "plate-slide-v3")
MODES = {
    # ~3 tokenizer + ~4.5 prior epochs of 100 demos (1500 steps at batch 32), 17 few-shot epochs (400 steps).
    "quick": Mode(tasks=QUICK_TASKS, held_out=("door-lock-v3", "door-unlock-v3"), demos=20, tokenizer_epochs=3,
                  prior_epochs=4, batch_size=32, episodes=10, shots=5, finetune_epochs=17,
                  quest_preset="quest_cpu.yaml", diffusion_args=harness.DIFFUSION_CPU_ARGS),
    # Sized for the 2-core machine (about 90 min with the peers split over two processes, see BENCHMARKS.md):
    # 250 demos (~16k frames, ~500 steps per epoch at batch 32), 3 + 9 epochs, 60 few-shot epochs.
    "medium": Mode(tasks=QUICK_TASKS, held_out=("door-lock-v3", "door-unlock-v3"), demos=50, tokenizer_epochs=3,
                   prior_epochs=9, batch_size=32, episodes=10, shots=5, finetune_epochs=60,
                   quest_preset="quest_cpu.yaml", curve_every=3, ablate_decoder_finetune=True,
                   diffusion_args=harness.DIFFUSION_TINY_ARGS),
    # The authors train MetaWorld for 100 epochs per stage and fine-tune for 200 (their train_*.yaml).
    "full": Mode(tasks=QUICK_TASKS + ("window-open-v3", "drawer-open-v3", "push-v3", "faucet-open-v3",
                                      "coffee-button-v3"),
                 held_out=("bin-picking-v3", "box-close-v3", "hand-insert-v3", "door-lock-v3", "door-unlock-v3"),
                 demos=100, tokenizer_epochs=100, prior_epochs=100, batch_size=64, episodes=50, shots=5,
                 finetune_epochs=200, quest_preset="quest_metaworld.yaml", curve_every=25, ablate_decoder_finetune=True),
}


def finetune_args(name: str, checkpoint: Path, decoder_finetune: bool = True) -> list[str]:
    # QueST fine-tunes its decoder with the L1 loss on decoded predicted codes (paper Eq. 7); the others as LeRobot does.
    quest = harness.base_peer(name) == "quest"
    return [f"--policy.path={checkpoint}", *(["--policy.decoder_l1_weight=10"] if quest and decoder_finetune else [])]


PEERS = ("quest", "quest_vqbet", "diffusion")
ABLATIONS = tuple(harness.VARIANTS)  # run only when asked for with --peers


# LeRobot's diffusion from a camera: no ImageNet weights offline, so a ResNet-18 from scratch with GroupNorm.
DIFFUSION_CAMERA_ARGS = ("--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true")


def record(tasks: tuple[str, ...], episodes: int, root: Path, seed: int, mode: Mode) -> Path:
    """Scripted demonstrations with the mode's observation; the same recording in a kept `--work-dir` is reused."""
    settings = {"tasks": list(tasks), "episodes_per_task": episodes, "seed": seed}
    if mode.obs_type != "state":
        settings.update(obs_type=mode.obs_type, image_size=mode.image_size)
    return harness.record(settings, root)[0]


def evaluate(checkpoint: Path, tasks: tuple[str, ...], mode: Mode, replan: int | None = None) -> dict[str, float]:
    """Success per task; `replan`: a QueST checkpoint replans after chunk_size / replan actions."""
    env = MetaWorldStateEnvConfig(task=",".join(tasks), episode_length=mode.episode_length, obs_type=mode.obs_type,
                                  image_size=mode.image_size)
    overrides = None
    if replan is not None:
        chunk = json.loads((checkpoint / "config.json").read_text())["tokenizer"]["chunk_size"]
        overrides = {"n_action_steps": max(1, chunk // replan)}
    info = harness.evaluate(checkpoint, env, mode.episodes, batch_size=min(mode.episodes, 5), seed=EVAL_SEED,
                            policy_overrides=overrides)
    return harness.success_per_task(info, list(tasks))


def mean(values) -> float:
    values = list(values)
    return sum(values) / len(values)


def budget(mode: Mode, spe: int, shot_spe: int) -> str:
    text = (f"two-stage peers {mode.tokenizer_epochs} tokenizer + {mode.prior_epochs} prior epochs "
            f"({mode.tokenizer_epochs * spe} + {mode.prior_epochs * spe} lerobot-train steps at batch "
            f"{mode.batch_size}), the others {mode.tokenizer_epochs + mode.prior_epochs} epochs")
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


def markdown(meta: dict, mode: Mode, results: dict) -> str:
    lines = [f"# MetaWorld multitask{' and few-shot' if mode.shots else ''} ({inputs(mode)})", "",
             harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: {len(mode.tasks)} ML45 training tasks x {mode.demos} scripted demonstrations "
             f"({meta['train_frames']} frames), {meta['budget']}; {mode.episodes} seeded episodes per task"
             + (f"; few-shot: {mode.shots} demonstrations of each held-out task, fine-tuned from the multitask "
                f"checkpoint" if mode.shots else "") + "."
             + ("" if has_camera(mode.obs_type) else " LeRobot vqbet: not run (needs exactly one camera)."), "",
             "## Multitask success (%)", ""]
    peers = list(results)
    multitask = columns(results, "multitask")
    rows = [[task, *(c[task] for c in multitask.values())] for task in mode.tasks]
    rows.append(["**overall**", *(mean(c.values()) for c in multitask.values())])
    runs = {label: results[label.split(",")[0]]["train"] for label in multitask}
    rows.append(["final training loss", *(r["final_loss"] for r in runs.values())])
    rows.append(["train wall time (min)", *(r["wall_s"] / 60 for r in runs.values())])
    lines += harness.md_table(["task", *multitask], rows)
    epochs = sorted({e for p in peers for e in results[p]["curve"]})
    if len(epochs) > 1:
        lines += ["", "## Multitask success (%) against training epochs", ""]
        rows = [[e, *(results[p]["curve"].get(e) for p in peers)] for e in epochs]
        lines += harness.md_table(["epochs", *peers], rows)
    if mode.shots:
        lines += ["", f"## {mode.shots}-shot success on held-out tasks (%)", ""]
        fewshot = columns(results, "fewshot")
        rows = [[task, *(c[task] for c in fewshot.values())] for task in mode.held_out]
        rows.append(["**overall**", *(mean(c.values()) for c in fewshot.values())])
        lines += harness.md_table(["task", *fewshot], rows)
    lines += ["", "## Targets", ""]
    lines += harness.md_table(["target", "measured", "met"], targets(results, mode))
    lines += ["", f"Paper (QueST, ML45, 45 tasks x 100 demos, GPU): multitask {PAPER['multitask']} %, "
              f"5-shot {PAPER['fewshot']} %.", ""]
    return "\n".join(lines)


def columns(results: dict, setting: str) -> dict[str, dict[str, float]]:
    """Success per task of every peer, each peer followed by its variants ("peer, what changed")."""
    out = {}
    for peer, result in results.items():
        out[peer] = result[setting]
        for key, success in result["variants"][setting].items():
            out[f"{peer}, {VARIANT_LABELS[key]}"] = success
    return out


def targets(results: dict, mode: Mode) -> list[list[object]]:
    def row(name: str, value: float, goal: float, shown: str | None = None) -> list[object]:
        return [name, shown or f"{value:.1f}", "yes" if value >= goal else "**no**"]

    rows = []
    lerobot_peers = [p for p in results if not p.startswith("quest")]
    for setting in ("multitask", "fewshot")[:2 if any(r["fewshot"] for r in results.values()) else 1]:
        best_peer = max((mean(results[p][setting].values()) for p in lerobot_peers), default=None)
        for ours in ("quest", "quest_vqbet"):
            if ours not in results:
                continue
            value = mean(results[ours][setting].values())
            if best_peer is not None:
                rows.append(row(f"{ours} {setting} >= best LeRobot peer + {TARGETS['margin']:.0f} points", value,
                                best_peer + TARGETS["margin"], f"{value:.1f} vs {best_peer:.1f}"))
    if "quest" in results:
        quest = results["quest"]
        goal = CAMERA_MULTITASK_TARGET if has_camera(mode.obs_type) else TARGETS["multitask"]
        rows.append(row(f"quest multitask >= {goal:.0f} %", mean(quest["multitask"].values()), goal))
        if "reach-v3" in quest["multitask"]:
            rows.append(row(f"quest reach-v3 >= {TARGETS['reach']:.0f} %", quest["multitask"]["reach-v3"],
                            TARGETS["reach"]))
        if not quest["fewshot"]:
            return rows
        fewshot = mean(quest["fewshot"].values())
        rows.append(row(f"quest few-shot >= {TARGETS['fewshot']:.0f} %", fewshot, TARGETS["fewshot"]))
        if "quest_vqbet" in results:
            other = mean(results["quest_vqbet"]["fewshot"].values())
            rows.append(row("quest few-shot >= quest_vqbet few-shot", fewshot, other, f"{fewshot:.1f} vs {other:.1f}"))
    return rows


def plot(mode: Mode, results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = (("multitask", mode.tasks), ("fewshot", mode.held_out))[:2 if mode.shots else 1]
    fig, axes = plt.subplots(1, len(settings), figsize=(13 if mode.shots else 7, 4.5), squeeze=False,
                             gridspec_kw={"width_ratios": [len(tasks) + 1 for _, tasks in settings]})
    for ax, (setting, tasks) in zip(axes[0], settings):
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


def plot_curve(results: dict, path: Path) -> None:
    """Multitask success against training epochs, every peer on the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for peer, result in results.items():
        epochs = sorted(result["curve"])
        ax.plot(epochs, [result["curve"][e] for e in epochs], marker="o", label=peer)
    ax.set_xlabel("training epochs (tokenizer stage included)")
    ax.set_ylabel("multitask success (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# QueST checkpoints are evaluated replanning after a quarter of their chunk (the paper's 8 of 32, quest_cpu.yaml's
# 4 of 16), and as an ablation after half of it (quest_cpu.yaml's 8 of 16 before the medium run measured both).
REPLAN = 4
REPLAN_ABLATION = 2
VARIANT_LABELS = {"replan_half": "replanning after half the chunk", "no_decoder_l1": "no decoder fine-tuning"}


def run_peer(peer: str, mode: Mode, train_data: Path, shot_data: Path, work: Path, spe: int, shot_spe: int) -> dict:
    """Multitask training (evaluated at every curve point), then few-shot fine-tuning of the final checkpoint;
    `spe` / `shot_spe`: steps per epoch of the two datasets."""
    quest = harness.base_peer(peer) == "quest"
    two_stage = harness.base_peer(peer).startswith("quest")
    replan = REPLAN if quest else None
    total = (mode.tokenizer_epochs + mode.prior_epochs) * spe
    first_epoch = mode.tokenizer_epochs if two_stage else 0  # checkpoints before it hold an untrained prior
    print(f"... {peer}: multitask training, {total} steps", flush=True)
    policy_args = harness.peer_args(peer, mode.tokenizer_epochs * spe, mode.quest_preset, mode.diffusion_args)
    out = work / f"{peer}_multitask"
    trained = harness.train(policy_args, train_data, out, total, mode.batch_size, SEED,
                            save_freq=mode.curve_every * spe or None)
    curve, multitask = {}, {}
    for step, checkpoint in harness.checkpoints(out).items():
        epoch = round(step / spe, 2)
        if epoch > first_epoch or step == total:
            multitask = evaluate(checkpoint, mode.tasks, mode, replan)
            curve[epoch] = mean(multitask.values())
            print(f"    {peer} after {epoch} epochs: {multitask}", flush=True)
    result = {"train": vars(trained), "multitask": multitask, "curve": curve,
              "variants": {"multitask": {}, "fewshot": {}}}
    if quest:
        result["variants"]["multitask"]["replan_half"] = evaluate(trained.checkpoint, mode.tasks, mode,
                                                                  REPLAN_ABLATION)
    runs = {"fewshot": True, **({"no_decoder_l1": False} if mode.ablate_decoder_finetune and quest else {})}
    if not mode.shots:
        result["fewshot"], runs = {}, {}
    for key, decoder_finetune in runs.items():
        print(f"... {peer}: {mode.shots}-shot fine-tuning ({key})", flush=True)
        tuned = harness.train(finetune_args(peer, trained.checkpoint, decoder_finetune), shot_data,
                              work / f"{peer}_{'fewshot' if key == 'fewshot' else 'fewshot_' + key}",
                              mode.finetune_epochs * shot_spe, mode.batch_size, SEED)
        success = evaluate(tuned.checkpoint, mode.held_out, mode, replan)
        if key == "fewshot":
            result["fewshot"], result["finetune"] = success, vars(tuned)
            if quest:
                result["variants"]["fewshot"]["replan_half"] = evaluate(tuned.checkpoint, mode.held_out, mode,
                                                                        REPLAN_ABLATION)
        else:
            result["variants"]["fewshot"][key] = success
        print(f"    {peer} {key}: {success} {result['variants']['fewshot']}", flush=True)
    return result


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--peers", nargs="+", choices=PEERS + ABLATIONS, default=list(PEERS))
    parser.add_argument("--tasks", nargs="+", help="training tasks (overrides the mode's)")
    parser.add_argument("--held-out", nargs="+", help="few-shot tasks (overrides the mode's)")
    parser.add_argument("--work-dir", type=Path, help="keep datasets and checkpoints here (default: a temp dir)")
    parser.add_argument("--obs-type", choices=METAWORLD_OBS_TYPES, default="state",
                        help="observation of the demonstrations and the evaluation env (pixels_robot_state: the "
                             "QueST authors', camera + hand/gripper of two frames)")
    parser.add_argument("--name", help="results file name (default: metaworld_ml45[_<mode>][_<obs type>])")
    args = parser.parse_args()
    mode = harness.resolve_mode(args, MODES, tasks=args.tasks and tuple(args.tasks),
                                held_out=args.held_out and tuple(args.held_out))
    if has_camera(args.obs_type):
        mode = dataclasses.replace(mode, obs_type=args.obs_type,
                                   diffusion_args=(*mode.diffusion_args, *DIFFUSION_CAMERA_ARGS))
    name = args.name or "_".join(["metaworld_ml45", *([args.mode] if args.mode != "quick" else []),
                                  *([args.obs_type] if args.obs_type != "state" else [])])
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_metaworld_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        train_data = record(mode.tasks, mode.demos, work / "mw_train", SEED, mode)
        shot_data = record(mode.held_out, mode.shots, work / "mw_shots", SEED + 1, mode) if mode.shots else None
        spe = harness.steps_per_epoch(train_data, mode.batch_size)
        shot_spe = harness.steps_per_epoch(shot_data, mode.batch_size) if shot_data else 0
        meta = harness.machine_info(mode=args.mode, seed=SEED, eval_seed=EVAL_SEED, peers=args.peers,
                                    train_frames=harness.dataset_frames(train_data),
                                    budget=budget(mode, spe, shot_spe), **vars(mode))
        results = {peer: run_peer(peer, mode, train_data, shot_data, work, spe, shot_spe) for peer in args.peers}
        harness.write_results(args.results_dir, name, meta, {"results": results}, markdown(meta, mode, results))
        plot(mode, results, args.results_dir / f"{name}.png")
        plot_curve(results, args.results_dir / f"{name}_curve.png")
    finally:
        if args.work_dir is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
