"""VQ-BeT's residual-VQ tokenizer (`rvq`): code layout, EMA codebook updates, padding, gradients, precision,
dead codes on real MetaWorld chunks, persistence and config errors."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_quest.tokenizers import ActionTokenizer, ResidualVQTokenizer, ResidualVQTokenizerConfig, make_tokenizer
from tests.conftest import load_json, tiny_rvq

CHUNK = 4


def tiny_tokenizer(**overrides) -> ResidualVQTokenizer:
    return make_tokenizer(tiny_rvq(action_dim=3, **overrides))


def metaworld_chunks(dataset_root: Path, chunk_size: int) -> tuple[torch.Tensor, dict]:
    """Every full action chunk inside an episode of a recorded dataset, and the dataset's action stats."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root)
    columns = dataset.hf_dataset.with_format("numpy")
    actions = torch.from_numpy(np.stack(columns["action"])).float()
    episodes = torch.from_numpy(np.asarray(columns["episode_index"]))
    starts = [i for i in range(len(actions) - chunk_size + 1) if episodes[i] == episodes[i + chunk_size - 1]]
    return torch.stack([actions[i: i + chunk_size] for i in starts]), dataset.meta.stats["action"]



def test_tokenizer_codes_are_in_range_and_block_major():
    tokenizer = tiny_tokenizer(chunk_size=8, block_size=4, num_quantizers=2).train()
    actions = torch.rand(16, 8, 3) * 2 - 1
    tokenizer.compute_loss(actions)  # initialises the codebooks
    tokenizer.eval()
    assert (tokenizer.tokens_per_chunk, tokenizer.codebook_size) == (4, 8)
    assert tokenizer.token_layers == [0, 1, 0, 1]
    codes = tokenizer.encode(actions)
    assert codes.shape == (16, 4) and codes.dtype == torch.long
    assert int(codes.min()) >= 0 and int(codes.max()) < 8
    # Order (block0 layer0, block0 layer1, block1 layer0, block1 layer1): swapping the blocks swaps code pairs.
    swapped = torch.cat([actions[:, 4:], actions[:, :4]], dim=1)
    assert torch.equal(tokenizer.encode(swapped), codes[:, [2, 3, 0, 1]])
    assert tokenizer.decode(codes).shape == (16, 8, 3)
    with pytest.raises(ValueError, match=r"codes must lie in \[0, 8\)"):
        tokenizer.decode(torch.full((1, 4), 8))
    with pytest.raises(ValueError, match=r"tokenizer expects actions of shape \(B, 8, 3\)"):
        tokenizer.encode(torch.zeros(2, 5, 3))


def test_ema_moves_codebooks_in_train_mode_only():
    tokenizer = tiny_tokenizer(kmeans_init=False, dead_code_threshold=0.0)
    actions = torch.rand(32, CHUNK, 3) * 2 - 1
    before = tokenizer.codebooks.clone()
    tokenizer.eval()
    tokenizer.compute_loss(actions)
    tokenizer.train()
    tokenizer.encode(actions)  # encoding never updates the codebooks, whatever the mode
    assert torch.equal(tokenizer.codebooks, before)
    tokenizer.compute_loss(actions)
    assert not torch.allclose(tokenizer.codebooks, before)


def test_padded_blocks_take_no_part_in_the_ema_update():
    valid = torch.rand(16, CHUNK, 3) * 2 - 1
    garbage = torch.full((16, CHUNK, 3), 5.0)
    pad = torch.cat([torch.zeros(16, CHUNK, dtype=torch.bool), torch.ones(16, CHUNK, dtype=torch.bool)])
    torch.manual_seed(0)
    clean = tiny_tokenizer(kmeans_init=False, dead_code_threshold=0.0).train()
    polluted = copy.deepcopy(clean)
    clean_loss, _ = clean.compute_loss(valid)
    polluted_loss, _ = polluted.compute_loss(torch.cat([valid, garbage]), pad)
    torch.testing.assert_close(polluted.codebooks, clean.codebooks)
    torch.testing.assert_close(polluted_loss, clean_loss)


