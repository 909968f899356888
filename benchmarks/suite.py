"""Benchmarks written as specs: what to record, which peers with which flags, the budgets, the evaluation env and
what to read off its episodes. `main(specs)` runs one: it records the demonstrations (`lerobot-quest-generate`),
trains every peer from every seed with the real `lerobot-train`, evaluates the curve checkpoints with LeRobot's
evaluator on the same seeded episodes, and writes `results/<name>.{json,md}`, `<name>.png` and `<name>_curve.png`.

Two metric families, one per kind of benchmark (a spec's `metrics`):
- `MultiGoal`: VQ-BeT's for its multimodal benchmarks (paper §4.3, Tables 2 and 9): the expected number of the
  demonstrations' tasks (or goals) completed, p1..pn (the fraction of episodes that completed at least k), and the
  pn-entropy of the order they were completed in (Kitchen, Ant).
- `TaskSuccess`: the env's own success per task, in % of the episodes, and its mean over the tasks (LIBERO).
Both per seed, with the mean and standard deviation over seeds; the demonstrations' own numbers sit beside them. A
kept `--work-dir` reuses the recording, every finished run and evaluation, and resumes an interrupted recording or
training run, so a benchmark longer than a session runs in pieces (`--peers`, `--seeds` and `--evaluate-saved`
pick a piece).

A spec with a `Transfer` is QueST's few-shot protocol (LIBERO): each peer pretrained once on the recipe, then per
seed fine-tuned on a few demonstrations of held-out tasks and evaluated on those.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar
from pathlib import Path

import harness
import numpy as np

from lerobot_quest.envs.common import episodes_per_task, success_per_task
from lerobot_quest.envs.multigoal import goal_order_entropy, orders_from_flags
from lerobot_quest.extras import pyplot

EVAL_SEED = 1000
# The two-stage peers: their first `tokenizer_epochs` train the action tokenizer, the others train for all epochs.
TWO_STAGE = ("quest", "quest_vqbet")
OURS = TWO_STAGE


@dataclass(frozen=True)
class Budget:
    """A benchmark mode: every number can be overridden on the command line (`--epochs 10`)."""

    demos: int  # demonstrations (a multitask spec: per task)
    epochs: int  # every peer's, the two-stage peers' tokenizer epochs included
    tokenizer_epochs: int
    batch_size: int
    episodes: int  # evaluation episodes per checkpoint (per task), from seeds EVAL_SEED, EVAL_SEED + 1, ...
    curve_every: int  # epochs between evaluated checkpoints (0: the last only)
    seeds: int = 3  # lerobot-train seeds 0, 1, ... per peer
    eval_batch: int = 10
    save_every: int = 0  # epochs between checkpoints (0: curve_every's), so a slow run stopped early loses less
    num_workers: int = 1  # lerobot-train's data loader processes
    record_workers: int = 1  # expert processes while recording
    eval_length: int = 0  # steps of an evaluation episode (0: the recording's; less only for a smoke test)
    shots: int = 0  # a transfer spec's demonstrations per held-out task (recorded per fine-tuning seed)
    finetune_epochs: int = 0  # a transfer spec's fine-tuning epochs of its shots
    finetune_save_every: int = 0  # epochs between fine-tuning checkpoints kept to resume from (0: the last only)


def _loaded_columns(root: Path) -> dict[str, np.ndarray]:
    """A recorded dataset's non-image columns as numpy arrays, by key."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = LeRobotDataset(f"local/{root.name}", root=root).hf_dataset.with_format("numpy")
    return {key: np.asarray(data[key]) for key in data.column_names if not key.startswith("observation.image")}


def _lengths(index: np.ndarray) -> dict[str, float]:
    lengths = np.unique(index, return_counts=True)[1]
    return {"mean": float(lengths.mean()), "p90": float(np.percentile(lengths, 90)), "max": int(lengths.max())}


# Goal flags from the episode columns (observation features as numpy arrays, by key): (flags (T, n), distances
# (T, n): how far each goal is from being reached, for the one an episode's last step reaches).
GoalReader = Callable[[dict[str, np.ndarray]], tuple[np.ndarray, np.ndarray]]


