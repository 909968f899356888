"""The `quest_vqbet` policy in-process: any observation mix through both stages, goals, autoregressive codes,
padding, cached rollouts, temporal ensembling, checkpoints, input and config errors, presets."""

from __future__ import annotations

import copy
from pathlib import Path

import draccus
import pytest
import torch
import yaml
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig
from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy
from tests.conftest import ACTION, CAMERAS, ENV_STATE, STATE, assert_seeded_sampling_survives_reloading, tiny_rvq

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "policy"
GOAL = {"observation.goal": PolicyFeature(FeatureType.STATE, (2, 5))}
N_OBS, CHUNK = 3, 4


def tiny_policy(inputs: dict, **overrides) -> QuestVQBeTPolicy:
    torch.manual_seed(0)
    sizes = dict(device="cpu", embed_dim=32, n_layers=1, n_heads=2, gpt_output_dim=32, head_hidden_dims=[32],
                 resnet_layers=1, num_keypoints=8, image_feature_dim=16, low_dim_feature_dim=16, n_obs_steps=N_OBS,
                 tokenizer_steps=1, tokenizer=tiny_rvq())
    if "observation.goal" in inputs:
        sizes["goal_features"] = ["observation.goal"]
    config = QuestVQBeTConfig(**{**sizes, **overrides})
    config.input_features, config.output_features = dict(inputs), dict(ACTION)
    return QuestVQBeTPolicy(config)


def observation(inputs: dict, batch: int = 2, steps: int | None = None, seed: int = 0) -> dict:
    generator = torch.Generator().manual_seed(seed)
    lead = (batch,) if steps is None else (batch, steps)
    return {key: torch.rand(*lead, *feature.shape, generator=generator) for key, feature in inputs.items()}


def training_batch(inputs: dict, batch: int = 4) -> dict:
    pad = torch.zeros(batch, N_OBS - 1 + CHUNK, dtype=torch.bool)
    pad[0, :2] = True  # the window starts before the episode
    pad[1, -2:] = True  # the chunk runs past its end
    return {**observation(inputs, batch, N_OBS), "action": torch.rand(batch, N_OBS - 1 + CHUNK, 3) * 2 - 1,
            "action_is_pad": pad}


def train_steps(policy: QuestVQBeTPolicy, batch: dict, steps: int) -> list[dict]:
    policy.train()
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    metrics = []
    for _ in range(steps):
        loss, step_metrics = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
        policy.update()
        assert torch.isfinite(loss)
        metrics.append(step_metrics)
    return metrics


@pytest.mark.parametrize("inputs", [STATE, ENV_STATE, {**CAMERAS, **STATE}, {**STATE, **GOAL},
                                    {**CAMERAS, **ENV_STATE, **GOAL}],
                         ids=["state", "env-state", "two-cameras", "state+goal", "cameras+goal"])
def test_any_observation_mix_trains_both_stages_and_acts(inputs):
    policy = tiny_policy(inputs)
    metrics = train_steps(policy, training_batch(inputs), 2)
    assert [m["stage"] for m in metrics] == [1, 2]
    assert "codebook_usage" in metrics[0] and {"code_loss", "offset_loss", "primary_code_accuracy"} <= set(metrics[1])
    policy.eval()
    policy.reset()
    actions = [policy.select_action(observation(inputs, seed=i)) for i in range(5)]
    assert all(a.shape == (2, 3) for a in actions)
    assert policy.predict_action_chunk(observation(inputs, steps=N_OBS)).shape == (2, CHUNK, 3)


def test_goal_changes_the_actions():
    policy = tiny_policy({**STATE, **GOAL}, temperature=0.0).eval()
    obs = observation({**STATE, **GOAL}, steps=N_OBS)
    other = {**obs, "observation.goal": obs["observation.goal"] + 1}
    assert policy.n_goal_tokens == 2
    assert not torch.allclose(policy.predict_action_chunk(obs), policy.predict_action_chunk(other))