def test_gradients_pass_straight_through_the_quantiser():
    """The authors' straight-through estimator (each residual layer passes the gradient on unchanged), not the
    library's default rotation trick, whose |code| / |residual| scaling exploded gradients on layer 2."""
    tokenizer = tiny_tokenizer().train()
    latents = torch.randn(8, 1, 16, requires_grad=True)
    quantized, _ = tokenizer.quantize_latents(latents)
    weights = torch.randn_like(quantized)
    (quantized * weights).sum().backward()
    torch.testing.assert_close(latents.grad, tokenizer.config.num_quantizers * weights)


def test_quantisers_stay_float32_under_autocast():
    tokenizer = tiny_tokenizer().train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = tokenizer.compute_loss(torch.rand(8, CHUNK, 3))
    loss.backward()
    assert tokenizer.codebooks.dtype == torch.float32 and torch.isfinite(loss)


@pytest.mark.slow
def test_dead_code_remedy_keeps_over_90_percent_of_codes_in_use(metaworld_dataset):
    """Stage 1 on real MetaWorld chunks: k-means init + revival use >= 90% of every layer's codes and more than
    the authors' setting (random init, no revival), which leaves codes dead."""
    from lerobot_quest.tokenizers.normalization import ActionNormalization

    chunks, stats = metaworld_chunks(metaworld_dataset, 5)
    usage = {}
    for name, remedy in {"remedy": {}, "none": dict(kmeans_init=False, dead_code_threshold=0.0)}.items():
        torch.manual_seed(0)
        tokenizer = make_tokenizer(ResidualVQTokenizerConfig(
            action_dim=4, chunk_size=5, normalization=ActionNormalization.from_stats(stats), **remedy)).train()
        optimizer = torch.optim.Adam(tokenizer.parameters(), lr=1e-3, weight_decay=1e-4)
        generator = torch.Generator().manual_seed(0)
        for _ in range(200):
            loss, _ = tokenizer.compute_loss(chunks[torch.randint(0, len(chunks), (64,), generator=generator)])
            loss.backward()
            optimizer.step()
            optimizer.zero_grad()
        codes = tokenizer.eval().encode(chunks)
        usage[name] = [codes[:, layer].unique().numel() / 16 for layer in range(2)]
    assert min(usage["remedy"]) >= 0.9, usage
    assert sum(usage["remedy"]) > sum(usage["none"]), usage


def test_tokenizer_save_load_round_trip(tmp_path):
    tokenizer = tiny_tokenizer(chunk_size=8, block_size=2).train()
    actions = torch.rand(8, 8, 3)
    tokenizer.compute_loss(actions)
    tokenizer.save_pretrained(tmp_path / "tok")
    loaded = ActionTokenizer.from_pretrained(tmp_path / "tok")
    assert isinstance(loaded, ResidualVQTokenizer) and loaded.config.block_size == 2
    assert load_json(tmp_path / "tok" / "config.json")["type"] == "rvq"
    tokenizer.eval()
    codes = tokenizer.encode(actions)
    assert torch.equal(loaded.encode(actions), codes)
    torch.testing.assert_close(loaded.decode(codes), tokenizer.decode(codes))


@pytest.mark.parametrize(("overrides", "message"), [
    (dict(chunk_size=10, block_size=4), r"chunk_size \(10\) must be divisible by tokenizer.block_size \(4\)"),
    (dict(codebook_size=1), "codebook_size must be >= 2"),
    (dict(ema_decay=1.0), r"ema_decay must be in \(0, 1\)"),
    (dict(dead_code_threshold=1.5), r"dead_code_threshold must be in \[0, 1\)"),
])
def test_bad_tokenizer_config_is_refused_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_tokenizer(**overrides)