def goal_metrics(orders: list[list[int]], counts: list[int], n_goals: int) -> dict:
    """VQ-BeT's numbers over episodes: expected goals (of n_goals), p1..pn and the pn-entropy of the orders."""
    capped = [min(count, n_goals) for count in counts]
    return {"goals": statistics.mean(capped), "p": [float(np.mean([c >= k for c in capped]))
                                                   for k in range(1, n_goals + 1)],
            "entropy_bits": goal_order_entropy(orders, n_goals),
            "distinct_orders": len({tuple(o[:n_goals]) for o in orders if len(o) >= n_goals}), "episodes": len(counts)}


def mean_std(values: list[float]) -> tuple[float, float | None]:
    return statistics.mean(values), (statistics.stdev(values) if len(values) > 1 else None)


@dataclass(frozen=True)
class MultiGoal:
    """VQ-BeT's metrics: how many of the demonstrations' `n_goals` an episode completes, and in which order."""

    goals: GoalReader
    n_goals: int  # how many goals a demonstration reaches (the metrics count up to it)
    n_orders_from: int  # ... drawn from how many (Kitchen: 4 of 7 tasks; Ant: the 4 corners)
    key: ClassVar[str] = "goals"  # a run's headline number
    episode_data: ClassVar[bool] = True  # the orders are read off every step's observations
    counted: ClassVar[str] = ""  # what the budget's demos and episodes count per (all of them: "")

    def unit(self) -> str:
        return f"goals (of {self.n_goals})"

    def orders(self, columns: dict[str, np.ndarray], counts: list[int]) -> list[list[int]]:
        """The goal orders of the first len(counts) episodes (LeRobot's evaluator rolls whole batches of envs out and
        reports the first n_episodes)."""
        kept = columns["episode_index"] < len(counts)
        columns = {key: value[kept] for key, value in columns.items()}
        flags, distances = self.goals(columns)
        return orders_from_flags(flags, columns["episode_index"], counts, distances)

    def of_demonstrations(self, root: Path) -> dict:
        """The orders the recording's episodes completed their goals in (every kept episode completed all of them),
        read off the frames as an evaluation's are."""
        columns = _loaded_columns(root)
        index, rewards = columns["episode_index"], columns["next.reward"].reshape(-1)
        counts = [round(float(rewards[index == e].sum())) for e in np.unique(index)]
        orders = self.orders(columns, counts)  # each episode ends at the step that completes its last goal
        return {**goal_metrics(orders, counts, self.n_goals), "orders": orders, "steps": _lengths(index)}

    def of_evaluation(self, info: dict) -> dict:
        columns = {key: value.numpy() for key, value in info["episodes"].items()
                   if not key.startswith("observation.image")}
        counts = [round(episode["sum_reward"]) for episode in info["per_episode"]]
        orders = self.orders(columns, counts)
        return {**goal_metrics(orders, counts, self.n_goals), "counts": counts, "orders": orders,
                "eval_s": info["aggregated"]["eval_s"]}

    def aggregate(self, runs: dict[int, dict]) -> dict:
        """Mean and standard deviation over seeds of a peer's last-checkpoint metrics."""
        goals, std = mean_std([run["metrics"]["goals"] for run in runs.values()])
        return {"goals": goals, "goals_std": std, "p": np.mean([run["metrics"]["p"] for run in runs.values()],
                                                               axis=0).tolist(),
                "entropy_bits": statistics.mean(run["metrics"]["entropy_bits"] for run in runs.values()),
                "distinct_orders": statistics.mean(run["metrics"]["distinct_orders"] for run in runs.values()),
                "seeds": sorted(runs)}

    def describe(self) -> str:
        n = self.n_goals
        return (f"Goals: the demonstrations' {n} (more count as {n}); p_k: episodes completing >= k; entropy: of the "
                f"order of the first {n} over the episodes completing {n} (VQ-BeT's p{n}-entropy).")

    def columns(self) -> list[str]:
        n = self.n_goals
        return [self.unit(), "± std (seeds)", *(f"p{k}" for k in range(1, n + 1)), f"p{n} entropy (bits)",
                "distinct orders"]

    def cells(self, metrics: dict) -> list[object]:
        return [metrics["goals"], metrics.get("goals_std"), *metrics["p"], metrics["entropy_bits"],
                metrics["distinct_orders"]]

    def demonstrations_line(self, demos: dict, budget: Budget) -> str:
        steps, n = demos["steps"], self.n_goals
        # The most an empirical order distribution of these episodes can hold: each in an order of its own.
        most = math.log2(min(budget.demos, math.perm(self.n_orders_from, n)))
        return (f"Demonstrations: the last goal at step {steps['mean']:.0f} on average (90th percentile "
                f"{steps['p90']:.0f}, max {steps['max']}); their p{n} entropy {demos['entropy_bits']:.2f} bits of the "
                f"{most:.2f} that {budget.demos} episodes can show ({100 * demos['entropy_bits'] / most:.1f} %).")

    def plot_bars(self, plt, demos: dict, summary: dict, path: Path) -> None:
        """p1..pn and the order entropy per peer."""
        fig, (p_ax, h_ax) = plt.subplots(1, 2, figsize=(11, 4))
        everything = {"demonstrations": demos, **summary}
        width = 0.8 / len(everything)
        for i, (name, metrics) in enumerate(everything.items()):
            p_ax.bar([k + (i - (len(everything) - 1) / 2) * width for k in range(self.n_goals)], metrics["p"],
                     width, label=name)
        p_ax.set_xticks(range(self.n_goals), [f"p{k + 1}" for k in range(self.n_goals)])
        p_ax.set_title(f"completed at least k of {self.n_goals}")
        p_ax.legend(fontsize=8)
        h_ax.bar(list(everything), [m["entropy_bits"] for m in everything.values()])
        h_ax.set_title(f"p{self.n_goals} order entropy (bits)")
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)


