"""Multimodality benchmark on the four-goal maze: goals reached and the diversity of the order they are reached in.

The maze expert (`lerobot-quest-generate --env=maze`) visits the four corners in a uniformly random order, so a
policy that captures the demonstrations' modes reaches all four corners and spreads its episodes over many
orders (VQ-BeT paper §4.3, Table 9: p_k = fraction of episodes reaching at least k goals, and the entropy of
the goal order). quest, quest_vqbet and LeRobot's diffusion train on the same demonstrations (state inputs:
position/velocity + which goals are already reached) with the same steps and batch size; LeRobot's vqbet needs
exactly one camera and is not run on these state inputs. Goal orders are read off the `environment_state`
flags that LeRobot's evaluator returns for every step, for the demonstrations from the dataset itself.

    .venv/bin/python benchmarks/multimodal.py          # quick mode
    .venv/bin/python benchmarks/multimodal.py --full

Writes benchmarks/results/multimodal.{md,json,png}.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import harness
import torch

from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.envs.maze import MAZE_GOALS, MazeEnvConfig
from lerobot_quest.envs.multigoal import goal_order_entropy, orders_from_flags, reach_fractions
from lerobot_quest.extras import pyplot

SEED = 0
EVAL_SEED = 1000
N_GOALS = len(MAZE_GOALS)
ENV_STATE = "observation.environment_state"
PEERS = ("quest", "quest_vqbet", "diffusion")
TARGETS = {"margin": 10.0, "entropy_tolerance": 0.05}


@dataclass(frozen=True)
class Mode:
    demos: int
    steps: int
    tokenizer_steps: int
    batch_size: int
    episodes: int
    episode_length: int
    diffusion_args: tuple[str, ...] = ()


MODES = {
    "quick": Mode(demos=200, steps=1500, tokenizer_steps=500, batch_size=32, episodes=50, episode_length=100,
                  diffusion_args=harness.DIFFUSION_CPU_ARGS),
    "full": Mode(demos=1000, steps=20000, tokenizer_steps=5000, batch_size=256, episodes=200, episode_length=100),
}


def summary(orders: list[list[int]]) -> dict:
    return {"episodes": len(orders), "p": reach_fractions(orders, N_GOALS),
            "entropy_bits": goal_order_entropy(orders), "p4_entropy_bits": goal_order_entropy(orders, N_GOALS),
            "distinct_orders": len({tuple(o) for o in orders if len(o) == N_GOALS})}


def demonstration_orders(dataset_root: Path) -> list[list[int]]:
    """The demonstrations' goal orders; the generator keeps only episodes that reached all four goals."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root).hf_dataset.with_format("torch")[:]
    n_episodes = len(torch.unique(data["episode_index"]))
    return orders_from_flags(data[ENV_STATE].numpy(), data["episode_index"].numpy(), [N_GOALS] * n_episodes)


def markdown(meta: dict, mode: Mode, demos: dict, results: dict) -> str:
    columns = ["", "demonstrations", *results]
    everything = {"demonstrations": demos, **{p: r["metrics"] for p, r in results.items()}}

    def row(label, fn):
        return [label, *(fn(v) for v in everything.values())]

    rows = [*(row(f"p{k + 1}: reached >= {k + 1} goals (%)", lambda v, k=k: 100 * v["p"][k]) for k in range(N_GOALS)),
            row("goal-order entropy (bits)", lambda v: v["entropy_bits"]),
            row("p4 entropy: orders of the episodes reaching all 4 (bits)", lambda v: v["p4_entropy_bits"]),
            row("distinct complete orders (of 24)", lambda v: v["distinct_orders"]),
            ["final training loss", "–", *(r["train"]["final_loss"] for r in results.values())],
            ["train wall time (min)", "–", *(r["train"]["wall_s"] / 60 for r in results.values())]]
    lines = ["# Multimodality: four-goal maze", "", harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: {mode.demos} expert demonstrations (a uniformly random corner order each), "
             f"{mode.steps} lerobot-train steps at batch {mode.batch_size} per peer (quest/quest_vqbet: "
             f"{mode.tokenizer_steps} of them on the tokenizer), {mode.episodes} seeded evaluation episodes of at "
             f"most {mode.episode_length} steps. Uniform over all 24 orders would be log2(24) = 4.585 bits. LeRobot "
             "vqbet: not run (needs exactly one camera).", ""]
    lines += harness.md_table(columns, rows)
    lines += ["", "## Targets", ""]
    lines += harness.md_table(["target", "measured", "met"], targets(demos, results))
    lines += ["", "For reference, VQ-BeT paper Table 9 (multimodal Ant, 4 goals, unconditional): VQ-BeT p4 0.70 and "
              "p4-entropy 4.20 bits, DiffusionPolicy-C 0.62 / 4.18, BeT 0.36 / 3.55.", ""]
    return "\n".join(lines)


