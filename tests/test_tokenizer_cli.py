"""`lerobot-quest-tokenizer`: standalone training on a recorded dataset, resume, model card, plots, reuse."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from lerobot_quest.data.action_chunks import ActionChunks
from lerobot_quest.tokenizers import ActionTokenizer, FSQSkillTokenizer, FSQTokenizerConfig
from lerobot_quest.tokenizers.normalization import ActionNormalization
from tests.conftest import TINY_QUEST, assert_tensors_equal, run_cli, train

SMALL = ["--tokenizer.hidden_dim=32", "--tokenizer.n_heads=2", "--tokenizer.encoder_layers=1",
         "--tokenizer.decoder_layers=1", "--tokenizer.chunk_size=8", "--batch_size=32", "--log_freq=2"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

pytestmark = pytest.mark.slow


def dataset_flags(root: Path) -> list[str]:
    return [f"--dataset.repo_id=local/{root.name}", f"--dataset.root={root}"]


@pytest.fixture(scope="module")
def trained_tokenizer(metaworld_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tok") / "run"
    run_cli("lerobot-quest-tokenizer", "train", *dataset_flags(metaworld_dataset), *SMALL, "--steps=6",
            "--save_freq=3", "--val_freq=3", f"--output_dir={out}")
    return out


def test_train_writes_tokenizer_with_model_card(trained_tokenizer, metaworld_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_quest.tokenizers.training import split_episodes

    tokenizer_dir = trained_tokenizer / "tokenizer"
    config = json.loads((tokenizer_dir / "config.json").read_text())
    assert config["type"] == "fsq" and config["format_version"] == 1 and config["action_dim"] == 4
    assert config["normalization"]["mode"] == "MIN_MAX" and len(config["normalization"]["min"]) == 4
    card = (tokenizer_dir / "README.md").read_text()
    assert "local/mw_two_tasks" in card and "reconstruction L1" in card and "codebook usage" in card
    # The held-out metrics are those of the saved tokenizer on the held-out episode's chunks.
    metrics = json.loads((tokenizer_dir / "metrics.json").read_text())
    tokenizer = ActionTokenizer.from_pretrained(tokenizer_dir)
    chunks = ActionChunks.from_dataset(LeRobotDataset("local/mw", root=metaworld_dataset), tokenizer.chunk_size)
    _, held_out = split_episodes(chunks.episodes, 0.1, 1000)  # the defaults of --val_fraction and --seed
    assert len(held_out) == 1
    actions, is_pad = chunks.chunks(chunks.frames_of(held_out))
    codes = tokenizer.encode(actions)
    assert metrics["codebook_usage"] == pytest.approx(len(codes.unique()) / tokenizer.codebook_size, rel=1e-6)
    error = (tokenizer.normalize(tokenizer.decode(codes)) - tokenizer.normalize(actions)).abs()[~is_pad]
    assert metrics["recon_l1"] == pytest.approx(error.mean().item(), rel=1e-5)
    assert sorted(p.name for p in (trained_tokenizer / "checkpoints").iterdir()) == ["000003", "000006", "last"]


def test_resume_continues_to_the_same_weights_and_optimizer(trained_tokenizer, tmp_path):
    from safetensors.torch import load_file

    from lerobot_quest.tokenizers.training import STATE_FILE

    out = shutil.copytree(trained_tokenizer, tmp_path / "run", symlinks=True)
    # Cut the run back to its step-3 checkpoint, as if it had stopped there, and resume it.
    shutil.rmtree(out / "tokenizer")
    shutil.rmtree(out / "checkpoints" / "000006")
    (out / "checkpoints" / "last").unlink()
    (out / "checkpoints" / "last").symlink_to("000003")
    config = json.loads((out / "train_config.json").read_text())
    run_cli("lerobot-quest-tokenizer", "train", f"--dataset.repo_id={config['dataset']['repo_id']}",
            f"--dataset.root={config['dataset']['root']}", *SMALL, "--steps=6", "--save_freq=3", "--val_freq=3",
            f"--output_dir={out}", "--resume=true")
    for name in ("tokenizer/model.safetensors", "checkpoints/000006/tokenizer/model.safetensors"):
        assert_tensors_equal(load_file(out / name), load_file(trained_tokenizer / name), name)
    resumed, uninterrupted = (torch.load(run / "checkpoints" / "000006" / STATE_FILE, weights_only=False)
                              for run in (out, trained_tokenizer))
    optimizer_state = {name: {f"{param}.{key}": value for param, state in run["optimizer"]["state"].items()
                              for key, value in state.items()} for name, run in (("resumed", resumed),
                                                                                 ("uninterrupted", uninterrupted))}
    assert_tensors_equal(optimizer_state["resumed"], optimizer_state["uninterrupted"], "optimizer state")
    assert resumed["optimizer"]["param_groups"] == uninterrupted["optimizer"]["param_groups"]
    assert resumed["scheduler"] == uninterrupted["scheduler"] and resumed["step"] == 6


def test_existing_output_dir_is_refused(trained_tokenizer, metaworld_dataset):
    proc = run_cli("lerobot-quest-tokenizer", "train", *dataset_flags(metaworld_dataset), *SMALL,
                   f"--output_dir={trained_tokenizer}", check=False)
    assert proc.returncode != 0 and "already exists" in proc.stderr


def test_encode_decode_round_trip_after_loading(trained_tokenizer, metaworld_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tokenizer = ActionTokenizer.from_pretrained(trained_tokenizer / "tokenizer")
    chunks = ActionChunks.from_dataset(LeRobotDataset("local/mw", root=metaworld_dataset), tokenizer.chunk_size)
    actions, _ = chunks.chunks(torch.arange(0, 40, 5))
    codes = tokenizer.encode(actions)  # raw actions in ...
    again = ActionTokenizer.from_pretrained(trained_tokenizer / "tokenizer")
    assert torch.equal(again.encode(actions), codes)
    assert torch.equal(again.decode(codes), tokenizer.decode(codes))  # ... raw actions out
    assert tokenizer.decode(codes).shape == actions.shape


def test_plot_command_writes_pngs(trained_tokenizer, metaworld_dataset, tmp_path):
    run_cli("lerobot-quest-tokenizer", "plot", f"--tokenizer_path={trained_tokenizer / 'tokenizer'}",
            *dataset_flags(metaworld_dataset), f"--output_dir={tmp_path / 'plots'}", "--max_tsne_chunks=40")
    for name in ("codebook_usage.png", "reconstructions.png", "tsne.png"):
        data = (tmp_path / "plots" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name


def test_plots_name_the_action_dimensions_and_tasks(trained_tokenizer, metaworld_dataset, tmp_path):
    """reconstructions.png titles the dataset's action names, tsne.png's legend its task strings."""
    from lerobot.configs.default import DatasetConfig

    from lerobot_quest.tokenizers.inspection import PlotTokenizerConfig, tokenizer_figures

    cfg = PlotTokenizerConfig(tokenizer_path=str(trained_tokenizer / "tokenizer"), max_tsne_chunks=40,
                              dataset=DatasetConfig(repo_id="local/mw", root=str(metaworld_dataset)))
    figures = tokenizer_figures(cfg)
    titles = [ax.get_title() for ax in figures["reconstructions"].axes[:4]]
    assert titles == ["dx", "dy", "dz", "grip"]
    legend = figures["tsne"].axes[0].get_legend()
    assert [text.get_text() for text in legend.get_texts()] == ["Press a button", "Reach a goal position"]


def test_policy_reuses_cli_tokenizer_frozen(trained_tokenizer, metaworld_dataset, tmp_path):
    tokenizer_dir = trained_tokenizer / "tokenizer"
    train(metaworld_dataset, tmp_path / "run", *TINY_QUEST, f"--policy.tokenizer_path={tokenizer_dir}",
          "--steps=2", "--save_freq=2")
    saved = ActionTokenizer.from_pretrained(tmp_path / "run/checkpoints/last/pretrained_model/tokenizer")
    original = ActionTokenizer.from_pretrained(tokenizer_dir)
    assert saved.config.normalization == original.config.normalization
    for key, value in original.state_dict().items():
        assert torch.equal(saved.state_dict()[key], value), key


def test_tokenizer_trained_on_other_action_ranges_is_refused(metaworld_dataset, tmp_path):
    narrow = ActionNormalization(mode="MIN_MAX", min=[-0.01] * 4, max=[0.01] * 4)
    FSQSkillTokenizer(FSQTokenizerConfig(chunk_size=8, action_dim=4, hidden_dim=32, n_heads=2,
                                         normalization=narrow)).save_pretrained(tmp_path / "narrow")
    proc = train(metaworld_dataset, tmp_path / "run", *TINY_QUEST, f"--policy.tokenizer_path={tmp_path / 'narrow'}",
                 "--steps=1", check=False)
    assert proc.returncode != 0 and "normalisation does not fit this dataset" in proc.stderr + proc.stdout
