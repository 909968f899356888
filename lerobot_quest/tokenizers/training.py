"""Training an action tokenizer on its own, on any LeRobotDataset (`lerobot-quest-tokenizer train`)."""

from __future__ import annotations

import datetime as dt
import json
import logging
import shlex
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from tqdm import tqdm

from lerobot_quest.data.action_chunks import ActionChunks
from lerobot_quest.optim import TwoStageCosineSchedulerConfig
from lerobot_quest.tokenizers.base import (METRICS_NAME, ActionTokenizer, ActionTokenizerConfig, make_tokenizer,
                                           upload_tokenizer_folder)
from lerobot_quest.tokenizers.fsq import FSQTokenizerConfig
from lerobot_quest.tokenizers.normalization import ActionNormalization

STATE_FILE = "training_state.pt"


class PushError(RuntimeError):
    """The trained tokenizer is saved locally but could not be pushed; the message says why and how to retry."""


@dataclass
class TrainTokenizerConfig:
    dataset: DatasetConfig
    # Architecture: `--tokenizer.type=fsq` (default) or another registered tokenizer, `--tokenizer.<field>=...`.
    tokenizer: ActionTokenizerConfig = field(default_factory=FSQTokenizerConfig)
    # Run folder: checkpoints/<step>/ during training, tokenizer/ (with a model card) at the end.
    output_dir: Path | None = None
    # Action normalisation from the dataset's stats: MIN_MAX (to [-1, 1]) or MEAN_STD.
    normalization: str = "MIN_MAX"
    steps: int = 10000
    batch_size: int = 256
    lr: float = 1e-4
    weight_decay: float = 1e-4
    # Cosine decay of the learning rate down to lr x min_lr_ratio.
    min_lr_ratio: float = 0.1
    grad_clip_norm: float = 100.0
    # Fraction of each dataset's episodes held out for validation (at least one episode).
    val_fraction: float = 0.1
    log_freq: int = 100
    val_freq: int = 1000
    save_freq: int = 1000
    seed: int = 1000
    device: str = "cpu"
    # Continue the run in output_dir from its last checkpoint.
    resume: bool = False
    push_to_hub: bool = False
    repo_id: str | None = None

    def __post_init__(self) -> None:
        if self.output_dir is None:
            self.output_dir = Path("outputs/tokenizer") / dt.datetime.now().strftime("%Y-%m-%d/%H-%M-%S")

    def validate(self) -> None:
        """Raise ValueError naming the flag (called by `train_tokenizer`: draccus hides errors raised while it
        parses). A run that would save an untrained tokenizer is refused."""
        for name in ("steps", "batch_size", "log_freq", "val_freq", "save_freq"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}"
                                 + (" (the tokenizer would be saved untrained)" if name in ("steps", "batch_size")
                                    else ""))
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"--val_fraction must be in [0, 1), got {self.val_fraction}")
        if not self.lr > 0:
            raise ValueError(f"--lr must be > 0, got {self.lr}")
        if self.push_to_hub:  # what can be known before training, so that no run ends unable to push
            from huggingface_hub import is_offline_mode
            from huggingface_hub.errors import HFValidationError
            from huggingface_hub.utils import validate_repo_id

            if not self.repo_id:
                raise ValueError("--push_to_hub=true needs --repo_id")
            try:
                validate_repo_id(self.repo_id)
            except HFValidationError as err:
                raise ValueError(f"--repo_id={self.repo_id} is not a Hub repo id ({err})") from err
            if is_offline_mode():
                raise ValueError("--push_to_hub=true but HF_HUB_OFFLINE is set, so nothing could be pushed: set "
                                 "HF_HUB_OFFLINE=0, or train without --push_to_hub and push the tokenizer/ folder "
                                 "later with `hf upload`")