@dataclass(frozen=True)
class TaskSuccess:
    """The env's own success, per task: % of a task's evaluation episodes that ended in it (LeRobot's
    `pc_success`), and the mean over the tasks."""

    tasks: dict[int, str]  # the env's task ids (as LeRobot's evaluator reports them) -> the names shown
    key: ClassVar[str] = "success"
    episode_data: ClassVar[bool] = False  # eval_policy_all's per-task successes are all it needs
    counted: ClassVar[str] = " per task"

    def unit(self) -> str:
        return "success (%, mean over tasks)"

    def of_demonstrations(self, root: Path) -> dict:
        """How many episodes each task has and how long they are (each ends at the env's success)."""
        columns = _loaded_columns(root)
        index, task = columns["episode_index"], columns["task_index"].reshape(-1)
        first = np.unique(index, return_index=True)[1]
        names = list(self.tasks.values())  # the recording's task indices follow the recipe's task ids
        per_task = {names[t]: int((task[first] == t).sum()) for t in np.unique(task)}
        return {"episodes_per_task": per_task, "steps": _lengths(index)}

    def of_evaluation(self, info: dict) -> dict:
        rates = success_per_task(info, self.tasks)
        return {"success": statistics.mean(rates.values()), "per_task": rates,
                "episodes": episodes_per_task(info, self.tasks), "eval_s": info["overall"]["eval_s"]}

    def aggregate(self, runs: dict[int, dict]) -> dict:
        success, std = mean_std([run["metrics"]["success"] for run in runs.values()])
        return {"success": success, "success_std": std, "seeds": sorted(runs),
                "per_task": {name: statistics.mean(run["metrics"]["per_task"][name] for run in runs.values())
                             for name in self.tasks.values()}}

    def describe(self) -> str:
        return ("Success: the env's own `is_success` within the episode's steps, in % of a task's episodes "
                "(LeRobot's pc_success), and the mean over the tasks.")

    def columns(self) -> list[str]:
        return [self.unit(), "± std (seeds)", *self.tasks.values()]

    def cells(self, metrics: dict) -> list[object]:
        return [metrics["success"], metrics.get("success_std"), *(metrics["per_task"][n] for n in self.tasks.values())]

    def demonstrations_line(self, demos: dict, budget: Budget) -> str:
        steps = demos["steps"]
        per_task = ", ".join(f"{name} {count}" for name, count in demos["episodes_per_task"].items())
        return (f"Demonstrations (every one ends at the env's success): {per_task}; {steps['mean']:.0f} steps on "
                f"average (90th percentile {steps['p90']:.0f}, max {steps['max']}).")

    def plot_bars(self, plt, demos: dict, summary: dict, path: Path) -> None:
        """Success per task per peer."""
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(self.tasks) + 3), 4))
        names = list(self.tasks.values())
        width = 0.8 / max(1, len(summary))
        for i, (peer, metrics) in enumerate(summary.items()):
            ax.bar([k + (i - (len(summary) - 1) / 2) * width for k in range(len(names))],
                   [metrics["per_task"][n] for n in names], width, label=peer)
        ax.set_xticks(range(len(names)), names, fontsize=8)
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)