def targets(demos: dict, results: dict) -> list[list[object]]:
    rows = []
    peers = [p for p in results if not p.startswith("quest")]
    best = max((100 * results[p]["metrics"]["p"][-1] for p in peers), default=None)
    for ours in (p for p in results if p.startswith("quest")):
        metrics = results[ours]["metrics"]
        success = 100 * metrics["p"][-1]
        if best is not None:
            rows.append([f"{ours} all-4 success >= best LeRobot peer + {TARGETS['margin']:.0f} points",
                         f"{success:.1f} vs {best:.1f}", "yes" if success >= best + TARGETS["margin"] else "**no**"])
        # VQ-BeT's p4-entropy: the orders of the episodes that reached every goal (all demonstrations do).
        gap = abs(metrics["p4_entropy_bits"] - demos["p4_entropy_bits"]) / demos["p4_entropy_bits"]
        rows.append([f"{ours} p4 goal-order entropy within 5 % of the demonstrations'",
                     f"{metrics['p4_entropy_bits']:.2f} vs {demos['p4_entropy_bits']:.2f} bits ({100 * gap:.0f} % off)",
                     "yes" if gap <= TARGETS["entropy_tolerance"] else "**no**"])
    return rows


def plot(demos: dict, results: dict, path: Path) -> None:
    plt = pyplot("the benchmark's plots")

    everything = {"demonstrations": demos, **{p: r["metrics"] for p, r in results.items()}}
    fig, (p_ax, h_ax) = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / len(everything)
    for i, (name, metrics) in enumerate(everything.items()):
        p_ax.bar([k + (i - (len(everything) - 1) / 2) * width for k in range(N_GOALS)],
                 [100 * p for p in metrics["p"]], width, label=name)
    p_ax.set_xticks(range(N_GOALS), [f"p{k + 1}" for k in range(N_GOALS)])
    p_ax.set_ylabel("episodes (%)")
    p_ax.set_title("reached at least k goals")
    p_ax.legend(fontsize=8)
    h_ax.bar(list(everything), [m["entropy_bits"] for m in everything.values()])
    h_ax.axhline(4.585, linestyle="--", color="grey")
    h_ax.set_title("goal-order entropy (bits)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--peers", nargs="+", choices=PEERS, default=list(PEERS))
    args = parser.parse_args()
    mode = harness.resolve_mode(args, MODES)
    meta = harness.machine_info(mode=args.mode, seed=SEED, eval_seed=EVAL_SEED, **vars(mode))
    work = Path(tempfile.mkdtemp(prefix="bench_maze_"))
    try:
        data = work / "maze"
        generate(GenerateConfig(env="maze", episodes_per_task=mode.demos, root=data, repo_id="local/maze", seed=SEED))
        demos = summary(demonstration_orders(data))
        env = MazeEnvConfig(episode_length=mode.episode_length)
        results = {}
        for peer in args.peers:
            print(f"... {peer}", flush=True)
            policy_args = harness.peer_args(peer, mode.tokenizer_steps, diffusion_args=mode.diffusion_args)
            trained = harness.train(policy_args, data, work / peer, mode.steps, mode.batch_size, SEED)
            info = harness.evaluate(trained.checkpoint, env, mode.episodes, batch_size=min(mode.episodes, 10),
                                    seed=EVAL_SEED, episode_data=True)
            episodes = info["episodes"]
            orders = orders_from_flags(episodes[ENV_STATE].numpy(), episodes["episode_index"].numpy(),
                                       [round(ep["sum_reward"]) for ep in info["per_episode"]])
            results[peer] = {"train": vars(trained), "metrics": summary(orders), "orders": orders}
        harness.write_results(args.results_dir, "multimodal", meta, {"demonstrations": demos, "results": results},
                              markdown(meta, mode, demos, results))
        plot(demos, results, args.results_dir / "multimodal.png")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