def test_autoregressive_secondary_codes_train_and_sample():
    policy = tiny_policy(STATE, autoregressive_codes=True)
    train_steps(policy, training_batch(STATE), 2)
    policy.eval()
    assert policy.predict_action_chunk(observation(STATE, steps=N_OBS)).shape == (2, CHUNK, 3)


def test_stage2_trains_heads_trains_the_code_and_offset_heads_only():
    """Fine-tuning with stage2_trains="heads" changes the heads' weights and nothing before them, the tokenizer
    having trained in stage 1 as usual."""
    policy = tiny_policy(STATE, tokenizer_steps=1, stage2_trains="heads")
    batch = training_batch(STATE)
    train_steps(policy, batch, 1)  # stage 1: the tokenizer trains
    before = {name: p.detach().clone() for name, p in policy.named_parameters()}
    assert train_steps(policy, batch, 2)[-1]["stage"] == 2
    changed = {name for name, p in policy.named_parameters() if not torch.equal(p, before[name])}
    assert changed and all(name.startswith("heads.") for name in changed)
    assert any(name.startswith("heads.offset_head") for name in changed)
    everything = tiny_policy(STATE, tokenizer_steps=1)
    train_steps(everything, batch, 1)
    before = {name: p.detach().clone() for name, p in everything.named_parameters()}
    train_steps(everything, batch, 1)
    changed = {name for name, p in everything.named_parameters() if not torch.equal(p, before[name])}
    assert {"gpt", "observation_encoder", "heads"} <= {name.split(".")[0] for name in changed}
    with pytest.raises(ValueError, match="stage2_trains"):
        tiny_policy(STATE, stage2_trains="gpt")


def test_padded_window_positions_do_not_count():
    policy = tiny_policy(STATE)
    train_steps(policy, training_batch(STATE), 1)  # stage 1 (initialises the codebooks)
    policy.eval()
    batch = training_batch(STATE)
    batch["action_is_pad"][:] = False
    batch["action_is_pad"][0, :N_OBS] = True  # sample 0: every window position starts before the episode
    torch.manual_seed(0)
    loss, _ = policy.forward(batch)
    changed = copy.deepcopy(batch)
    changed["action"][0] += 3.0  # sample 0 only affects masked terms
    changed["observation.state"][0] += 3.0
    torch.manual_seed(0)
    torch.testing.assert_close(policy.forward(changed)[0], loss)


def test_cached_rollout_tokens_match_re_encoding_the_window():
    policy = tiny_policy({**CAMERAS, **STATE}, temperature=0.0, temporal_ensemble=False).eval()
    frames = [observation({**CAMERAS, **STATE}, seed=i) for i in range(5)]
    for frame in frames:
        action = policy.select_action(frame)
    window = {k: torch.stack([f[k] for f in frames[-N_OBS:]], dim=1) for k in frames[0]}
    torch.testing.assert_close(action, policy.predict_action_chunk(window)[:, 0])


def test_temporal_ensemble_averages_the_overlapping_chunks(monkeypatch):
    policy = tiny_policy(STATE).eval()
    calls = []

    def fake_predict(tokens, goal):  # chunk k says 10k + j about the step j after it
        calls.append(1)
        return (10.0 * (len(calls) - 1) + torch.arange(CHUNK, dtype=torch.float32)).view(1, CHUNK, 1).expand(2, -1, 3)

    monkeypatch.setattr(policy, "_predict", fake_predict)
    actions = [float(policy.select_action(observation(STATE))[0, 0]) for _ in range(6)]
    for step, action in enumerate(actions):
        recent = range(max(0, step - CHUNK + 1), step + 1)
        assert action == pytest.approx(sum(10.0 * k + (step - k) for k in recent) / len(recent))


