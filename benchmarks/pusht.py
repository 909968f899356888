"""PushT benchmark, state and image: quest and quest_vqbet against LeRobot's vqbet, diffusion and act.

Every peer trains with `lerobot-train` on the same scripted-expert demonstrations (`lerobot-quest-generate
--env=pusht`: the same episodes recorded once with the T's keypoints and once with the 96x96 camera), for the same
number of epochs at the same batch size, and is evaluated with LeRobot's evaluator on LeRobot's pusht env on the
same seeded episodes (seeds 1000+; the demonstrations' reset seeds start at 10^6). Reported per peer: the VQ-BeT
paper's final and max coverage (gym-pusht's reward, clip(coverage / 0.95, 0, 1), at the last step and the best
step of each episode: the reward VQ-BeT's and Diffusion Policy's PushT envs return) and LeRobot's `pc_success` /
`avg_max_reward`, with success against epochs (a checkpoint every `curve_every` epochs).

Settings: "state" (`environment_state_agent_pos`: 16 keypoints + agent position; LeRobot's vqbet needs a camera
and sits it out), "image" (`pixels_agent_pos`: 96x96 camera + agent position, the camera stored as video as in the
Hub's lerobot/pusht) and "image_png" (the same episodes and camera stored losslessly as PNG in the rows: what the
video codec costs a policy that is evaluated on the env's raw renders). The two-stage peers spend
`tokenizer_epochs` on their tokenizer and the rest on the prior; the others train for all of them. A peer too slow
for the budget on 2 cores gets `max_epochs[peer]` (its epochs are printed beside its numbers).

    .venv/bin/python benchmarks/pusht.py                     # quick: 100 demos, 2 + 8 epochs, both settings
    .venv/bin/python benchmarks/pusht.py --medium --work-dir=/tmp/bench_pusht   # state, ~4 h in the background
    .venv/bin/python benchmarks/pusht.py --settings state --peers quest quest_vqbet   # a part of a run
    .venv/bin/python benchmarks/pusht.py --medium --peers quest quest_history2 --name pusht_history   # an ablation

A kept `--work-dir` reuses finished recordings, runs and evaluations and resumes an interrupted training run from
its last checkpoint (one every `curve_every` epochs, or `--save-every`), so a run can be split over processes or
sessions and finished by a last call with every peer; `--evaluate-saved` evaluates, beside a training under way in
another process, the curve checkpoints it has saved so far (the training call then reuses them). Where the runs are
no longer in one work dir, `--combine A.json B.json ...` writes the tables from the results files of separate calls,
refusing files that did not measure on the same demonstrations, budget and evaluation episodes; a peer's shorter
run of its own (quest given a capped peer's epochs) sits beside its longest and is what the targets compare at that
budget. `--train-seed` trains every named peer again from another lerobot-train seed (its runs kept beside the
first seed's). Writes benchmarks/results/pusht[_<mode>][_<settings>][_seed<N>].{md,json,png} and <name>_curve.png.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_quest.data.pusht import PERTURBATION_LABELS, TRAIN_SEED_OFFSET
from lerobot_quest.envs.common import has_camera
from lerobot_quest.extras import pyplot

import harness

SEED = 0
EVAL_SEED = 1000


@dataclass(frozen=True)
class Setting:
    """One way the same demonstrations are recorded and observed."""
    obs_type: str  # gym-pusht's / `--env.obs_type`
    title: str
    peers: tuple[str, ...]
    paper: float  # VQ-BeT's final coverage on it (paper Table 2, human demonstrations)
    video: bool = True  # a camera stored as video, as in the Hub's lerobot/pusht (False: lossless PNG rows)

    @property
    def camera(self) -> bool:
        return has_camera(self.obs_type)


IMAGE_PEERS = ("quest", "quest_vqbet", "vqbet", "diffusion", "act")
SETTINGS = {
    "state": Setting("environment_state_agent_pos", "State PushT", ("quest", "quest_vqbet", "diffusion", "act"),
                     0.78),
    "image": Setting("pixels_agent_pos", "Image PushT", IMAGE_PEERS, 0.68),
    "image_png": Setting("pixels_agent_pos", "Image PushT, frames stored as PNG", IMAGE_PEERS, 0.68, video=False),
}
CAMERA_SETTINGS = tuple(name for name, setting in SETTINGS.items() if setting.camera)
# LeRobot's peers as they are configured for PushT (the Hub's diffusion_pusht: 2 observations, horizon 16, 8
# actions per plan, 84x84 random crops) with nothing downloaded (no ImageNet weights, GroupNorm) and, for a CPU,
# diffusion's smaller U-Net with 10 DDIM steps. ACT has no PushT preset: chunks of 16 as diffusion's horizon, and
# half its default width and depth (at its defaults one update took 12-15 s at batch 64 on the 2 cores).
LEROBOT_PEER_ARGS = {
    "diffusion": ("--policy.type=diffusion", "--policy.n_obs_steps=2", "--policy.horizon=16",
                  "--policy.n_action_steps=8", "--policy.drop_n_last_frames=7",
                  "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true",
                  *harness.DIFFUSION_TINY_ARGS),
    "act": ("--policy.type=act", "--policy.chunk_size=16", "--policy.n_action_steps=8",
            "--policy.pretrained_backbone_weights=null", "--policy.dim_model=256", "--policy.dim_feedforward=1600",
            "--policy.n_encoder_layers=2", "--policy.n_vae_encoder_layers=2"),
}
LEROBOT_IMAGE_PEERS = ("vqbet", "diffusion", "act")
IMAGE_ARGS = {"diffusion": ("--policy.crop_shape=[84,84]",)}
ABLATIONS = sorted(harness.VARIANTS)  # variants of quest, run only when named with --peers
# Inference-time changes (`--inference-variants`): a peer's last checkpoint evaluated again on the same episodes
# with config fields set as `lerobot-eval --policy.<field>=...` would; the peer named first is the one it applies
# to (its variants included).
# quest_pusht.yaml plans 16 actions and executes 4 (replan_every_4), sampling each code among its 5 likeliest (top_5).
INFERENCE_VARIANTS = {
    **{f"replan_every_{n}": ("quest", {"n_action_steps": n}) for n in (1, 2, 8, 16)},
    **{f"top_{k}": ("quest", {"top_k": k}) for k in (1, 2, 10, 50)},
}


@dataclass(frozen=True)
class Mode:
    demos: int
    noise: float  # fraction of perturbation steps in the demonstrations
    tokenizer_epochs: int
    prior_epochs: int
    batch_size: int
    episodes: int  # evaluation episodes (one batch of `eval_batch` envs at a time)
    curve_every: int = 0  # evaluate a checkpoint every this many epochs past the tokenizer stage (0: the last)
    # Save a checkpoint every this many epochs (0: curve_every's), evaluated only where the curve has a point: for a
    # peer whose curve_every epochs take longer than what is left of a session, so that the next one resumes it.
    save_every: int = 0
    episode_length: int = 300  # LeRobot's pusht default
    eval_batch: int = 10
    # Epochs a slow peer gets instead of the full budget, per camera setting: {"image": {"vqbet": 6}}.
    max_epochs: dict[str, dict[str, int]] = field(default_factory=dict)
    settings: tuple[str, ...] = ("state", "image")  # what runs unless --settings says otherwise
    # lerobot-train's data loader workers: LeRobot's per-sample queries of the action window cost more than a
    # CPU-sized update, and one worker overlaps them with it.
    num_workers: int = 0
    # What a perturbation step records as its action (lerobot-quest-generate --perturbation_labels): the push it
    # executed, or the expert's action in that state (DART-style recovery without random labels).
    perturbation_labels: str = "executed"


MODES = {
    "quick": Mode(demos=100, noise=0.05, tokenizer_epochs=2, prior_epochs=8, batch_size=64, episodes=50,
                  curve_every=5),
    # The largest budget the 2 cores fit in a long background run (~4 h): the four state peers at 5 + 30 epochs
    # (quick's 10 epochs leave every peer far from solving PushT). Image PushT costs more per epoch on a CPU (one
    # update at batch 64 on one core beside two other processes, 2026-12-20: quest 0.9 s, act 3.0, diffusion 4.4,
    # quest_vqbet 5.0, vqbet 12.9 — the last two see a window of 5 frames): `--settings image` runs it at the same
    # epochs (quest ~2 h), `--max-image-epochs` caps the slower peers.
    "medium": Mode(demos=100, noise=0.05, tokenizer_epochs=5, prior_epochs=30, batch_size=64, episodes=50,
                   curve_every=5, settings=("state",), num_workers=1),
}


def peer_args(peer: str, setting: str, tokenizer_steps: int) -> list[str]:
    """lerobot-train policy flags of a peer, or of a variant of one (harness.VARIANTS, e.g. quest_history2)."""
    if peer in harness.VARIANTS:
        base, flags = harness.VARIANTS[peer]
        return [*peer_args(base, setting, tokenizer_steps), *flags]
    if peer == "quest":
        return [f"--policy=include {harness.CONFIGS / 'policy' / 'quest_pusht.yaml'}",
                f"--policy.tokenizer_steps={tokenizer_steps}"]
    if peer == "quest_vqbet":
        return [f"--policy=include {harness.CONFIGS / 'policy' / 'quest_vqbet_pusht.yaml'}",
                f"--policy.tokenizer_steps={tokenizer_steps}"]
    if peer == "vqbet":
        return harness.peer_args("vqbet", tokenizer_steps)
    return [*LEROBOT_PEER_ARGS[peer], *(IMAGE_ARGS.get(peer, ()) if SETTINGS[setting].camera else ())]


def evaluate(checkpoint: Path, setting: str, mode: Mode, overrides: dict | None = None,
             seed: int = EVAL_SEED) -> dict[str, float]:
    """LeRobot's evaluation on `--env.type=pusht` from reset seeds `seed`, `seed` + 1, ..., cached beside the
    checkpoint (a kept work dir reuses it); `overrides`: policy config fields set for the evaluation."""
    from lerobot.envs.configs import PushtEnv

    # The env renders 96x96 frames whatever its config says; declare that size (LeRobot's default claims 384).
    env = PushtEnv(obs_type=SETTINGS[setting].obs_type, episode_length=mode.episode_length, observation_height=96,
                   observation_width=96)

    def run() -> dict[str, float]:
        info = harness.evaluate(checkpoint, env, mode.episodes, batch_size=mode.eval_batch, seed=seed,
                                episode_data=True, policy_overrides=overrides)
        episodes = info["episodes"]
        index, rewards = episodes["episode_index"].numpy(), episodes["next.reward"].numpy()
        final = [float(rewards[index == e][-1]) for e in range(mode.episodes)]
        aggregated = info["aggregated"]
        mean, sem = harness.mean_sem(final)
        return {"final_coverage": mean, "final_coverage_sem": sem,
                "max_coverage": aggregated["avg_max_reward"],
                "pc_success": aggregated["pc_success"], "avg_max_reward": aggregated["avg_max_reward"],
                "eval_s": aggregated["eval_s"]}

    suffix = f"_{harness.digest(overrides)}" if overrides else ""
    return harness.cached_json(
        checkpoint.parent / f"pusht_eval_{mode.episodes}x{mode.episode_length}_seed{seed}{suffix}.json", run)


def seed_suffix(train_seed: int) -> str:
    """What a run's directory and a results file name add for another training seed than the first."""
    return f"_seed{train_seed}" if train_seed != SEED else ""


