"""quest_vqbet against LeRobot's built-in vqbet: same data, same step budget, one run.

LeRobot's `vqbet` needs exactly one camera (and reads `observation.state`, ignoring any environment state), so
both policies get the same inputs: MetaWorld scripted demonstrations with a 96x96 `corner2` camera and the
hand/gripper state (the 39-d MetaWorld state is removed from the dataset with LeRobot's own `remove_feature`).
Both train with `lerobot-train` at their default sizes, for the same steps at the same batch size, each spending
the same number of those steps on its residual-VQ tokenizer, and are evaluated on the same seeded episodes.
Measured: update time (from the training log), `select_action` latency (batch 1, real dataset observations),
final training losses (each policy's own loss; their weightings differ, so compare trends, not values),
codebook usage on the dataset's action chunks, and success.

    .venv/bin/python benchmarks/vqbet_comparison.py          # quick mode
    .venv/bin/python benchmarks/vqbet_comparison.py --full

Writes benchmarks/results/vqbet_comparison.{md,json,png}.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import harness
import torch

from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.envs.metaworld import MetaWorldStateEnvConfig
from lerobot_quest.extras import pyplot

SEED = 0
EVAL_SEED = 1000
IMAGE_SIZE = 96
LATENCY_CALLS = 60


@dataclass(frozen=True)
class Mode:
    tasks: tuple[str, ...]
    demos: int
    steps: int
    tokenizer_steps: int
    batch_size: int
    episodes: int
    episode_length: int


MODES = {
    "quick": Mode(tasks=("button-press-v3", "reach-v3"), demos=15, steps=400, tokenizer_steps=150, batch_size=16,
                  episodes=10, episode_length=150),
    "full": Mode(tasks=("button-press-v3", "reach-v3", "door-open-v3", "drawer-close-v3", "plate-slide-v3"),
                 demos=50, steps=20000, tokenizer_steps=5000, batch_size=64, episodes=50, episode_length=200),
}


def record(mode: Mode, work: Path):
    """Pixel demonstrations with the 39-d state removed, so both policies see the same inputs."""
    from lerobot.datasets.dataset_tools import remove_feature

    full = generate(GenerateConfig(tasks=list(mode.tasks), episodes_per_task=mode.demos, root=work / "mw_pixels_full",
                                   repo_id="local/mw_pixels_full", seed=SEED, obs_type="pixels_state",
                                   image_size=IMAGE_SIZE))
    return remove_feature(full, "observation.environment_state", output_dir=work / "mw_pixels",
                          repo_id="local/mw_pixels")


def action_chunks(dataset, chunk: int) -> torch.Tensor:
    """Every window of `chunk` consecutive raw actions inside one episode, (N, chunk, A)."""
    columns = dataset.hf_dataset.with_format("torch")[:]
    actions, episodes = columns["action"], columns["episode_index"]
    starts = [i for i in range(len(actions) - chunk + 1) if episodes[i] == episodes[i + chunk - 1]]
    return torch.stack([actions[i: i + chunk] for i in starts])


@torch.no_grad()
def codebook_usage(name: str, policy, dataset) -> dict[str, float]:
    """Fraction of each residual layer's codes that the dataset's action chunks use, and distinct code tuples."""
    if name == "quest_vqbet":
        tokenizer = policy.tokenizer
        layers = len(set(tokenizer.token_layers))  # flat codes are block-major, layer-minor
        codes = tokenizer.encode(action_chunks(dataset, tokenizer.chunk_size)).reshape(-1, layers)
        size = tokenizer.codebook_size
    else:  # LeRobot's VQ-VAE sees MIN_MAX-normalised actions (its ACTION normalisation mode)
        stats = dataset.meta.stats["action"]
        low, high = (torch.as_tensor(stats[k], dtype=torch.float32) for k in ("min", "max"))
        chunks = 2 * (action_chunks(dataset, policy.config.action_chunk_size) - low) / (high - low).clamp_min(1e-8) - 1
        vqvae = policy.vqbet.action_head.vqvae_model
        codes = vqvae.get_code(chunks)[1].reshape(-1, vqvae.vqvae_num_layers)
        size = policy.config.vqvae_n_embed
    usage = {f"layer {i + 1}": torch.unique(codes[:, i]).numel() / size for i in range(codes.shape[1])}
    usage["distinct tuples"] = float(torch.unique(codes, dim=0).shape[0])
    return usage


def select_action_latency(name: str, checkpoint: Path, dataset) -> tuple[harness.Latency, dict]:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.pretrained_path, config.device = checkpoint, "cpu"
    policy = make_policy(config, ds_meta=dataset.meta)
    preprocessor, _ = make_pre_post_processors(config, pretrained_path=checkpoint,
                                               preprocessor_overrides={"device_processor": {"device": "cpu"}})
    keys = [k for k in dataset.features if k.startswith("observation.")]
    observations = []
    for i in range(LATENCY_CALLS):
        frame = dataset[i % len(dataset)]
        obs = {k: frame[k].unsqueeze(0) for k in keys}
        observations.append(preprocessor({**obs, "task": [frame["task"]]}))
    torch.manual_seed(SEED)
    latency = harness.time_select_action(policy, observations)
    return latency, codebook_usage(name, policy, dataset)


def markdown(meta: dict, mode: Mode, results: dict) -> str:
    peers = list(results)
    lines = ["# quest_vqbet vs LeRobot vqbet (same data, same budget)", "", harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: MetaWorld {', '.join(mode.tasks)} x {mode.demos} scripted demonstrations, "
             f"{IMAGE_SIZE}x{IMAGE_SIZE} corner2 camera + hand/gripper state; {mode.steps} lerobot-train steps at "
             f"batch {mode.batch_size}, the first {mode.tokenizer_steps} on the residual VQ-VAE; default sizes of "
             f"each policy; {mode.episodes} seeded episodes per task. Update and latency times come from this "
             "run and are only as good as the machine was idle (see docs/benchmarks/speed.md for the dedicated "
             "speed run).", ""]

    def row(label, fn):
        return [label, *(fn(results[p]) for p in peers)]

    usage_keys = list(next(iter(results.values()))["codebook_usage"])
    rows = [row("median update time (s, from the log)", lambda r: r["train"]["update_s"]),
            row("train wall time (min)", lambda r: r["train"]["wall_s"] / 60),
            row("final training loss", lambda r: r["train"]["final_loss"]),
            row("select_action mean (ms)", lambda r: r["latency"]["mean_ms"]),
            row("select_action p95 (ms)", lambda r: r["latency"]["p95_ms"]),
            *(row(f"codebook usage, {k}" + (" (%)" if k.startswith("layer") else ""),
                  lambda r, k=k: r["codebook_usage"][k] * (100 if k.startswith("layer") else 1)) for k in usage_keys),
            *(row(f"success, {task} (%)", lambda r, t=task: r["success"][t]) for task in mode.tasks),
            row("**success, overall (%)**", lambda r: sum(r["success"].values()) / len(r["success"]))]
    lines += harness.md_table(["measure", *peers], rows)
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    plt = pyplot("the benchmark's plots")

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    peers = list(results)
    panels = [("select_action p95 (ms)", [results[p]["latency"]["p95_ms"] for p in peers]),
              ("codebook usage, layer 1 (%)", [100 * results[p]["codebook_usage"]["layer 1"] for p in peers]),
              ("success, overall (%)", [sum(results[p]["success"].values()) / len(results[p]["success"])
                                        for p in peers])]
    for ax, (title, values) in zip(axes, panels):
        ax.bar(peers, values, color=["tab:blue", "tab:orange"][: len(peers)])
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--tasks", nargs="+", help="MetaWorld tasks (overrides the mode's)")
    parser.add_argument("--peers", nargs="+", choices=("quest_vqbet", "vqbet"), default=["quest_vqbet", "vqbet"])
    args = parser.parse_args()
    mode = harness.resolve_mode(args, MODES, tasks=args.tasks and tuple(args.tasks))
    meta = harness.machine_info(mode=args.mode, seed=SEED, eval_seed=EVAL_SEED, image_size=IMAGE_SIZE, **vars(mode))
    work = Path(tempfile.mkdtemp(prefix="bench_vqbet_"))
    try:
        dataset = record(mode, work)
        env = MetaWorldStateEnvConfig(task=",".join(mode.tasks), obs_type="pixels_state", image_size=IMAGE_SIZE,
                                      episode_length=mode.episode_length)
        results = {}
        for peer in args.peers:
            print(f"... {peer}", flush=True)
            trained = harness.train(harness.peer_args(peer, mode.tokenizer_steps), Path(dataset.root), work / peer,
                                    mode.steps, mode.batch_size, SEED, log_freq=max(mode.steps // 20, 1))
            latency, usage = select_action_latency(peer, trained.checkpoint, dataset)
            info = harness.evaluate(trained.checkpoint, env, mode.episodes, batch_size=min(mode.episodes, 5),
                                    seed=EVAL_SEED)
            results[peer] = {"train": vars(trained), "latency": vars(latency), "codebook_usage": usage,
                             "success": harness.success_per_task(info, list(mode.tasks))}
        harness.write_results(args.results_dir, "vqbet_comparison", meta, {"results": results},
                              markdown(meta, mode, results))
        plot(results, args.results_dir / "vqbet_comparison.png")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
