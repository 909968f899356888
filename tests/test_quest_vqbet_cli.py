"""`quest_vqbet` through the real `lerobot-train` / `lerobot-eval` commands on data recorded from MetaWorld:
both stages, evaluation, resuming across the stage switch, goals, a frozen tokenizer, QueST over rvq codes."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy
from tests.conftest import (TINY_VQBET, assert_evaluated, assert_same_training_state,
                            assert_trains_with_frozen_tokenizer, eval_on_metaworld, load_json, resume_from, train)

pytestmark = pytest.mark.slow


def write_metaworld(root: Path, tasks: list[str], episodes: int, obs_type: str, goal_frames: int = 0) -> Path:
    """Record expert episodes; `goal_frames` > 0 adds `observation.goal`: the last goal_frames states of the
    episode, written into every frame (how a dataset provides goals)."""
    from lerobot_quest.data.metaworld import metaworld_episodes
    from lerobot_quest.envs.metaworld import metaworld_features
    from lerobot_quest.data.writer import write_dataset

    features = metaworld_features(obs_type, 32)
    if goal_frames:
        features["observation.goal"] = {"dtype": "float32", "shape": (goal_frames, 4), "names": None}

    def recorded():
        for episode in metaworld_episodes(tasks, episodes, 0, 0.1, 100, obs_type, 32):
            frames = episode
            if goal_frames:
                goal = np.stack([frame["observation.state"] for frame in frames[-goal_frames:]])
                frames = [{**frame, "observation.goal": goal} for frame in frames]
            yield frames

    write_dataset(root, f"local/{root.name}", 80, features, recorded(), robot_type="sawyer")
    return root


@pytest.fixture(scope="module")
def trained_vqbet(tmp_path_factory, metaworld_dataset) -> Path:
    """Both stages through lerobot-train (3 + 3 steps), a checkpoint after every step; the log is kept in
    train.log."""
    out = tmp_path_factory.mktemp("runs") / "quest_vqbet"
    proc = train(metaworld_dataset, out, *TINY_VQBET, "--steps=6", "--save_freq=1", "--policy.tokenizer_steps=3")
    (out / "train.log").write_text(proc.stdout + proc.stderr)
    return out


def test_train_both_stages_then_eval(trained_vqbet, tmp_path):
    logs = (trained_vqbet / "train.log").read_text()
    assert "stage:1.000" in logs and "codebook_usage:" in logs and "stage:2.000" in logs and "offset_loss" in logs
    ckpt = trained_vqbet / "checkpoints"
    assert int(load_file(ckpt / "000002" / "pretrained_model" / "model.safetensors")["training_step"]) == 2
    final = ckpt / "last" / "pretrained_model"
    assert int(load_file(final / "model.safetensors")["training_step"]) == 6
    config = load_json(final / "config.json")
    assert config["type"] == "quest_vqbet" and config["tokenizer"]["type"] == "rvq"
    assert (final / "tokenizer" / "model.safetensors").is_file()

    assert_evaluated(eval_on_metaworld(final, tmp_path / "eval"), n_episodes=2)


@pytest.mark.parametrize("resume_at", [2, 3, 5], ids=["stage1", "switch", "stage2"])
def test_resume_matches_an_uninterrupted_run(trained_vqbet, tmp_path, resume_at):
    """Cut the run back to a checkpoint of stage 1 (of 3 steps), of its last tokenizer step or of stage 2 and
    resume: the phase comes from the checkpoint (LeRobot's vqbet restarts its VQ phase), the resumed run switches
    stage at step 3 when it has not yet, and ends bit-identical, optimizer included."""
    run = shutil.copytree(trained_vqbet, tmp_path / "run", symlinks=True)
    proc = resume_from(run, resume_at)
    assert "stage:2.000" in proc.stdout + proc.stderr
    assert ("stage:1.000" in proc.stdout + proc.stderr) == (resume_at < 3)
    assert_same_training_state(run / "checkpoints" / "000006", trained_vqbet / "checkpoints" / "000006",
                               f"resumed at step {resume_at}")


def test_goal_conditioned_state_only_training(tmp_path):
    data = write_metaworld(tmp_path / "mw_goal", ["reach-v3"], 2, "state", goal_frames=2)
    train(data, tmp_path / "run", *TINY_VQBET, "--policy.goal_features=[observation.goal]",
          "--policy.tokenizer_steps=2", "--steps=3", "--save_freq=3")
    final = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    config = load_json(final / "config.json")
    assert config["goal_features"] == ["observation.goal"]
    assert config["input_features"]["observation.goal"]["shape"] == [2, 4]
    policy = QuestVQBeTPolicy.from_pretrained(final).eval()
    assert policy.n_goal_tokens == 2 and set(policy.observation_encoder.keys) == {
        "observation.state", "observation.environment_state"}
    obs = {"observation.state": torch.rand(1, 4), "observation.environment_state": torch.rand(1, 39),
           "observation.goal": torch.rand(1, 2, 4)}
    assert policy.select_action(obs).shape == (1, 4)


def test_pretrained_tokenizer_skips_stage_one_and_stays_frozen(trained_vqbet, metaworld_dataset, tmp_path):
    tokenizer_dir = trained_vqbet / "checkpoints" / "last" / "pretrained_model" / "tokenizer"
    assert_trains_with_frozen_tokenizer(metaworld_dataset, tokenizer_dir, tmp_path / "run", TINY_VQBET, steps=2)


def test_quest_trains_with_the_rvq_tokenizer_by_configuration(metaworld_dataset, tmp_path):
    """The QueST paper's FSQ-vs-VQ ablation: the QueST prior over residual-VQ codes (2 blocks x 2 layers)."""
    proc = train(metaworld_dataset, tmp_path / "run", "--policy.type=quest", "--policy.device=cpu",
                 "--policy.push_to_hub=false", "--policy.embed_dim=32", "--policy.n_layers=1", "--policy.n_heads=2",
                 "--policy.n_action_steps=4", "--policy.tokenizer.type=rvq", "--policy.tokenizer.chunk_size=8",
                 "--policy.tokenizer.block_size=4", "--policy.tokenizer.hidden_dim=32",
                 "--policy.tokenizer.latent_dim=16", "--policy.tokenizer.codebook_size=8",
                 "--policy.tokenizer_steps=2", "--steps=3", "--save_freq=3")
    logs = proc.stdout + proc.stderr
    assert "stage:1.000" in logs and "codebook_usage:" in logs and "prior_ce" in logs
    final = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    config = load_json(final / "config.json")
    assert config["type"] == "quest" and config["tokenizer"]["type"] == "rvq"
    assert load_file(final / "model.safetensors")["prior.head.weight"].shape[0] == 8  # codebook size


def test_bad_block_size_is_refused_by_lerobot_train(metaworld_dataset, tmp_path):
    proc = train(metaworld_dataset, tmp_path / "run", *TINY_VQBET, "--policy.tokenizer.block_size=3", "--steps=1",
                 check=False)
    assert proc.returncode != 0
    assert "chunk_size (4) must be divisible by tokenizer.block_size (3)" in proc.stderr + proc.stdout