def recording_dir(work: Path, setting: str) -> Path:
    """Where a work dir keeps the demonstrations of a setting."""
    return work / f"pusht_{setting}"


def run_dir(work: Path, setting: str, peer: str, train_seed: int = SEED) -> Path:
    """Where a work dir keeps a peer's lerobot-train run."""
    return work / f"{setting}_{peer}{seed_suffix(train_seed)}"


def results_name(mode: str, settings: tuple[str, ...], train_seed: int) -> str:
    """pusht[_<mode>][_<settings>][_seed<N>]: a call for other settings than the mode's (say, image PushT at the
    medium budget) writes its own files, not over the mode's results."""
    suffix = "" if settings == MODES[mode].settings else "_" + "_".join(settings)
    return ("pusht" if mode == "quick" else f"pusht_{mode}") + suffix + seed_suffix(train_seed)


@dataclass(frozen=True)
class Budget:
    epochs: int  # the mode's, or the peer's cap
    tokenizer_steps: int  # a two-stage peer's first stage (0: one stage)
    total: int  # steps


def budget(peer: str, setting: str, mode: Mode, spe: int) -> Budget:
    epochs = mode.tokenizer_epochs + mode.prior_epochs
    capped = min(epochs, mode.max_epochs.get(setting, {}).get(peer, epochs))
    two_stage = harness.base_peer(peer) in ("quest", "quest_vqbet", "vqbet")
    tokenizer_epochs = mode.tokenizer_epochs * capped / epochs if two_stage else 0  # keeps the stages' ratio
    return Budget(capped, round(tokenizer_epochs * spe), capped * spe)


