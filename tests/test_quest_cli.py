"""QueST through the real `lerobot-train` / `lerobot-eval` commands on data recorded from MetaWorld."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors.torch import load_file

from tests.conftest import (TINY_QUEST, assert_evaluated, assert_same_training_state, eval_on_metaworld, load_json,
                            resume_from, train)

pytestmark = pytest.mark.slow
SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def test_plugin_is_discovered_in_a_fresh_process():
    code = ("from lerobot.utils.import_utils import register_third_party_plugins;"
            "register_third_party_plugins();"
            "from lerobot.configs.policies import PreTrainedConfig;"
            "from lerobot.envs.configs import EnvConfig;"
            "assert 'quest' in PreTrainedConfig.get_known_choices();"
            "assert 'metaworld_state' in EnvConfig.get_known_choices()")
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})


def test_train_both_stages_then_eval(trained_quest, tmp_path):
    ckpt = trained_quest / "checkpoints"
    assert int(load_file(ckpt / "000003" / "pretrained_model" / "model.safetensors")["training_step"]) == 3
    final = ckpt / "last" / "pretrained_model"
    assert int(load_file(final / "model.safetensors")["training_step"]) == 6
    config = load_json(final / "config.json")
    assert config["type"] == "quest" and config["tokenizer"]["type"] == "fsq"
    assert config["task_names"] == ["Press a button", "Reach a goal position"]
    assert (final / "tokenizer" / "model.safetensors").is_file()

    assert_evaluated(eval_on_metaworld(final, tmp_path / "eval"), n_episodes=2)
    # The quickstart's summary of that evaluation names the task (LeRobot's eval_info.json numbers it).
    summary = subprocess.run([sys.executable, str(SCRIPTS / "eval_summary.py"), str(tmp_path / "eval/eval_info.json"),
                              "reach-v3"], check=True, capture_output=True, text=True).stdout
    assert "  reach-v3: " in summary and "% of 2 episodes" in summary and "task 0" not in summary, summary


def test_stage_switch_shows_in_logs(trained_quest):
    logs = (trained_quest / "train.log").read_text()
    assert "stage:1.000" in logs and "recon_l1" in logs and "stage:2.000" in logs and "prior_ce" in logs


# Mid stage 1, exactly at the switch (tokenizer_steps=3: the checkpoint of the last tokenizer step) and in stage 2.
@pytest.mark.parametrize("resume_at", [2, 3, 5], ids=["stage1", "switch", "stage2"])
def test_resume_matches_an_uninterrupted_run(trained_quest, tmp_path, resume_at):
    run = shutil.copytree(trained_quest, tmp_path / "run", symlinks=True)
    resume_from(run, resume_at)
    assert_same_training_state(run / "checkpoints" / "000006", trained_quest / "checkpoints" / "000006",
                               f"resumed at step {resume_at}")


def test_bad_chunk_size_is_refused_by_lerobot_train(metaworld_dataset, tmp_path):
    proc = train(metaworld_dataset, tmp_path / "run", *TINY_QUEST, "--policy.tokenizer.chunk_size=10",
                 "--steps=1", check=False)
    assert proc.returncode != 0
    assert "chunk_size (10) must be divisible by tokenizer.downsample_factor (4)" in proc.stderr + proc.stdout