def test_open_loop_execution_replans_every_n_action_steps(monkeypatch):
    policy = tiny_policy(STATE, temporal_ensemble=False, n_action_steps=2).eval()
    calls = []
    original = policy._predict
    monkeypatch.setattr(policy, "_predict", lambda tokens, goal: calls.append(1) or original(tokens, goal))
    for _ in range(5):
        policy.select_action(observation(STATE))
    assert len(calls) == 3


def test_save_load_gives_identical_actions_for_identical_seeds(tmp_path):
    inputs = {**CAMERAS, **STATE, **GOAL}
    policy = tiny_policy(inputs)
    train_steps(policy, training_batch(inputs), 2)
    policy.eval().save_pretrained(tmp_path / "ckpt")
    loaded = QuestVQBeTPolicy.from_pretrained(tmp_path / "ckpt").eval()
    assert_seeded_sampling_survives_reloading(policy, loaded, observation(inputs, steps=N_OBS))
    assert (tmp_path / "ckpt" / "tokenizer" / "model.safetensors").is_file()


@pytest.mark.parametrize(("key", "shape", "message"), [
    ("observation.state", (2, N_OBS, 6), r"batch\['observation.state'\] has shape \(2, 3, 6\)"),
    ("observation.images.front", (2, 32, 32), r"batch\['observation.images.front'\] has shape"),
])
def test_wrong_input_shapes_are_refused_naming_the_key(key, shape, message):
    policy = tiny_policy({**CAMERAS, **STATE}).eval()
    obs = observation({**CAMERAS, **STATE}, steps=N_OBS)
    obs[key] = torch.rand(shape)
    with pytest.raises(ValueError, match=message):
        policy.predict_action_chunk(obs)


def test_wrong_action_length_and_nan_are_refused():
    policy = tiny_policy(STATE)
    batch = training_batch(STATE)
    batch["action"] = batch["action"][:, :-1]
    with pytest.raises(ValueError, match=r"batch\['action'\] has shape \(4, 5, 3\); expected \(B, 6, 3\)"):
        policy.forward(batch)
    batch = training_batch(STATE)
    batch["observation.state"][0, 0, 0] = float("nan")
    policy.training_step.fill_(1)
    with pytest.raises(ValueError, match=r"batch\['observation.state'\] contains NaN"):
        policy.forward(batch)


def test_missing_observation_is_refused():
    policy = tiny_policy({**STATE, **GOAL}).eval()
    with pytest.raises(KeyError, match="observation.goal"):
        policy.select_action(observation(STATE))


@pytest.mark.parametrize(("inputs", "overrides", "message"), [
    (STATE, dict(goal_features=["observation.goal"]), "'observation.goal' is not an input feature"),
    (GOAL, dict(goal_features=["observation.goal"]), "at least one observation feature besides the goal"),
    (STATE, dict(n_action_steps=2), "temporal_ensemble averages predictions made at every step"),
    (STATE, dict(n_action_steps=5, temporal_ensemble=False), r"n_action_steps \(5\) must be between 1 and"),
    (STATE, dict(embed_dim=30, n_heads=4), r"embed_dim \(30\) must be divisible by policy.n_heads \(4\)"),
    (STATE, dict(temperature=-1.0), "temperature must be >= 0"),
])
def test_bad_policy_config_is_refused_naming_the_field(inputs, overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_policy(inputs, **overrides)


@pytest.mark.parametrize("name", ["quest_vqbet_pusht", "quest_vqbet_kitchen", "quest_vqbet_ant"])
def test_presets_build_a_policy(name):
    config = draccus.decode(PreTrainedConfig, yaml.safe_load((CONFIGS / f"{name}.yaml").read_text()))
    config.device = "cpu"
    config.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (20,))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
    policy = QuestVQBeTPolicy(config)
    assert policy.tokenizer.tokens_per_chunk == 2
    assert config.code_loss_weight * config.beta == pytest.approx({"quest_vqbet_ant": 3.0}.get(name, 0.5))