def evaluate_curve(peer: str, setting: str, out: Path, mode: Mode, spe: int, steps: Budget) -> dict[float, dict]:
    """The run's curve checkpoints saved so far, past a two-stage peer's tokenizer stage (no policy to run yet),
    evaluated: by epochs, the last one last."""
    curve = {}
    for step, checkpoint in harness.curve_checkpoints(out, mode.curve_every * spe, steps.total).items():
        if step > steps.tokenizer_steps or step == steps.total:
            epoch = round(step / spe, 2)
            curve[epoch] = evaluate(checkpoint, setting, mode)
            print(f"    {setting} {peer} after {epoch} epochs: {curve[epoch]}", flush=True)
    return curve


def evaluate_saved(peer: str, setting: str, work: Path, mode: Mode, train_seed: int) -> None:
    """`--evaluate-saved`: a run under way in another process (or cut at a session's end) evaluated at the curve
    checkpoints it has saved, into the caches the training call reuses."""
    out = run_dir(work, setting, peer, train_seed)
    if not (out / "checkpoints" / "last").is_dir():
        print(f"... {setting} {peer}: no checkpoint saved yet in {out}", flush=True)
        return
    spe = harness.steps_per_epoch(recording_dir(work, setting), mode.batch_size)
    if not evaluate_curve(peer, setting, out, mode, spe, budget(peer, setting, mode, spe)):
        print(f"... {setting} {peer}: no curve checkpoint past the tokenizer stage saved yet in {out}", flush=True)


