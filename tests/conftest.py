"""Shared fixtures: small datasets recorded from the real MetaWorld experts, and the real LeRobot CLIs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
BIN = Path(sys.executable).parent

# Tiny QueST sizes: every stage runs, in seconds.
TINY_QUEST = [
    "--policy.type=quest", "--policy.device=cpu", "--policy.push_to_hub=false",
    "--policy.embed_dim=32", "--policy.n_layers=1", "--policy.n_heads=2",
    "--policy.tokenizer.hidden_dim=32", "--policy.tokenizer.encoder_layers=1",
    "--policy.tokenizer.decoder_layers=1", "--policy.tokenizer.n_heads=2",
    "--policy.tokenizer.chunk_size=8", "--policy.n_action_steps=4", "--policy.tokenizer.fsq_levels=[5,3]",
]


def run_cli(name: str, *args: str, check: bool = True, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run a console script of this venv (lerobot-train, lerobot-eval, ...) in a fresh process."""
    proc = subprocess.run([str(BIN / name), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"})
    if check and proc.returncode != 0:
        raise AssertionError(f"{name} failed ({proc.returncode}):\n{proc.stderr[-6000:]}")
    return proc


def train(dataset: Path, output_dir: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    return run_cli("lerobot-train", f"--dataset.repo_id=local/{dataset.name}", f"--dataset.root={dataset}",
                   f"--output_dir={output_dir}", "--num_workers=0", "--batch_size=4", "--log_freq=1",
                   "--seed=7", *args, check=check)


@pytest.fixture(scope="session")
def metaworld_dataset(tmp_path_factory) -> Path:
    """Two MetaWorld tasks, 3 expert episodes each, states only."""
    from lerobot_quest.data.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("data") / "mw_two_tasks"
    generate(GenerateConfig(tasks=["button-press-v3", "reach-v3"], episodes_per_task=3, root=root,
                            repo_id="local/mw_two_tasks", episode_length=150))
    return root


@pytest.fixture(scope="session")
def trained_quest(tmp_path_factory, metaworld_dataset) -> Path:
    """A tiny QueST trained through both stages (3 + 3 steps), checkpoints at 3 and 6."""
    out = tmp_path_factory.mktemp("runs") / "quest"
    train(metaworld_dataset, out, *TINY_QUEST, "--steps=6", "--save_freq=3", "--policy.tokenizer_steps=3")
    return out


def load_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def eval_on_metaworld(policy_dir: Path, output_dir: Path) -> dict:
    """Two short episodes of the real lerobot-eval on state MetaWorld; returns its overall metrics."""
    run_cli("lerobot-eval", f"--policy.path={policy_dir}", "--env.type=metaworld_state", "--env.task=reach-v3",
            "--env.episode_length=20", "--env.image_size=32", "--eval.n_episodes=2", "--eval.batch_size=2",
            "--eval.use_async_envs=false", f"--output_dir={output_dir}", "--policy.device=cpu")
    return load_json(output_dir / "eval_info.json")["overall"]


def assert_tokenizer_frozen(tokenizer_dir: Path, run_dir: Path) -> None:
    """The tokenizer in the run's final checkpoint is bit-identical to the one it was given."""
    from safetensors.torch import load_file

    before = load_file(tokenizer_dir / "model.safetensors")
    after = load_file(run_dir / "checkpoints" / "last" / "pretrained_model" / "model.safetensors")
    for key, value in before.items():
        assert torch.equal(after[f"tokenizer.{key}"], value), key

