"""Tokenizer benchmark: held-out reconstruction error and codebook usage, FSQ vs residual VQ.

Every tokenizer is trained with `lerobot_quest.tokenizers.training.train_tokenizer` (what
`lerobot-quest-tokenizer train` runs) on the same MetaWorld scripted demonstrations, with the same steps,
batch size and held-out episodes. The first four share QueST's chunk of 32 actions and a vocabulary of about
1000 codes; the last two repeat VQ-BeT's own setting (chunk 5, 2 layers of 16 codes) with and without our
dead-code remedies (k-means initialisation + revival).

    .venv/bin/python benchmarks/tokenizer_quality.py          # quick mode (a few minutes)
    .venv/bin/python benchmarks/tokenizer_quality.py --full   # paper-sized FSQ, more data and steps

Writes benchmarks/results/tokenizer_quality.{md,json,png}.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import harness
from lerobot.configs.default import DatasetConfig

from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.extras import pyplot
from lerobot_quest.tokenizers.base import ActionTokenizerConfig
from lerobot_quest.tokenizers.fsq import FSQTokenizerConfig
from lerobot_quest.tokenizers.residual_vq import ResidualVQTokenizerConfig
from lerobot_quest.tokenizers.training import TrainTokenizerConfig, train_tokenizer

SEED = 0
TASKS = ("button-press-v3", "reach-v3", "door-open-v3", "drawer-close-v3", "plate-slide-v3")


@dataclass(frozen=True)
class Mode:
    demos: int
    steps: int
    batch_size: int
    fsq_width: int  # hidden width of the FSQ autoencoder (paper: 256)
    fsq_layers: tuple[int, int]  # encoder, decoder transformer layers (paper: 2, 4)


MODES = {"quick": Mode(demos=20, steps=1500, batch_size=128, fsq_width=64, fsq_layers=(1, 2)),
         "full": Mode(demos=100, steps=10000, batch_size=256, fsq_width=256, fsq_layers=(2, 4))}


def tokenizers(mode: Mode) -> dict[str, ActionTokenizerConfig]:
    encoder_layers, decoder_layers = mode.fsq_layers
    vqbet = dict(chunk_size=5, num_quantizers=2, codebook_size=16)
    fsq = dict(chunk_size=32, downsample_factor=4, fsq_levels=[8, 5, 5, 5], hidden_dim=mode.fsq_width,
               encoder_layers=encoder_layers, decoder_layers=decoder_layers)
    return {
        "fsq [8,5,5,5], 8 tokens": FSQTokenizerConfig(**fsq),
        # QueST replanning after 8 of 32 actions then needs only the first 2 codes (docs/benchmarks/speed.md).
        "fsq [8,5,5,5], 8 tokens, block-causal decoder": FSQTokenizerConfig(**fsq,
                                                                             decoder_cross_attention="block_causal"),
        "rvq 1x1024, blocks of 4, 8 tokens": ResidualVQTokenizerConfig(chunk_size=32, block_size=4,
                                                                      num_quantizers=1, codebook_size=1024),
        "rvq 2x32, whole chunk, 2 tokens": ResidualVQTokenizerConfig(chunk_size=32, num_quantizers=2,
                                                                    codebook_size=32),
        "rvq 2x16 chunk 5 (VQ-BeT), remedies": ResidualVQTokenizerConfig(**vqbet),
        "rvq 2x16 chunk 5 (VQ-BeT), authors' (no k-means, no revival)":
            ResidualVQTokenizerConfig(**vqbet, kmeans_init=False, dead_code_threshold=0.0),
    }


def markdown(meta: dict, mode: Mode, rows: dict[str, dict]) -> str:
    lines = ["# Tokenizers: held-out reconstruction and codebook usage", "", harness.meta_line(meta), "",
             f"Mode `{meta['mode']}`: MetaWorld scripted demonstrations ({len(meta['tasks'])} tasks x {mode.demos}), "
             f"{mode.steps} steps at batch {mode.batch_size}, 10 % of the episodes held out; actions MIN_MAX "
             f"normalised to [-1, 1] inside each tokenizer. FSQ width {mode.fsq_width}, "
             f"{mode.fsq_layers[0]} encoder / {mode.fsq_layers[1]} decoder layers.", ""]
    table = [[name, r["tokens_per_chunk"], r["codebook_size"], r["recon_l1"], r["recon_l1_raw"],
              100 * r["codebook_usage"], r["train_s"]] for name, r in rows.items()]
    lines += harness.md_table(["tokenizer", "tokens / chunk", "codes", "held-out L1 (normalised)",
                               "held-out L1 (action units)", "codebook usage (%)", "train time (s)"], table)
    return "\n".join(lines) + "\n"


def plot(rows: dict[str, dict], path: Path) -> None:
    plt = pyplot("the benchmark's plots")

    fig, (recon_ax, usage_ax) = plt.subplots(1, 2, figsize=(12, 4.5))
    names = [name.replace(", ", "\n", 1) for name in rows]
    recon_ax.bar(range(len(rows)), [r["recon_l1"] for r in rows.values()])
    recon_ax.set_title("held-out reconstruction L1 (normalised)")
    usage_ax.bar(range(len(rows)), [100 * r["codebook_usage"] for r in rows.values()])
    usage_ax.set_title("codebook usage (%)")
    usage_ax.set_ylim(0, 100)
    for ax in (recon_ax, usage_ax):
        ax.set_xticks(range(len(rows)), names, fontsize=7, rotation=20)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    args = parser.parse_args()
    mode = harness.resolve_mode(args, MODES)
    meta = harness.machine_info(mode=args.mode, seed=SEED, tasks=args.tasks, **vars(mode))
    work = Path(tempfile.mkdtemp(prefix="bench_tokenizers_"))
    try:
        data = work / "mw_tokenizers"
        generate(GenerateConfig(tasks=list(args.tasks), episodes_per_task=mode.demos, root=data,
                                repo_id="local/mw_tokenizers", seed=SEED))
        rows = {}
        for i, (name, config) in enumerate(tokenizers(mode).items()):
            print(f"... {name}", flush=True)
            start = time.perf_counter()
            tokenizer, metrics = train_tokenizer(TrainTokenizerConfig(
                dataset=DatasetConfig(repo_id="local/mw_tokenizers", root=str(data)), tokenizer=config,
                output_dir=work / f"tokenizer_{i}", steps=mode.steps, batch_size=mode.batch_size, lr=1e-3 if
                config.type == "rvq" else 1e-4, val_fraction=0.1, log_freq=max(mode.steps // 5, 1),
                val_freq=mode.steps, save_freq=mode.steps, seed=SEED))
            rows[name] = {**metrics, "train_s": time.perf_counter() - start, "type": config.type,
                          "tokens_per_chunk": tokenizer.tokens_per_chunk, "codebook_size": tokenizer.codebook_size}
        harness.write_results(args.results_dir, "tokenizer_quality", meta, {"rows": rows}, markdown(meta, mode, rows))
        plot(rows, args.results_dir / "tokenizer_quality.png")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