@dataclass(frozen=True)
class Transfer:
    """QueST's few-shot protocol (paper §4.2): every peer is pretrained once (lerobot-train seed 0) on the spec's
    recipe, then for each seed s fine-tuned from that checkpoint (`--policy.path`) on `Budget.shots`
    demonstrations a held-out task, recorded for that seed, and evaluated on the held-out tasks: a transfer
    spec's `env` and `metrics` are the held-out tasks', its seeds the fine-tuning's."""

    recipe: dict  # the held-out tasks' lerobot-quest-generate settings (their seed: `shot_seed`)
    flags: dict[str, tuple[str, ...]] = field(default_factory=dict)  # a base peer's fine-tuning flags (else none)

    @staticmethod
    def shot_seed(seed: int) -> int:
        """The recipe seed of fine-tuning seed `seed`'s shots: apart from each other's and the pretraining's (0)."""
        return 1000 * (seed + 1)


@dataclass(frozen=True)
class Spec:
    name: str  # results file stem
    title: str
    recipe: dict  # lerobot-quest-generate settings (GenerateConfig fields but episodes_per_task, episode_length)
    episode_length: int  # of the recording and the evaluation alike
    env: Callable[[int], object]  # the evaluation's EnvConfig for an episode length
    peers: dict[str, tuple[str, ...]]  # lerobot-train policy flags of each peer
    modes: dict[str, Budget]
    metrics: MultiGoal | TaskSuccess
    paper: dict[str, float]  # the papers' numbers per method, for reference ...
    paper_source: str  # ... and where they come from
    target: float | None  # target_peer's target, in the metrics' headline unit (None: none but the peers')
    target_peer: str = "quest_vqbet"
    margin: float = 0.5  # ours must beat LeRobot's best peer by this much
    notes: str = ""
    # Variants of a peer that test a hypothesis, run only when `--peers` names them: name -> (the peer, the flags
    # added to its own). A call of ablations alone writes its own results file (<name>_<ablations>).
    ablations: dict[str, tuple[str, tuple[str, ...]]] = field(default_factory=dict)
    # Variants of inference settings alone: name -> (a peer or an ablation, `--policy.<field>` values set when its
    # checkpoints are evaluated, as `lerobot-eval --policy.<field>=...` would). They evaluate that run's
    # checkpoints and train nothing; `--peers` names them as it names ablations.
    inference_ablations: dict[str, tuple[str, dict[str, object]]] = field(default_factory=dict)
    transfer: Transfer | None = None  # set: the peers are pretrained on `recipe`, then fine-tuned and evaluated


def trained_as(spec: Spec, peer: str) -> str:
    """The run whose checkpoints a peer evaluates: an inference ablation's target's, else its own."""
    return spec.inference_ablations[peer][0] if peer in spec.inference_ablations else peer


def base_peer(spec: Spec, peer: str) -> str:
    """The peer an ablation varies (a peer is its own)."""
    peer = trained_as(spec, peer)
    return spec.ablations[peer][0] if peer in spec.ablations else peer


def inference_flags(spec: Spec, peer: str) -> str:
    return " ".join(f"--policy.{key}={value}" for key, value in spec.inference_ablations[peer][1].items())