def split_episodes(episodes: torch.Tensor, val_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Held-out episodes chosen by a seeded permutation; at least one of each when there are two or more."""
    order = episodes[torch.randperm(len(episodes), generator=torch.Generator().manual_seed(seed))]
    n_val = 0 if val_fraction == 0 or len(order) < 2 else max(1, round(val_fraction * len(order)))
    return order[n_val:].sort().values, order[:n_val].sort().values


@torch.no_grad()
def evaluate(tokenizer: ActionTokenizer, chunks: ActionChunks, frames: torch.Tensor, batch_size: int = 512,
             device: str = "cpu") -> dict[str, float]:
    """Reconstruction L1 (normalised and raw units, padded steps excluded) and codebook usage over `frames`."""
    was_training = tokenizer.training
    tokenizer.eval()
    error_norm = error_raw = count = 0.0
    used = torch.zeros(tokenizer.codebook_size, dtype=torch.bool)
    for start in range(0, len(frames), batch_size):
        actions, is_pad = (t.to(device) for t in chunks.chunks(frames[start: start + batch_size]))
        codes = tokenizer.encode(actions)
        decoded = tokenizer.decode(codes)
        valid = (~is_pad).unsqueeze(-1).float()
        error_raw += ((decoded - actions).abs() * valid).sum().item()
        error_norm += ((tokenizer.normalize(decoded) - tokenizer.normalize(actions)).abs() * valid).sum().item()
        count += valid.sum().item() * actions.shape[-1]
        used[codes.flatten().cpu()] = True
    tokenizer.train(was_training)
    count = max(count, 1.0)
    return {"recon_l1": error_norm / count, "recon_l1_raw": error_raw / count,
            "codebook_usage": used.float().mean().item()}


def model_card(cfg: TrainTokenizerConfig, dataset: LeRobotDataset, tokenizer: ActionTokenizer,
               metrics: dict[str, float], n_train: int, n_val: int) -> str:
    """The tokenizer's README.md, with the Hub metadata LeRobot gives its policies' cards (library, license,
    tags, the dataset) written by huggingface_hub, so the Hub lists it beside them and with its dataset."""
    from huggingface_hub import ModelCardData

    metadata = ModelCardData(library_name="lerobot", license="apache-2.0", datasets=[dataset.repo_id],
                             tags=["robotics", "lerobot", "lerobot-quest", "action-tokenizer", tokenizer.config.type])
    names = dataset.features["action"].get("names")
    return f"""---
{metadata.to_yaml()}
---
# Action tokenizer ({tokenizer.config.type}) for `{dataset.repo_id}`

Turns chunks of {tokenizer.chunk_size} actions ({tokenizer.action_dim}-d{f": {names}" if names else ""}) into
{tokenizer.tokens_per_chunk} discrete codes out of {tokenizer.codebook_size}, and back. Trained with
`lerobot-quest-tokenizer train` for {cfg.steps} steps (batch {cfg.batch_size}) on {n_train} episodes of
`{dataset.repo_id}` ({dataset.fps} fps); {n_val} episodes were held out. Actions are normalised inside the
tokenizer ({tokenizer.config.normalization.mode if tokenizer.config.normalization else "none"}, dataset statistics).

| held-out metric | value |
|---|---|
| reconstruction L1 (normalised units) | {metrics.get("recon_l1", float("nan")):.4f} |
| reconstruction L1 (action units) | {metrics.get("recon_l1_raw", float("nan")):.4f} |
| codebook usage (fraction of codes used) | {metrics.get("codebook_usage", float("nan")):.3f} |

```python
from lerobot_quest.tokenizers import ActionTokenizer
tokenizer = ActionTokenizer.from_pretrained("<this repo or folder>")
codes = tokenizer.encode(actions)        # (B, {tokenizer.chunk_size}, {tokenizer.action_dim}) raw actions -> (B, {tokenizer.tokens_per_chunk})
actions = tokenizer.decode(codes)
```
Reuse it frozen in a policy: `lerobot-train --policy.type=quest --policy.tokenizer_path=<this repo or folder> ...`
"""


def train_tokenizer(cfg: TrainTokenizerConfig) -> tuple[ActionTokenizer, dict[str, float]]:
    cfg.validate()
    out = Path(cfg.output_dir)
    last = out / "checkpoints" / "last"
    if out.exists() and not cfg.resume:
        raise FileExistsError(f"output_dir {out} already exists; pass --resume=true to continue it or choose "
                              f"another --output_dir")
    if cfg.resume and not last.exists():
        raise FileNotFoundError(f"--resume=true but {last} does not exist")
    torch.manual_seed(cfg.seed)
    dataset = LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root, episodes=cfg.dataset.episodes,
                             revision=cfg.dataset.revision)
    chunks = ActionChunks.from_dataset(dataset, cfg.tokenizer.chunk_size)
    train_episodes, val_episodes = split_episodes(chunks.episodes, cfg.val_fraction, cfg.seed)
    train_frames, val_frames = chunks.frames_of(train_episodes), chunks.frames_of(val_episodes)

    if cfg.resume:
        tokenizer = ActionTokenizer.from_pretrained(last / "tokenizer").train()
    else:
        cfg.tokenizer.action_dim = chunks.actions.shape[1]
        cfg.tokenizer.normalization = ActionNormalization.from_stats(dataset.meta.stats["action"], cfg.normalization)
        tokenizer = make_tokenizer(cfg.tokenizer)
    tokenizer.to(cfg.device)
    optimizer = torch.optim.AdamW(tokenizer.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = TwoStageCosineSchedulerConfig(min_lr_ratio=cfg.min_lr_ratio).build(optimizer, cfg.steps)
    step = 0
    if cfg.resume:
        state = torch.load(last / STATE_FILE, weights_only=False)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"])
        step = state["step"]
        logging.info("resuming from step %d", step)
    else:
        out.mkdir(parents=True)
        (out / "train_config.json").write_text(json.dumps(draccus.encode(cfg), indent=2, default=str))

    logging.info("%d train / %d held-out episodes, %d training chunks, tokenizer %s: %d tokens of %d codes",
                 len(train_episodes), len(val_episodes), len(train_frames), tokenizer.config.type,
                 tokenizer.tokens_per_chunk, tokenizer.codebook_size)
    metrics: dict[str, float] = {}
    progress = tqdm(total=cfg.steps, initial=step, desc="tokenizer", unit="step")
    while step < cfg.steps:
        frames = train_frames[torch.randint(len(train_frames), (cfg.batch_size,))]
        actions, is_pad = (t.to(cfg.device) for t in chunks.chunks(frames))
        loss, metrics = tokenizer.compute_loss(actions, is_pad)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"tokenizer training: the loss is {loss.item()} at step {step + 1} "
                                     f"({metrics}); stopped (the last good checkpoint is in {out / 'checkpoints'})")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(tokenizer.parameters(), cfg.grad_clip_norm)
        optimizer.step()
        scheduler.step()
        step += 1
        progress.update(1)
        if step % cfg.log_freq == 0:
            progress.set_postfix({k: f"{v:.4f}" for k, v in metrics.items()})
            logging.info("step %d loss %.4f %s lr %.2e", step, loss.item(),
                         " ".join(f"{k} {v:.4f}" for k, v in metrics.items()), scheduler.get_last_lr()[0])
        if len(val_frames) and (step % cfg.val_freq == 0 or step == cfg.steps):
            logging.info("step %d held-out %s", step, evaluate(tokenizer, chunks, val_frames, device=cfg.device))
        if step % cfg.save_freq == 0 or step == cfg.steps:
            _save_checkpoint(out, step, tokenizer, optimizer, scheduler)
    progress.close()

    final_metrics = evaluate(tokenizer, chunks, val_frames if len(val_frames) else train_frames, device=cfg.device)
    card = model_card(cfg, dataset, tokenizer, final_metrics, len(train_episodes), len(val_episodes))
    tokenizer.save_pretrained(out / "tokenizer", card)
    (out / "tokenizer" / METRICS_NAME).write_text(json.dumps(final_metrics, indent=2))
    logging.info("final held-out metrics %s; tokenizer written to %s", final_metrics, out / "tokenizer")
    if cfg.push_to_hub:
        logging.info("pushed to %s", push_trained_tokenizer(out / "tokenizer", cfg.repo_id))
    return tokenizer, final_metrics


def push_trained_tokenizer(folder: Path, repo_id: str, token: str | bool | None = None) -> str:
    """Upload the saved tokenizer folder as it is; a failure becomes a `PushError` sentence naming the repo, the
    cause and the local copy, with the command that pushes it again (training is never lost to a push)."""
    try:
        return upload_tokenizer_folder(folder, repo_id, token=token)
    except Exception as err:  # whatever stopped the upload, the tokenizer is already saved
        raise PushError(f"the tokenizer was trained and saved in {folder}, but pushing it to the Hub repo "
                        f"{repo_id!r} failed: {_push_failure_cause(err)}. Push it again with: "
                        f"hf upload {shlex.quote(repo_id)} {shlex.quote(str(folder))} .") from err


def _push_failure_cause(err: Exception) -> str:
    """What stopped an upload, in the user's terms: offline mode, authentication, the network or the repo id."""
    import httpx
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError, HFValidationError, OfflineModeIsEnabled

    if isinstance(err, OfflineModeIsEnabled):
        return "HF_HUB_OFFLINE is set (set HF_HUB_OFFLINE=0 to push)"
    if isinstance(err, HFValidationError):
        return f"--repo_id is not a valid repo id ({err})"
    if isinstance(err, HfHubHTTPError) and err.response is not None and err.response.status_code in (401, 403):
        return ("authentication: no token, an invalid one or one without write access to it (log in with "
                "`hf auth login` or set HF_TOKEN to a write token)")
    if isinstance(err, httpx.TransportError):
        return f"network: {constants.ENDPOINT} could not be reached ({type(err).__name__}: {err})"
    return f"{type(err).__name__}: {err}"


def _save_checkpoint(out: Path, step: int, tokenizer: ActionTokenizer, optimizer, scheduler) -> None:
    """checkpoints/<step>/{tokenizer/, training_state.pt}, then point `last` at it (never half-written)."""
    checkpoints = out / "checkpoints"
    directory = checkpoints / f"{step:06d}"
    staging = checkpoints / f".{step:06d}.tmp"
    shutil.rmtree(staging, ignore_errors=True)  # left over by a crash mid-save
    tokenizer.save_pretrained(staging / "tokenizer")
    torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                "rng": torch.get_rng_state(), "step": step}, staging / STATE_FILE)
    staging.rename(directory)
    link = checkpoints / "last"
    tmp_link = checkpoints / ".last.tmp"
    tmp_link.unlink(missing_ok=True)
    tmp_link.symlink_to(directory.name)
    tmp_link.replace(link)

