"""The FSQ skill tokenizer: causality, code range, decoder masking, persistence, config errors."""

from __future__ import annotations

import pytest
import torch

from lerobot_quest.tokenizers import ActionTokenizer, FSQSkillTokenizer, FSQTokenizerConfig


def make(**overrides) -> FSQSkillTokenizer:
    torch.manual_seed(0)
    config = FSQTokenizerConfig(action_dim=3, hidden_dim=32, n_heads=2, encoder_layers=2, decoder_layers=2,
                                **overrides)
    return FSQSkillTokenizer(config).eval()


def test_paper_defaults():
    tokenizer = FSQSkillTokenizer(FSQTokenizerConfig(action_dim=7))
    assert (tokenizer.chunk_size, tokenizer.tokens_per_chunk, tokenizer.codebook_size) == (32, 8, 1000)


@pytest.mark.parametrize("block", range(8))
def test_codes_of_a_prefix_ignore_later_actions(block: int):
    tokenizer = make()
    actions = torch.rand(4, 32, 3) * 2 - 1
    changed = actions.clone()
    last_step = (block + 1) * 4 - 1  # code `block` summarises actions 0..last_step
    changed[:, last_step + 1:] = torch.rand_like(changed[:, last_step + 1:]) * 2 - 1
    codes, changed_codes = tokenizer.encode(actions), tokenizer.encode(changed)
    assert torch.equal(codes[:, : block + 1], changed_codes[:, : block + 1])
    if block < 7:  # and the encoder is not blind: later codes do see the change
        assert not torch.equal(codes[:, block + 1:], changed_codes[:, block + 1:])


def test_every_action_reaches_the_encoder():
    tokenizer = make()
    actions = torch.zeros(1, 32, 3)
    changed = actions.clone()
    changed[:, -1] = 1.0
    assert not torch.allclose(tokenizer._latents(actions), tokenizer._latents(changed))


def test_codes_in_range_and_round_trip_through_indices():
    tokenizer = make()
    codes = tokenizer.encode(torch.randn(16, 32, 3) * 3)
    assert codes.dtype == torch.long and codes.shape == (16, 8)
    assert int(codes.min()) >= 0 and int(codes.max()) < tokenizer.codebook_size
    quantized = tokenizer.quantized(torch.randn(16, 32, 3))
    assert torch.allclose(tokenizer.decode(tokenizer.encode(torch.zeros(1, 32, 3))),
                          tokenizer.decode_latents(tokenizer.quantized(torch.zeros(1, 32, 3))), atol=1e-5)
    assert quantized.shape == (16, 8, 32)


def test_decoded_action_does_not_depend_on_later_queries():
    tokenizer = make()
    quantized = tokenizer.quantized(torch.rand(2, 32, 3))
    full = tokenizer.decode_latents(quantized)
    for t in (1, 9, 20):
        assert torch.allclose(tokenizer.decode_latents(quantized, n_steps=t), full[:, :t], atol=1e-5)


def test_block_causal_decoder_prefix_ignores_later_actions():
    tokenizer = make(decoder_cross_attention="block_causal")
    actions = torch.rand(2, 32, 3)
    changed = actions.clone()
    changed[:, 12:] = -actions[:, 12:]  # blocks 0..2 (actions 0..11) untouched
    decoded, decoded_changed = tokenizer.decode(tokenizer.encode(actions)), tokenizer.decode(tokenizer.encode(changed))
    assert torch.allclose(decoded[:, :12], decoded_changed[:, :12], atol=1e-6)
    assert not torch.allclose(decoded[:, 12:], decoded_changed[:, 12:])


def test_loss_ignores_padded_steps():
    tokenizer = make(decoder_cross_attention="block_causal")  # so valid steps see only codes of valid blocks
    actions = torch.rand(2, 32, 3)
    pad = torch.zeros(2, 32, dtype=torch.bool)
    pad[:, 20:] = True
    loss, metrics = tokenizer.compute_loss(actions, pad)
    corrupted = actions.clone()
    corrupted[:, 20:] = 100.0  # padded steps lie past the episode end: their values must not count
    loss_corrupted, _ = tokenizer.compute_loss(corrupted, pad)
    assert torch.isclose(loss, loss_corrupted)


def test_codebook_usage_is_the_share_of_codes_used():
    tokenizer = make()
    actions = torch.rand(6, 32, 3) * 2 - 1
    _, metrics = tokenizer.compute_loss(actions)
    used = len(tokenizer.encode(actions).unique())
    assert 1 < used < tokenizer.codebook_size and metrics["codebook_usage"] == used / tokenizer.codebook_size


def test_save_load_round_trip(tmp_path):
    tokenizer = make()
    tokenizer.save_pretrained(tmp_path / "tok")
    loaded = ActionTokenizer.from_pretrained(tmp_path / "tok")
    assert isinstance(loaded, FSQSkillTokenizer) and loaded.config == tokenizer.config
    actions = torch.rand(3, 32, 3)
    codes = tokenizer.encode(actions)
    assert torch.equal(loaded.encode(actions), codes)
    assert torch.equal(loaded.decode(codes), tokenizer.decode(codes))


def test_unknown_format_version_is_refused(tmp_path):
    make().save_pretrained(tmp_path / "tok")
    config = tmp_path / "tok" / "config.json"
    config.write_text(config.read_text().replace('"format_version": 1', '"format_version": 99'))
    with pytest.raises(ValueError, match=r"tokenizer format version 99 is not supported by this lerobot_quest \(which "
                                         r"reads version 1\)"):
        ActionTokenizer.from_pretrained(tmp_path / "tok")


@pytest.mark.parametrize(("overrides", "message"), [
    ({"chunk_size": 30}, "chunk_size .30. must be divisible by tokenizer.downsample_factor .4."),
    ({"downsample_factor": 3, "chunk_size": 30}, "power of two"),
    ({"fsq_levels": [1, 5]}, "fsq_levels"),
    ({"decoder_cross_attention": "sideways"}, "decoder_cross_attention"),
])
def test_bad_config_is_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        FSQSkillTokenizer(FSQTokenizerConfig(action_dim=2, **overrides))


def test_wrong_action_shape_is_refused():
    with pytest.raises(ValueError, match=r"\(B, 32, 3\)"):
        make().encode(torch.zeros(2, 16, 3))
