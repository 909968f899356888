"""VQ-BeT (`quest_vqbet`) and its residual-VQ tokenizer: unit tests in-process, then the real `lerobot-train` /
`lerobot-eval` commands on data recorded from MetaWorld (next to LeRobot's own `vqbet`)."""

from __future__ import annotations

import copy
import shutil
from pathlib import Path

import draccus
import numpy as np
import pytest
import torch
import yaml
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import load_file

from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig
from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy
from lerobot_quest.tokenizers import ActionTokenizer, ResidualVQTokenizer, ResidualVQTokenizerConfig, make_tokenizer
from tests.conftest import assert_tokenizer_frozen, eval_on_metaworld, load_json, run_cli, train

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "policy"

# Tiny sizes: both stages of every run take seconds. The rvq fields need the tokenizer type on the CLI.
TINY_RVQ = ["--policy.tokenizer.type=rvq", "--policy.tokenizer.chunk_size=4", "--policy.tokenizer.hidden_dim=32",
            "--policy.tokenizer.latent_dim=16", "--policy.tokenizer.codebook_size=8"]
TINY_VQBET = ["--policy.type=quest_vqbet", "--policy.device=cpu", "--policy.push_to_hub=false",
              "--policy.embed_dim=32", "--policy.n_layers=1", "--policy.n_heads=2", "--policy.gpt_output_dim=32",
              "--policy.head_hidden_dims=[32]", "--policy.n_obs_steps=3", "--policy.resnet_layers=1",
              "--policy.num_keypoints=8", "--policy.image_feature_dim=16", "--policy.low_dim_feature_dim=16",
              *TINY_RVQ]

CAMERAS = {"observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
           "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))}
STATE = {"observation.state": PolicyFeature(FeatureType.STATE, (5,))}
ENV_STATE = {"observation.environment_state": PolicyFeature(FeatureType.ENV, (7,))}
GOAL = {"observation.goal": PolicyFeature(FeatureType.STATE, (2, 5))}
ACTION = {"action": PolicyFeature(FeatureType.ACTION, (3,))}
N_OBS, CHUNK = 3, 4


# ---- helpers ---------------------------------------------------------------------------------------------


def tiny_tokenizer(**overrides) -> ResidualVQTokenizer:
    sizes = dict(action_dim=3, chunk_size=CHUNK, hidden_dim=32, latent_dim=16, codebook_size=8)
    return make_tokenizer(ResidualVQTokenizerConfig(**{**sizes, **overrides}))


def tiny_policy(inputs: dict, **overrides) -> QuestVQBeTPolicy:
    torch.manual_seed(0)
    sizes = dict(device="cpu", embed_dim=32, n_layers=1, n_heads=2, gpt_output_dim=32, head_hidden_dims=[32],
                 resnet_layers=1, num_keypoints=8, image_feature_dim=16, low_dim_feature_dim=16, n_obs_steps=N_OBS,
                 tokenizer_steps=1, tokenizer=ResidualVQTokenizerConfig(chunk_size=CHUNK, hidden_dim=32, latent_dim=16,
                                                                       codebook_size=8))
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


def metaworld_chunks(dataset_root: Path, chunk_size: int) -> tuple[torch.Tensor, dict]:
    """Every full action chunk inside an episode of a recorded dataset, and the dataset's action stats."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root)
    columns = dataset.hf_dataset.with_format("numpy")
    actions = torch.from_numpy(np.stack(columns["action"])).float()
    episodes = torch.from_numpy(np.asarray(columns["episode_index"]))
    starts = [i for i in range(len(actions) - chunk_size + 1) if episodes[i] == episodes[i + chunk_size - 1]]
    return torch.stack([actions[i: i + chunk_size] for i in starts]), dataset.meta.stats["action"]


def write_metaworld(root: Path, tasks: list[str], episodes: int, obs_type: str, goal_frames: int = 0) -> Path:
    """Record expert episodes; `goal_frames` > 0 adds `observation.goal`: the last goal_frames states of the
    episode, written into every frame (how a dataset provides goals)."""
    from lerobot_quest.data.metaworld import metaworld_episodes, metaworld_features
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


# ---- residual-VQ tokenizer -------------------------------------------------------------------------------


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


# ---- policy in-process -----------------------------------------------------------------------------------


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
    obs = observation(inputs, steps=N_OBS)
    torch.manual_seed(11)
    expected = policy.predict_action_chunk(obs)
    torch.manual_seed(11)
    assert torch.equal(loaded.predict_action_chunk(obs), expected)
    torch.manual_seed(12)
    assert not torch.equal(loaded.predict_action_chunk(obs), expected)  # sampling is really stochastic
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


# ---- real commands ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained_vqbet(tmp_path_factory, metaworld_dataset) -> Path:
    """Both stages through lerobot-train (3 + 3 steps), checkpoints at 2, 4 and 6; the log is kept in train.log."""
    out = tmp_path_factory.mktemp("runs") / "quest_vqbet"
    proc = train(metaworld_dataset, out, *TINY_VQBET, "--steps=6", "--save_freq=2", "--policy.tokenizer_steps=3")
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

    overall = eval_on_metaworld(final, tmp_path / "eval")
    assert overall["n_episodes"] == 2 and 0.0 <= overall["pc_success"] <= 100.0


def test_resume_across_the_stage_switch_matches_an_uninterrupted_run(trained_vqbet, tmp_path):
    """Cut the run back to step 2 (stage 1 of 3 steps) and resume: the phase comes from the checkpoint, the
    resumed run switches stage at step 3 and ends bit-identical (LeRobot's vqbet restarts its VQ phase)."""
    run = tmp_path / "run"
    shutil.copytree(trained_vqbet, run, symlinks=True)
    checkpoints = run / "checkpoints"
    expected = load_file(checkpoints / "000006" / "pretrained_model" / "model.safetensors")
    for step_dir in checkpoints.iterdir():
        if step_dir.name not in ("000002", "last"):
            shutil.rmtree(step_dir)
    (checkpoints / "last").unlink()
    (checkpoints / "last").symlink_to("000002")
    proc = run_cli("lerobot-train", "--resume=true", f"--output_dir={run}",
                   f"--config_path={checkpoints / 'last' / 'pretrained_model' / 'train_config.json'}")
    assert "stage:2.000" in proc.stdout + proc.stderr
    resumed = load_file(checkpoints / "000006" / "pretrained_model" / "model.safetensors")
    assert int(resumed["training_step"]) == 6
    for key, value in expected.items():
        torch.testing.assert_close(resumed[key], value, msg=f"{key} differs after resuming at step 2")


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
    proc = train(metaworld_dataset, tmp_path / "run", *TINY_VQBET, f"--policy.tokenizer_path={tokenizer_dir}",
                 "--steps=2", "--save_freq=2")
    assert "stage:1.000" not in proc.stdout + proc.stderr
    assert_tokenizer_frozen(tokenizer_dir, tmp_path / "run")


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