def evaluate(spec: Spec, checkpoint: Path, budget: Budget, peer: str) -> dict:
    """LeRobot's evaluation of one checkpoint on the spec's env as `peer` sees it (an inference ablation's settings),
    cached beside it."""
    env = spec.env(budget.eval_length or spec.episode_length)
    overrides = spec.inference_ablations[peer][1] if peer in spec.inference_ablations else {}

    def run() -> dict:
        info = harness.evaluate(checkpoint, env, budget.episodes, batch_size=min(budget.eval_batch, budget.episodes),
                                seed=EVAL_SEED, episode_data=spec.metrics.episode_data, policy_overrides=overrides)
        return spec.metrics.of_evaluation(info)

    name = f"{spec.name}_eval_{budget.episodes}x{env.episode_length}_seed{EVAL_SEED}"
    return harness.cached_json(checkpoint.parent / f"{name}{f'_{peer}' if overrides else ''}.json", run)


def steps(spec: Spec, peer: str, budget: Budget, spe: int) -> tuple[int, int]:
    """(tokenizer steps, total steps) of a peer trained from scratch: the same epochs for every peer."""
    return (budget.tokenizer_epochs * spe if base_peer(spec, peer) in TWO_STAGE else 0), budget.epochs * spe


def evaluated_steps(spec: Spec, peer: str, budget: Budget, spe: int) -> tuple[int, int]:
    """(steps before the first evaluated checkpoint, total steps) of the run a peer is evaluated on: its training,
    past its tokenizer stage; a transfer's fine-tuning, all of it (its step counter starts past that stage)."""
    return (0, budget.finetune_epochs * spe) if spec.transfer is not None else steps(spec, peer, budget, spe)


def peer_args(spec: Spec, peer: str, tokenizer_steps: int) -> list[str]:
    base = base_peer(spec, peer)
    return [*spec.peers[base], *(spec.ablations[peer][1] if peer in spec.ablations else ()),
            *([f"--policy.tokenizer_steps={tokenizer_steps}"] if base in TWO_STAGE else [])]


def curve(spec: Spec, peer: str, out: Path, budget: Budget, spe: int) -> dict[float, dict]:
    """The saved curve checkpoints of the evaluated run, evaluated, by epochs."""
    first, total = evaluated_steps(spec, peer, budget, spe)
    points = {}
    for step, checkpoint in harness.curve_checkpoints(out, budget.curve_every * spe, total).items():
        if step > first:
            epoch = round(step / spe, 2)
            points[epoch] = evaluate(spec, checkpoint, budget, peer)
            print(f"    {peer} {out.name} after {epoch} epochs: {points[epoch][spec.metrics.key]:.2f} "
                  f"{spec.metrics.key}", flush=True)
    return points


def run_dir(spec: Spec, peer: str, seed: int, work: Path) -> Path:
    return work / f"{trained_as(spec, peer)}_seed{seed}"


def train_peer(spec: Spec, peer: str, seed: int, data: Path, out: Path, budget: Budget, spe: int
               ) -> harness.TrainResult:
    tokenizer_steps, total = steps(spec, peer, budget, spe)
    print(f"... {peer} seed {seed}: {budget.epochs} epochs, {total} steps", flush=True)
    return harness.train(peer_args(spec, trained_as(spec, peer), tokenizer_steps), data, out, total,
                         budget.batch_size, seed,
                         save_freq=harness.save_freq(budget.save_every, budget.curve_every, spe),
                         num_workers=budget.num_workers)


def shots(spec: Spec, budget: Budget, seed: int, work_dir: Path) -> Path:
    """Fine-tuning seed `seed`'s demonstrations of the held-out tasks (recorded once, kept in the work dir)."""
    recipe = {**spec.transfer.recipe, "seed": Transfer.shot_seed(seed), "episodes_per_task": budget.shots,
              "episode_length": spec.episode_length}
    return harness.record(recipe, work_dir / f"{spec.name}_{budget.shots}shots_seed{seed}",
                          workers=budget.record_workers)[0]


