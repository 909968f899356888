"""Shared fixtures: small datasets recorded from the real MetaWorld experts, and the real LeRobot CLIs."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import load_file

from lerobot_quest.tokenizers import FSQTokenizerConfig, ResidualVQTokenizerConfig

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
BIN = Path(sys.executable).parent

# ---- tiny sizes: every stage of every policy runs in seconds ------------------------------------------------

# lerobot-train flags. The rvq fields need the tokenizer type on the command line.
TINY_QUEST = [
    "--policy.type=quest", "--policy.device=cpu", "--policy.push_to_hub=false",
    "--policy.embed_dim=32", "--policy.n_layers=1", "--policy.n_heads=2",
    "--policy.tokenizer.hidden_dim=32", "--policy.tokenizer.encoder_layers=1",
    "--policy.tokenizer.decoder_layers=1", "--policy.tokenizer.n_heads=2",
    "--policy.tokenizer.chunk_size=8", "--policy.n_action_steps=4", "--policy.tokenizer.fsq_levels=[5,3]",
]
TINY_RVQ = ["--policy.tokenizer.type=rvq", "--policy.tokenizer.chunk_size=4", "--policy.tokenizer.hidden_dim=32",
            "--policy.tokenizer.latent_dim=16", "--policy.tokenizer.codebook_size=8"]
TINY_VQBET = ["--policy.type=quest_vqbet", "--policy.device=cpu", "--policy.push_to_hub=false",
              "--policy.embed_dim=32", "--policy.n_layers=1", "--policy.n_heads=2", "--policy.gpt_output_dim=32",
              "--policy.head_hidden_dims=[32]", "--policy.n_obs_steps=3", "--policy.resnet_layers=1",
              "--policy.num_keypoints=8", "--policy.image_feature_dim=16", "--policy.low_dim_feature_dim=16",
              *TINY_RVQ]

# Features of the in-process policy tests.
CAMERAS = {"observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
           "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))}
STATE = {"observation.state": PolicyFeature(FeatureType.STATE, (5,))}
ENV_STATE = {"observation.environment_state": PolicyFeature(FeatureType.ENV, (7,))}
ACTION = {"action": PolicyFeature(FeatureType.ACTION, (3,))}


def tiny_fsq(**overrides) -> FSQTokenizerConfig:
    """TINY_QUEST's tokenizer: chunks of 8 actions as 2 codes of 15 values, one-layer transformers 32 wide."""
    sizes = dict(chunk_size=8, hidden_dim=32, n_heads=2, encoder_layers=1, decoder_layers=1, fsq_levels=[5, 3])
    return FSQTokenizerConfig(**{**sizes, **overrides})


def tiny_rvq(**overrides) -> ResidualVQTokenizerConfig:
    """TINY_RVQ's tokenizer: chunks of 4 actions as 2 residual codes of 8 values, latent 16, MLPs 32 wide."""
    sizes = dict(chunk_size=4, hidden_dim=32, latent_dim=16, codebook_size=8)
    return ResidualVQTokenizerConfig(**{**sizes, **overrides})


def cli_env() -> dict[str, str]:
    """The environment of the console scripts the tests run: offline, rendering offscreen."""
    return {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}