def run_peer(peer: str, setting: str, data: Path, work: Path, mode: Mode, spe: int,
             inference_variants: tuple[str, ...] = (), train_seed: int = SEED, training_resets: bool = False) -> dict:
    steps = budget(peer, setting, mode, spe)
    print(f"... {setting} {peer}: {steps.epochs} epochs, {steps.total} steps", flush=True)
    out = run_dir(work, setting, peer, train_seed)
    trained = harness.train(peer_args(peer, setting, steps.tokenizer_steps), data, out, steps.total, mode.batch_size,
                            train_seed, save_freq=harness.save_freq(mode.save_every, mode.curve_every, spe),
                            num_workers=mode.num_workers)
    curve = evaluate_curve(peer, setting, out, mode, spe, steps)
    last, last_checkpoint = curve[max(curve)], trained.checkpoint
    inference = {}
    for variant in inference_variants:
        base, overrides = INFERENCE_VARIANTS[variant]
        if harness.base_peer(peer) == base:
            inference[variant] = evaluate(last_checkpoint, setting, mode, overrides)
            print(f"    {setting} {peer}, {variant}: {inference[variant]}", flush=True)
    result = {"epochs": steps.epochs, "train": vars(trained), "metrics": last, "curve": curve, "inference": inference}
    if training_resets:  # the same policy from the demonstrations' own first reset states: fit vs generalisation
        result["training_resets"] = evaluate(last_checkpoint, setting, mode, seed=TRAIN_SEED_OFFSET + SEED)
        print(f"    {setting} {peer} from the demonstrations' resets: {result['training_resets']}", flush=True)
    return result


# What results files must share to sit in one table (`--combine`): the demonstrations, the budget and the episodes.
COMPARABLE = ("mode", "seed", "train_seed", "eval_seed", "frames", "video_backend", "demos", "noise",
              "perturbation_labels", "tokenizer_epochs", "prior_epochs", "batch_size", "episodes", "episode_length",
              "curve_every")