def run_peer(spec: Spec, peer: str, seed: int, data: Path, work: Path, budget: Budget, spe: int,
             shot_data: Path | None = None) -> dict:
    """One seed of a peer: trained (a transfer spec: its pretraining, seed 0, shared by its seeds, then fine-tuned
    on the seed's `shot_data`) and evaluated at its curve checkpoints."""
    out = run_dir(spec, peer, seed, work)
    if spec.transfer is None:
        trained = train_peer(spec, peer, seed, data, out, budget, spe)
        return {"train": vars(trained), **evaluated(spec, peer, out, budget, spe)}
    pretrained = train_peer(spec, peer, 0, data, work / f"{trained_as(spec, peer)}_pretrained", budget, spe)
    shot_spe = harness.steps_per_epoch(shot_data, budget.batch_size)
    total = budget.finetune_epochs * shot_spe
    print(f"... {peer} seed {seed}: {budget.shots}-shot fine-tuning, {budget.finetune_epochs} epochs, {total} steps",
          flush=True)
    flags = spec.transfer.flags.get(base_peer(spec, peer), ())
    tuned = harness.train([f"--policy.path={pretrained.checkpoint}", *flags], shot_data, out, total,
                          budget.batch_size, seed, save_freq=harness.save_freq(0, budget.curve_every, shot_spe),
                          num_workers=budget.num_workers, resume_every=budget.finetune_save_every * shot_spe or None)
    return {"pretrain": vars(pretrained), "train": vars(tuned), **evaluated(spec, peer, out, budget, shot_spe)}


def evaluated(spec: Spec, peer: str, out: Path, budget: Budget, spe: int) -> dict:
    points = curve(spec, peer, out, budget, spe)
    return {"metrics": points[max(points)], "curve": points}


def targets(spec: Spec, summary: dict) -> list[list[object]]:
    key, rows = spec.metrics.key, []

    def met(ok: bool) -> str:
        return "yes" if ok else "**no**"

    if spec.target is not None and spec.target_peer in summary:
        reached = summary[spec.target_peer][key]
        rows.append([f"{spec.target_peer} >= {spec.target:g} {spec.metrics.unit()}", f"{reached:.2f}",
                     met(reached >= spec.target)])
    vqbet = summary.get("quest_vqbet")
    if vqbet and "quest" in summary:
        bar = vqbet[key] - (vqbet[f"{key}_std"] or 0.0)
        rows.append(["quest >= quest_vqbet - 1 std", f"{summary['quest'][key]:.2f} vs {bar:.2f}",
                     met(summary["quest"][key] >= bar)])
    theirs = [summary[p][key] for p in summary if base_peer(spec, p) not in OURS]
    if theirs:
        for ours in (p for p in OURS if p in summary):
            rows.append([f"{ours} >= best LeRobot peer + {spec.margin:g}",
                         f"{summary[ours][key]:.2f} vs {max(theirs):.2f}",
                         met(summary[ours][key] >= max(theirs) + spec.margin)])
    return rows


