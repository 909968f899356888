"""PNG plots of a trained tokenizer on a dataset (`lerobot-quest-tokenizer plot`): codebook usage,
reconstructions against ground truth, and a t-SNE of skill tokens coloured by task and by time (QueST Fig. 5)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_quest.data.action_chunks import ActionChunks
from lerobot_quest.extras import pyplot, require
from lerobot_quest.tokenizers.base import ActionTokenizer


@dataclass
class PlotTokenizerConfig:
    # Folder or Hub id of the tokenizer.
    tokenizer_path: str
    dataset: DatasetConfig
    output_dir: Path = Path("outputs/tokenizer_plots")
    # Chunks drawn against their reconstruction.
    n_reconstructions: int = 4
    # Chunks (evenly spaced over the dataset) whose tokens enter the t-SNE.
    max_tsne_chunks: int = 300
    seed: int = 0


def action_names(dataset: LeRobotDataset) -> list[str]:
    """The dataset's names of the action dimensions (e.g. `dx`), or `action[i]` where it names none: LeRobot
    stores a list, or a dict holding one list."""
    dims = dataset.features["action"]["shape"][0]
    names = dataset.features["action"].get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list | tuple) and len(names) == dims:
        return [str(name) for name in names]
    return [f"action[{d}]" for d in range(dims)]


def task_names(dataset: LeRobotDataset) -> dict[int, str]:
    """The dataset's task strings by task index (what the plots label the tasks with)."""
    return {int(index): str(task) for task, index in dataset.meta.tasks["task_index"].items()}


def plot_tokenizer(cfg: PlotTokenizerConfig) -> list[Path]:
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    written = [_save(figure, cfg.output_dir / f"{name}.png") for name, figure in tokenizer_figures(cfg).items()]
    logging.info("wrote %s", ", ".join(str(p) for p in written))
    return written


@torch.no_grad()
def tokenizer_figures(cfg: PlotTokenizerConfig) -> dict:
    """The figures `plot_tokenizer` writes, by file name (without .png): codebook_usage, reconstructions, tsne."""
    plt = pyplot("lerobot-quest-tokenizer plot")
    TSNE = require("sklearn.manifold", "viz", "lerobot-quest-tokenizer plot").TSNE  # noqa: N806

    tokenizer = ActionTokenizer.from_pretrained(cfg.tokenizer_path)
    dataset = LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root, episodes=cfg.dataset.episodes,
                             revision=cfg.dataset.revision)
    chunks = ActionChunks.from_dataset(dataset, tokenizer.chunk_size)
    if chunks.actions.shape[1] != tokenizer.action_dim:
        raise ValueError(f"tokenizer {cfg.tokenizer_path} encodes {tokenizer.action_dim}-d actions, dataset "
                         f"{cfg.dataset.repo_id} has {chunks.actions.shape[1]}-d actions")
    rng = np.random.default_rng(cfg.seed)
    figures = {}

    all_frames = torch.arange(len(chunks))
    codes = torch.cat([tokenizer.encode(chunks.chunks(all_frames[i: i + 512])[0]) for i in range(0, len(chunks), 512)])
    counts = torch.bincount(codes.flatten(), minlength=tokenizer.codebook_size).numpy()
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.bar(np.arange(len(counts)), np.sort(counts)[::-1], width=1.0)
    ax.set(title=f"codebook usage: {np.mean(counts > 0):.1%} of {len(counts)} codes used",
           xlabel="code (sorted by frequency)", ylabel="occurrences", yscale="symlog")
    figures["codebook_usage"] = fig

    picks = torch.from_numpy(rng.choice(len(chunks), size=min(cfg.n_reconstructions, len(chunks)), replace=False))
    actions, _ = chunks.chunks(picks)
    decoded = tokenizer.decode(tokenizer.encode(actions))
    dims, names = tokenizer.action_dim, action_names(dataset)
    fig, axes = plt.subplots(len(picks), dims, figsize=(2.6 * dims, 2.0 * len(picks)), squeeze=False)
    for row, (truth, recon) in enumerate(zip(actions, decoded, strict=True)):
        for d in range(dims):
            axes[row, d].plot(truth[:, d], label="ground truth")
            axes[row, d].plot(recon[:, d], "--", label="decoded")
            axes[row, 0].set_ylabel(f"frame {int(picks[row])}")
            axes[0, d].set_title(names[d])
    axes[0, 0].legend(fontsize=7)
    figures["reconstructions"] = fig

    step = max(1, len(chunks) // cfg.max_tsne_chunks)
    frames = all_frames[::step][: cfg.max_tsne_chunks]
    vectors = tokenizer.quantized(chunks.chunks(frames)[0])  # (N, tokens, dim)
    points = TSNE(n_components=2, random_state=cfg.seed, init="pca",
                  perplexity=min(30, max(2, vectors.shape[0] * vectors.shape[1] // 4))).fit_transform(
        vectors.flatten(0, 1).numpy())
    columns = dataset.hf_dataset.with_format("numpy")
    task_index = np.asarray(columns["task_index"])[frames.numpy()]
    episode_last = chunks.episode_last[frames].numpy()
    frame_index = np.asarray(columns["frame_index"])[frames.numpy()]
    progress = frame_index / np.maximum(frame_index + (episode_last - frames.numpy()), 1)
    per_token = vectors.shape[1]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    token_task, tasks, colours = np.repeat(task_index, per_token), task_names(dataset), plt.get_cmap("tab10")
    for i, task in enumerate(np.unique(task_index)):
        mask = token_task == task
        left.scatter(*points[mask].T, color=colours(i % 10), s=6, label=tasks[int(task)])
    left.set_title("skill tokens by task")
    left.legend(title="task", fontsize=7)
    scatter = right.scatter(*points.T, c=np.repeat(progress, per_token), cmap="viridis", s=6)
    right.set_title("skill tokens by time in episode")
    fig.colorbar(scatter, ax=right, label="fraction of episode")
    figures["tsne"] = fig
    return figures


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot("lerobot-quest-tokenizer plot").close(fig)
    return path