# What older files left out: the mode's fields, and --train-seed (files before it trained at SEED).
value = harness.meta_reader(Mode, train_seed=SEED)


def combine(paths: list[Path]) -> tuple[dict, dict]:
    """The meta and results of earlier calls as those of one call, each setting's peers side by side; the caps of
    every call kept, `combined_from` naming the files. A peer in several files at other epochs is its run at the
    most epochs, the others kept as its `own_runs` (a run whose schedule fits a capped peer's budget: the targets
    compare it, not a checkpoint halfway through the longer schedule)."""
    loaded = harness.comparable_results(paths, "pusht.py", COMPARABLE, value)
    runs: dict[str, dict[str, dict[int, dict]]] = {}  # setting -> peer -> epochs -> result
    for path, payload in zip(paths, loaded):
        for setting, peers in payload["results"].items():
            for peer, result in peers.items():
                if result["epochs"] in runs.setdefault(setting, {}).setdefault(peer, {}):
                    raise SystemExit(f"--combine: {path} has {setting} {peer} at {result['epochs']} epochs again "
                                     "(an earlier file has it)")
                runs[setting][peer][result["epochs"]] = result
    merged = {setting: {peer: {**by_epochs[max(by_epochs)],
                               **({"own_runs": {str(e): by_epochs[e] for e in sorted(by_epochs)[:-1]}}
                                  if len(by_epochs) > 1 else {})}
                        for peer, by_epochs in peers.items()} for setting, peers in runs.items()}
    results = {setting: {p: merged[setting][p] for p in (*SETTINGS[setting].peers, *ABLATIONS) if p in merged[setting]}
               for setting in SETTINGS if setting in merged}
    caps: dict[str, dict[str, int]] = {}
    for payload in loaded:  # a cap that gave a peer its own shorter run is not the cap of its main run
        for setting, peers in payload["meta"]["max_epochs"].items():
            caps.setdefault(setting, {}).update({peer: cap for peer, cap in peers.items()
                                                 if str(cap) not in merged.get(setting, {}).get(peer, {})
                                                 .get("own_runs", {})})
    meta = harness.combined_meta(paths, loaded, settings=list(results), max_epochs=caps)
    return meta, results


def every_run(peers: dict) -> list[tuple[str, dict, bool]]:
    """A setting's runs for its table: each peer's, then its shorter runs of its own (`own_runs`), flagged."""
    return [(peer, r, r is not main) for peer, main in peers.items()
            for r in (main, *main.get("own_runs", {}).values())]