def markdown(spec: Spec, meta: dict, budget: Budget, demos: dict, results: dict, summary: dict) -> str:
    metrics = spec.metrics
    per_task = metrics.counted
    lines = [f"# {spec.title}", "", harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: {budget.demos} scripted-expert demonstrations{per_task} "
             f"({meta['frames']} frames; "
             f"{meta['expert']}), {budget.epochs} epochs for every peer at batch {budget.batch_size} "
             f"({budget.tokenizer_epochs} of them on the tokenizer for {', '.join(TWO_STAGE)}), lerobot-train seeds "
             f"{', '.join(map(str, meta['trained_seeds']))} of the mode's {budget.seeds}; each checkpoint evaluated by "
             f"LeRobot's evaluator on {budget.episodes} episodes{per_task} of "
             f"{budget.eval_length or spec.episode_length} steps (seeds {EVAL_SEED}+). {metrics.describe()} "
             f"Mean ± std over seeds. {spec.notes}", ""]
    if spec.transfer is not None:
        pretraining = ", ".join(f"{peer} {next(iter(runs.values()))['pretrain']['wall_s'] / 60:.0f} min"
                                for peer, runs in results.items())
        flags = "; ".join(f"{peer} `{' '.join(f)}`" for peer, f in spec.transfer.flags.items()) or "none"
        lines += [f"Transfer: each peer is pretrained once as above (lerobot-train seed 0; {pretraining}; not "
                  f"evaluated, the held-out tasks are not in it), then for each seed fine-tuned from that checkpoint "
                  f"(`--policy.path`) on {budget.shots} demonstrations{per_task} of the held-out tasks recorded for "
                  f"the seed, {budget.finetune_epochs} epochs (fine-tuning flags: {flags}; the others as LeRobot "
                  f"fine-tunes). The evaluation, the train minutes and the demonstrations' line are the fine-tuning's "
                  f"(seed {meta['trained_seeds'][0]}'s shots).", ""]
    left_out = [peer for peer in spec.peers if peer not in results]
    if left_out:
        lines += [f"Not run in this call: {', '.join(left_out)}.", ""]
    for peer in results:
        if peer in spec.ablations:
            base, flags = spec.ablations[peer]
            lines += [f"`{peer}`: {base} with `{' '.join(flags)}`.", ""]
        elif peer in spec.inference_ablations:
            lines += [f"`{peer}`: {trained_as(spec, peer)}'s checkpoints evaluated with "
                      f"`{inference_flags(spec, peer)}` (its training, not another).", ""]
    rows = [["demonstrations", *metrics.cells(demos), None, None]] if metrics.key in demos else []
    for peer, agg in summary.items():
        runs = results[peer].values()
        losses = [r["train"]["final_loss"] for r in runs if r["train"]["final_loss"] is not None]  # none: too short to log
        rows.append([peer, *metrics.cells(agg), statistics.mean(losses) if losses else None,
                     statistics.mean(r["train"]["wall_s"] for r in runs) / 60])
    lines += harness.md_table(["", *metrics.columns(), "final loss", "train min (mean)"], rows)
    lines += ["", metrics.demonstrations_line(demos, budget)]
    per_seed = "; ".join(f"{peer} " + ", ".join(f"{r['metrics'][metrics.key]:.2f}" for r in runs.values())
                         for peer, runs in results.items())
    lines += ["", f"Per seed ({metrics.key} at the last checkpoint): {per_seed}.", "",
              f"{spec.paper_source}: " + ", ".join(f"{k} {v}" for k, v in spec.paper.items()) + ".", "",
              f"## Curves ({metrics.key}, mean over seeds)", ""]

    def mean_at(runs: dict, epoch: float) -> float | None:
        values = [r["curve"][epoch][metrics.key] for r in runs.values() if epoch in r["curve"]]
        return statistics.mean(values) if values else None

    epochs = sorted({e for runs in results.values() for r in runs.values() for e in r["curve"]})
    lines += harness.md_table(["epochs", *results], [[e, *(mean_at(runs, e) for runs in results.values())]
                                                     for e in epochs])
    checked = targets(spec, summary)
    lines += ["", "## Targets", "", *(harness.md_table(["target", "measured", "met"], checked) if checked else
                                      ["None can be checked: each needs a peer this call did not run."]), ""]
    return "\n".join(lines)


def plot(spec: Spec, demos: dict, results: dict, summary: dict, path: Path) -> None:
    """`<path>.png`: the metrics' own bars per peer; `<path>_curve.png`: the headline number against epochs per
    run."""
    plt = pyplot("the benchmark's plots")
    spec.metrics.plot_bars(plt, demos, summary, path.with_name(f"{path.name}.png"))
    key = spec.metrics.key
    fig, ax = plt.subplots(figsize=(6, 4))
    for peer, runs in results.items():
        for seed, run in runs.items():
            points = sorted((e, m[key]) for e, m in run["curve"].items())
            ax.plot(*zip(*points), marker="o", label=f"{peer} seed {seed}")
    if key in demos:
        ax.axhline(demos[key], linestyle="--", color="grey", label="demonstrations")
    ax.set_xlabel("epochs")
    ax.set_ylabel(spec.metrics.unit())
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path.with_name(f"{path.name}_curve.png"), dpi=120)
    plt.close(fig)