def run_cli(name: str, *args: str, check: bool = True, timeout: int = 600,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run a console script of this venv (lerobot-train, lerobot-eval, ...) in a fresh process (`cli_env()` unless
    `env` is given)."""
    proc = subprocess.run([str(BIN / name), *args], capture_output=True, text=True, timeout=timeout,
                          env=cli_env() if env is None else env)
    if check and proc.returncode != 0:
        raise AssertionError(f"{name} failed ({proc.returncode}):\n{proc.stderr[-6000:]}")
    return proc


def train_args(dataset: Path, output_dir: Path) -> list[str]:
    """lerobot-train flags of every test run (one process or several): the local dataset, a small batch, a log line a
    step, a fixed seed."""
    return [f"--dataset.repo_id=local/{dataset.name}", f"--dataset.root={dataset}", f"--output_dir={output_dir}",
            "--num_workers=0", "--batch_size=4", "--log_freq=1", "--seed=7"]


def train(dataset: Path, output_dir: Path, *args: str, check: bool = True,
          env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return run_cli("lerobot-train", *train_args(dataset, output_dir), *args, check=check, env=env)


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
    """A tiny QueST trained through both stages (3 + 3 steps), a checkpoint after every step; the log is kept in
    train.log. Tests that change the run work on a copy."""
    out = tmp_path_factory.mktemp("runs") / "quest"
    proc = train(metaworld_dataset, out, *TINY_QUEST, "--steps=6", "--save_freq=1", "--policy.tokenizer_steps=3")
    (out / "train.log").write_text(proc.stdout + proc.stderr)
    return out


def resume_from(run: Path, step: int) -> subprocess.CompletedProcess:
    """Cut a copied lerobot-train run back to its checkpoint of `step`, as if it had stopped there, and resume it
    with `lerobot-train --resume=true`."""
    checkpoints = run / "checkpoints"
    for step_dir in checkpoints.iterdir():
        if step_dir.name not in (f"{step:06d}", "last"):
            shutil.rmtree(step_dir)
    (checkpoints / "last").unlink()
    (checkpoints / "last").symlink_to(f"{step:06d}")
    return run_cli("lerobot-train", "--resume=true", f"--output_dir={run}",
                   f"--config_path={checkpoints / 'last' / 'pretrained_model' / 'train_config.json'}")


def assert_tensors_equal(got: dict[str, torch.Tensor], expected: dict[str, torch.Tensor], what: str) -> None:
    """The same tensor names, and every tensor bit-identical (`torch.equal`), naming the first ones that differ."""
    assert got.keys() == expected.keys(), f"{what}: other tensors {sorted(got.keys() ^ expected.keys())[:5]}"
    differ = [key for key, value in expected.items() if not torch.equal(got[key], value)]
    assert not differ, f"{what}: {len(differ)} of {len(expected)} tensors differ, first {differ[:5]}"


def assert_same_training_state(got: Path, expected: Path, what: str) -> None:
    """Two lerobot-train checkpoints hold the same policy and optimizer: every parameter and buffer, every
    optimizer state tensor, the optimizer's param groups and the scheduler state are bit-identical."""
    for name in ("pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors"):
        assert_tensors_equal(load_file(got / name), load_file(expected / name), f"{what}, {name}")
    for name in ("training_state/optimizer_param_groups.json", "training_state/scheduler_state.json"):
        assert load_json(got / name) == load_json(expected / name), f"{what}, {name}"


def assert_seeded_sampling_survives_reloading(policy, loaded, obs: dict) -> None:
    """The reloaded policy samples the saved one's chunk for the same seed, and another for another seed (the
    sampling really is stochastic)."""
    torch.manual_seed(11)
    expected = policy.predict_action_chunk(obs)
    torch.manual_seed(11)
    assert torch.equal(loaded.predict_action_chunk(obs), expected)
    torch.manual_seed(12)
    assert not torch.equal(loaded.predict_action_chunk(obs), expected)


def load_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def eval_on_metaworld(policy_dir: Path | str, output_dir: Path, env: dict[str, str] | None = None) -> dict:
    """Two short episodes of the real lerobot-eval on state MetaWorld (`policy_dir`: a folder or a Hub id);
    returns its overall metrics."""
    run_cli("lerobot-eval", f"--policy.path={policy_dir}", "--env.type=metaworld_state", "--env.task=reach-v3",
            "--env.episode_length=20", "--env.image_size=32", "--eval.n_episodes=2", "--eval.batch_size=2",
            "--eval.use_async_envs=false", f"--output_dir={output_dir}", "--policy.device=cpu", env=env)
    return load_json(output_dir / "eval_info.json")["overall"]


def assert_evaluated(overall: dict, n_episodes: int) -> None:
    """lerobot-eval ran `n_episodes` MetaWorld episodes to their end: MetaWorld pays a positive reward at every
    step, so NaN actions or episodes that never stepped show as a non-finite or zero reward; the success rate is
    a whole number of episodes."""
    assert overall["n_episodes"] == n_episodes, overall
    assert math.isfinite(overall["avg_sum_reward"]) and overall["avg_sum_reward"] > 0, overall
    assert overall["pc_success"] * n_episodes / 100 in range(n_episodes + 1), overall


def assert_trains_with_frozen_tokenizer(dataset: Path, tokenizer_dir: Path, run_dir: Path, policy_args: list[str],
                                        steps: int) -> None:
    """lerobot-train with `--policy.tokenizer_path` skips stage 1, and the tokenizer in the run's final checkpoint
    is bit-identical to the one it was given."""
    from safetensors.torch import load_file

    proc = train(dataset, run_dir, *policy_args, f"--policy.tokenizer_path={tokenizer_dir}", f"--steps={steps}",
                 f"--save_freq={steps}")
    assert "stage:1.000" not in proc.stdout + proc.stderr
    before = load_file(tokenizer_dir / "model.safetensors")
    after = load_file(run_dir / "checkpoints" / "last" / "pretrained_model" / "model.safetensors")
    for key, value in before.items():
        assert torch.equal(after[f"tokenizer.{key}"], value), key