def markdown(meta: dict, mode: Mode, results: dict) -> str:
    lines = ["# PushT, state and image (LeRobot's pusht env)", "", harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: {mode.demos} scripted-expert demonstrations ({meta['frames']} frames, "
             f"{mode.noise:.0%} perturbation steps"
             f"{', labelled with the expert action (DART)' if mode.perturbation_labels == 'expert' else ''}; "
             f"the expert: {meta['expert']}), "
             f"{mode.tokenizer_epochs} tokenizer + {mode.prior_epochs} prior epochs for the two-stage peers "
             f"(the others train for the sum) at batch {mode.batch_size}, unless the epochs column says less, "
             f"lerobot-train seed {value(meta, 'train_seed')}; "
             f"{mode.episodes} seeded episodes of at most {mode.episode_length} steps (seeds {EVAL_SEED}+). "
             "Coverage is gym-pusht's reward, clip(coverage / 0.95, 0, 1): final = at the episode's last step, "
             f"max = its best step (VQ-BeT's metrics). Video decoding: {meta['video_backend']}.", ""]
    if "combined_from" in meta:
        lines += ["The peers' numbers come from separate calls on the same demonstrations, budget and evaluation "
                  f"episodes: {', '.join(f'`{Path(p).name}`' for p in meta['combined_from'])}.", ""]
    for setting, peers in results.items():
        lines += [f"## {SETTINGS[setting].title} (`--env.obs_type={SETTINGS[setting].obs_type}`)", ""]
        rows = [[f"{peer}, a run of its own" if own else peer, r["epochs"], r["metrics"]["final_coverage"],
                 r["metrics"].get("final_coverage_sem"), r["metrics"]["max_coverage"], r["metrics"]["pc_success"],
                 r["train"]["wall_s"] / 60, r["train"]["update_s"]] for peer, r, own in every_run(peers)]
        lines += harness.md_table(["peer", "epochs", "final coverage", "± s.e. (over episodes)", "max coverage",
                                   "pc_success", "train wall (min)", "update (s)"], rows)
        rows = [[peer, variant, json.dumps(INFERENCE_VARIANTS[variant][1]), m["final_coverage"],
                 m.get("final_coverage_sem"), m["max_coverage"], m["pc_success"]]
                for peer, r in peers.items() for variant, m in r.get("inference", {}).items()]
        if rows:
            lines += ["", "The last checkpoints evaluated again with inference changes (same weights, same episodes; "
                      "the row above is the preset's):", ""]
            lines += harness.md_table(["peer", "variant", "policy fields", "final coverage", "± s.e.",
                                       "max coverage", "pc_success"], rows)
        rows = [[peer, r["metrics"]["final_coverage"], m["final_coverage"], m.get("final_coverage_sem"),
                 m["max_coverage"], m["pc_success"]] for peer, r in peers.items()
                if (m := r.get("training_resets"))]
        if rows:
            lines += ["", f"The last checkpoints from the reset states of the first {mode.episodes} demonstrations "
                      f"(seeds {TRAIN_SEED_OFFSET + SEED}+, the generator's; those of failed expert attempts were "
                      "not kept), beside the unseen evaluation episodes': a policy that does much better from its "
                      "own demonstrations' starts fits them without generalising:", ""]
            lines += harness.md_table(["peer", "final coverage, evaluation episodes", "final coverage, training "
                                       "resets", "± s.e.", "max coverage", "pc_success"], rows)
        epochs = sorted({float(e) for r in peers.values() for e in r["curve"]})
        for metric in ("final_coverage", "pc_success") if len(epochs) > 1 else ():
            lines += ["", f"{metric.replace('_', ' ')} against training epochs:", ""]
            rows = [[e, *(r["curve"].get(e, r["curve"].get(str(e), {})).get(metric) for r in peers.values())]
                    for e in epochs]
            lines += harness.md_table(["epochs", *peers], rows)
        lines += ["", f"VQ-BeT paper, {SETTINGS[setting].title} (human demonstrations): final coverage "
                  f"{SETTINGS[setting].paper}.", ""]
    lines += ["## Targets", ""]
    lines += harness.md_table(["target", "measured", "met"], targets(results))
    return "\n".join(lines) + "\n"


def at_epochs(result: dict, epochs: float) -> dict[str, float]:
    """A peer's evaluation after `epochs`: its last at its own budget, else the last of a run of its own with that
    budget (`own_runs`, from `--combine`), else its curve's checkpoint there."""
    if epochs == result["epochs"]:
        return result["metrics"]
    if (own := result.get("own_runs", {}).get(str(epochs))) is not None:
        return own["metrics"]
    curve = {float(e): m for e, m in result["curve"].items()}
    if epochs not in curve:
        raise ValueError(f"no checkpoint after {epochs} epochs (the curve has {sorted(curve)}): curve_every must "
                         "divide every capped peer's epochs")
    return curve[epochs]


def targets(results: dict) -> list[list[object]]:
    def row(name: str, ok: bool, shown: str) -> list[object]:
        return [name, shown, "yes" if ok else "**no**"]

    rows = []
    for setting, peers in results.items():
        final = {p: r["metrics"]["final_coverage"] for p, r in peers.items()}
        success = {p: r["metrics"]["pc_success"] for p, r in peers.items()}
        lerobot = [p for p in peers if not p.startswith("quest")]
        paper = SETTINGS[setting].paper
        for ours in ("quest", "quest_vqbet"):
            if ours in final:
                rows.append(row(f"{setting}: {ours} final coverage >= {paper}", final[ours] >= paper,
                                f"{final[ours]:.3f}"))
        if {"quest", "quest_vqbet"} <= set(final) and setting == "state":
            rows.append(row("state: quest >= quest_vqbet (final coverage)", final["quest"] >= final["quest_vqbet"],
                            f"{final['quest']:.3f} vs {final['quest_vqbet']:.3f}"))
        for ours in (p for p in ("quest", "quest_vqbet") if p in peers and SETTINGS[setting].camera):
            for theirs in (p for p in ("vqbet", "diffusion") if p in peers):
                budget = min(peers[theirs]["epochs"], peers[ours]["epochs"])
                mine, other = (at_epochs(peers[p], budget)["final_coverage"] for p in (ours, theirs))
                rows.append(row(f"{setting}: {ours} final coverage >= {theirs}'s at {budget} epochs", mine >= other,
                                f"{mine:.3f} vs {other:.3f}"))
        if lerobot:
            best = max(lerobot, key=lambda p: success[p])
            margin = 5.0 if setting == "state" else 0.0
            for ours in ("quest", "quest_vqbet"):
                if ours in success:
                    rows.append(row(f"{setting}: {ours} pc_success >= best LeRobot peer + {margin:.0f}",
                                    success[ours] >= success[best] + margin,
                                    f"{success[ours]:.1f} vs {best} {success[best]:.1f}"))
    return rows


def plot(results: dict, path: Path, key: str = "metrics") -> None:
    plt = pyplot("the benchmark's plots")

    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.5), squeeze=False)
    for ax, (setting, peers) in zip(axes[0], results.items()):
        if key == "curve":
            for peer, r in peers.items():
                epochs = sorted(float(e) for e in r["curve"])
                values = [r["curve"].get(e, r["curve"].get(str(e)))["pc_success"] for e in epochs]
                ax.plot(epochs, values, marker="o", label=peer)
            ax.set_xlabel("training epochs (tokenizer stage included)")
            ax.set_ylabel("pc_success (%)")
            ax.set_ylim(0, 100)
            ax.legend(fontsize=8)
        else:
            runs = every_run(peers)
            for i, metric in enumerate(("final_coverage", "max_coverage")):
                ax.bar([x + (i - 0.5) * 0.4 for x in range(len(runs))],
                       [r["metrics"][metric] for _, r, _ in runs], 0.4, label=metric.replace("_", " "))
            ax.axhline(SETTINGS[setting].paper, color="gray", linestyle="--", linewidth=1, label="VQ-BeT paper (final)")
            ticks = [f"{p}\n{r['epochs']} ep" + ("\nown run" if own else "") for p, r, own in runs]
            ax.set_xticks(range(len(runs)), ticks, fontsize=8)
            ax.set_ylim(0, 1)
            ax.set_ylabel("coverage")
            ax.legend(fontsize=8)
        ax.set_title(SETTINGS[setting].title)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def chosen_peers(setting: str, named: list[str] | None) -> list[str]:
    """The `--peers` a setting runs, in its table's order (default: all of its own)."""
    return [p for p in (*SETTINGS[setting].peers, *ABLATIONS) if p in (named or SETTINGS[setting].peers)]