def results_name(spec: Spec, mode: str, peers: list[str]) -> str:
    """The results file stem: the spec's (and a mode's other than the first); a call of ablations alone writes
    beside it, so that it never replaces the peers' table."""
    name = spec.name if mode == next(iter(spec.modes)) else f"{spec.name}_{mode}"
    return name if any(peer in spec.peers for peer in peers) else "_".join([name, *peers])


def main(specs: dict[str, Spec], doc: str) -> None:
    modes = {name: mode for spec in specs.values() for name, mode in spec.modes.items()}  # --<mode> flags
    parser = harness.mode_parser(doc, modes)
    parser.add_argument("--setting", choices=list(specs), default=next(iter(specs)))
    parser.add_argument("--peers", nargs="+", help="a part of the benchmark (default: every peer)")
    parser.add_argument("--only-seeds", nargs="+", type=int, help="train these seeds only (default: all)")
    parser.add_argument("--work-dir", type=Path, required=True,
                        help="where the recording, runs and evaluations are kept (and reused by a later call)")
    parser.add_argument("--evaluate-saved", action="store_true",
                        help="train nothing: evaluate the curve checkpoints saved so far by runs in --work-dir")
    parser.add_argument("--record-only", action="store_true", help="record the demonstrations and stop")
    args = parser.parse_args()
    spec = specs[args.setting]
    if args.mode not in spec.modes:
        raise SystemExit(f"--{args.mode}: {spec.name} has the modes {[f'--{name}' for name in spec.modes]}")
    budget = harness.resolve_mode(args, spec.modes)
    peers = args.peers or list(spec.peers)
    known = [*spec.peers, *spec.ablations, *spec.inference_ablations]
    unknown = [p for p in peers if p not in known]
    if unknown:
        raise SystemExit(f"--peers: {unknown} are not peers of {spec.name} ({list(spec.peers)}) nor its "
                         f"ablations ({[*spec.ablations, *spec.inference_ablations]})")
    seeds = args.only_seeds if args.only_seeds is not None else list(range(budget.seeds))
    if spec.transfer is not None and not (budget.shots and budget.finetune_epochs):
        raise SystemExit(f"{spec.name} fine-tunes on its held-out tasks: --shots and --finetune-epochs must be > 0")
    recipe = {**spec.recipe, "episodes_per_task": budget.demos, "episode_length": spec.episode_length}
    data, expert = harness.record(recipe,
                                  args.work_dir / f"{spec.name}_{budget.demos}demos", workers=budget.record_workers)
    print(f"... recorded {data} ({expert})", flush=True)
    shot_data = {seed: shots(spec, budget, seed, args.work_dir) for seed in (seeds if spec.transfer else ())}
    if args.record_only:
        return
    spe = harness.steps_per_epoch(data, budget.batch_size)
    # The demonstrations shown beside the peers: what the evaluated policies were last trained on.
    demos = spec.metrics.of_demonstrations(shot_data[seeds[0]] if shot_data else data)
    work = args.work_dir / f"{spec.name}_{args.mode}"
    results: dict[str, dict[int, dict]] = {}
    for peer in peers:
        for seed in seeds:
            if args.evaluate_saved:
                out = run_dir(spec, peer, seed, work)
                if (out / "checkpoints" / "last").is_dir():
                    curve(spec, peer, out, budget,
                          harness.steps_per_epoch(shot_data[seed], budget.batch_size) if shot_data else spe)
                continue
            results.setdefault(peer, {})[seed] = run_peer(spec, peer, seed, data, work, budget, spe,
                                                          shot_data.get(seed))
    if args.evaluate_saved:
        return
    summary = {peer: spec.metrics.aggregate(runs) for peer, runs in results.items()}
    meta = harness.machine_info(mode=args.mode, spec=spec.name, recipe=recipe, eval_seed=EVAL_SEED,
                                frames=harness.dataset_frames(data), expert=expert, peers=peers, trained_seeds=seeds,
                                **dataclasses.asdict(budget))
    name = results_name(spec, args.mode, peers)
    harness.write_results(args.results_dir, name, meta, {"demonstrations": demos, "summary": summary,
                                                         "results": results},
                          markdown(spec, meta, budget, demos, results, summary))
    plot(spec, demos, results, summary, args.results_dir / name)