def write(results_dir: Path, name: str, meta: dict, mode: Mode, results: dict) -> None:
    harness.write_results(results_dir, name, meta, {"results": results}, markdown(meta, mode, results))
    plot(results, results_dir / f"{name}.png")
    plot(results, results_dir / f"{name}_curve.png", key="curve")


def image_cap(text: str) -> list[tuple[str, int]]:
    """One `--max-image-epochs` item: `N` (LeRobot's image peers) or `PEER=N`, as (peer, epochs) pairs."""
    peer, _, epochs = text.rpartition("=")
    if peer and peer not in IMAGE_PEERS:
        raise argparse.ArgumentTypeError(f"{peer!r} is not an image peer ({', '.join(IMAGE_PEERS)})")
    if not epochs.isdigit() or int(epochs) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the epochs must be a positive integer")
    return [(p, int(epochs)) for p in ((peer,) if peer else LEROBOT_IMAGE_PEERS)]


def image_caps(given: list[list[tuple[str, int]]]) -> dict[str, int]:
    """The `--max-image-epochs` items as {peer: epochs}, a later item overriding an earlier one."""
    return dict(cap for item in given for cap in item)


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), help="default: the mode's")
    parser.add_argument("--perturbation-labels", choices=PERTURBATION_LABELS,
                        help="what a perturbation step of the demonstrations records: the push it executed (the "
                             "default) or the expert's action in that state (DART-style; in a work dir of its own)")
    parser.add_argument("--max-image-epochs", nargs="+", type=image_cap, default=(), metavar="[PEER=]N",
                        help="cap image peers' epochs: N caps LeRobot's (vqbet, diffusion, act), PEER=N one peer "
                             "(e.g. quest_vqbet=10: its 5-frame window costs 5x quest's camera update)")
    every_peer = sorted({p for setting in SETTINGS.values() for p in setting.peers})
    parser.add_argument("--peers", nargs="+", choices=every_peer + ABLATIONS,
                        help="default: every peer of each setting; ablations (variants of quest) when named")
    parser.add_argument("--inference-variants", nargs="+", choices=sorted(INFERENCE_VARIANTS), default=(),
                        help="also evaluate the last checkpoints of the peers they apply to with these changes")
    parser.add_argument("--training-resets", action="store_true",
                        help="also evaluate each last checkpoint from the demonstrations' own reset states (fit vs "
                             "generalisation)")
    parser.add_argument("--work-dir", type=Path, help="keep datasets, runs and evaluations here (default: temp dir)")
    parser.add_argument("--name", help="results file name (default: pusht[_<mode>][_<settings, if not the mode's>]"
                                       "[_seed<train seed>])")
    parser.add_argument("--combine", nargs="+", type=Path, metavar="RESULTS_JSON",
                        help="train nothing: write the tables of these calls' results files side by side (the same "
                             "mode, demonstrations and evaluation episodes)")
    parser.add_argument("--evaluate-saved", action="store_true",
                        help="train nothing: evaluate the curve checkpoints the named peers' runs in --work-dir have "
                             "saved so far (a run under way in another process, or cut short), cached for its call")
    parser.add_argument("--train-seed", type=int, default=SEED,
                        help="lerobot-train's --seed (weights, batch order); the demonstrations and the evaluation "
                             "episodes stay the same")
    args = parser.parse_args()
    if args.combine:
        if not args.name:
            parser.error("--combine needs --name (the files it reads keep theirs)")
        meta, results = combine(args.combine)
        mode = harness.mode_from_meta(Mode, meta)
        write(args.results_dir, args.name, meta, mode, results)
        return
    caps = {s: image_caps(args.max_image_epochs) for s in CAMERA_SETTINGS} if args.max_image_epochs else None
    mode = harness.resolve_mode(args, MODES, settings=args.settings and tuple(args.settings), max_epochs=caps,
                                perturbation_labels=args.perturbation_labels)
    if args.training_resets and mode.episodes > mode.demos:
        parser.error(f"--training-resets: --episodes {mode.episodes} is more than the {mode.demos} demonstrations")
    if args.evaluate_saved:
        if args.work_dir is None:
            parser.error("--evaluate-saved needs the --work-dir the runs train in")
        for setting in mode.settings:
            for peer in chosen_peers(setting, args.peers):
                evaluate_saved(peer, setting, args.work_dir, mode, args.train_seed)
        return
    name = args.name or results_name(args.mode, mode.settings, args.train_seed)
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_pusht_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        results = {}
        for setting in mode.settings:
            data, expert = harness.record({"env": "pusht", "obs_type": SETTINGS[setting].obs_type,
                                           "episodes_per_task": mode.demos, "seed": SEED, "noise": mode.noise,
                                           "video": SETTINGS[setting].video,
                                           "perturbation_labels": mode.perturbation_labels},
                                          recording_dir(work, setting))
            frames = harness.dataset_frames(data)
            spe = harness.steps_per_epoch(data, mode.batch_size)
            peers = chosen_peers(setting, args.peers)
            results[setting] = {peer: run_peer(peer, setting, data, work, mode, spe, tuple(args.inference_variants),
                                                  args.train_seed, args.training_resets)
                                for peer in peers}
        meta = harness.machine_info(mode=args.mode, seed=SEED, train_seed=args.train_seed, eval_seed=EVAL_SEED,
                                    frames=frames, expert=expert, video_backend=harness.video_backend(), **vars(mode))
        write(args.results_dir, name, meta, mode, results)
    finally:
        if args.work_dir is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
