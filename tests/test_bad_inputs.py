"""Bad inputs and injected faults: each is refused with a sentence naming what is wrong (field, file, flag or
feature), or handled correctly, and nothing that was there before is lost."""

from __future__ import annotations

import importlib.metadata
import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

from lerobot_quest.data import convert as convert_cli
from lerobot_quest.data.convert.inputs import ConvertInputError
from lerobot_quest.data.convert.minari_kitchen import MinariKitchenConvertConfig, convert_minari_kitchen
from lerobot_quest.data.generate import main as generate_main
from lerobot_quest.data.writer import OWNER_FILE, write_dataset
from lerobot_quest.optim import TwoStageCosineSchedulerConfig
from lerobot_quest.policies.quest.configuration_quest import QuestConfig
from lerobot_quest.policies.quest.modeling_quest import QuestPolicy
from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig
from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy
from lerobot_quest.tokenizers import ActionTokenizer, make_tokenizer
from lerobot_quest.tokenizers import cli as tokenizer_cli
from lerobot_quest.tokenizers.normalization import ActionNormalization
from lerobot_quest.tokenizers.pretrained import load_frozen_tokenizer
from tests.conftest import BIN, TINY_QUEST, run_cli, tiny_fsq, tiny_rvq, train
from tests.test_convert import write_ant, write_minari_kitchen

STATE = {"observation.state": PolicyFeature(FeatureType.STATE, (3,)),
         "observation.environment_state": PolicyFeature(FeatureType.ENV, (4,))}
ACTION = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
FEATURES = {"observation.state": {"dtype": "float32", "shape": (3,), "names": None},
            "observation.environment_state": {"dtype": "float32", "shape": (4,), "names": None},
            "action": {"dtype": "float32", "shape": (2,), "names": None}}


TOKENIZERS = {"fsq": tiny_fsq, "rvq": tiny_rvq}


def tokenizer(kind: str) -> ActionTokenizer:
    torch.manual_seed(0)
    return make_tokenizer(TOKENIZERS[kind](action_dim=2)).eval()


def policy_config(kind: str, inputs: dict = STATE, **overrides):
    sizes = dict(device="cpu", embed_dim=32, n_layers=1, n_heads=2, low_dim_feature_dim=16)
    if kind == "quest":
        config = QuestConfig(**{**sizes, "n_action_steps": 4, "tokenizer": tiny_fsq(), **overrides})
    else:
        config = QuestVQBeTConfig(**{**sizes, "n_obs_steps": 2, "gpt_output_dim": 32, "head_hidden_dims": [32],
                                     "tokenizer": tiny_rvq(), **overrides})
    config.input_features, config.output_features = dict(inputs), dict(ACTION)
    return config


POLICIES = {"quest": QuestPolicy, "quest_vqbet": QuestVQBeTPolicy}


def make_policy(kind: str, dataset_meta=None, **overrides):
    torch.manual_seed(0)
    return POLICIES[kind](policy_config(kind, **overrides), dataset_meta=dataset_meta)


def training_batch(policy, batch: int = 3) -> dict:
    config = policy.config
    n_obs, n_actions = config.n_obs_steps, len(config.action_delta_indices)
    out = {key: torch.rand(batch, n_obs, *feature.shape) for key, feature in config.input_features.items()}
    out["action"] = torch.rand(batch, n_actions, 2) * 2 - 1
    out["action_is_pad"] = torch.zeros(batch, n_actions, dtype=torch.bool)
    out["task"] = ["t"] * batch
    return out


def episodes(n: int = 2, length: int = 12, inf_at: tuple[int, int] | None = None, state_dim: int = 3):
    rng = np.random.default_rng(0)
    for e in range(n):
        action = rng.uniform(-1, 1, (length, 2)).astype(np.float32)
        if inf_at is not None and inf_at[0] == e:
            action[inf_at[1], 1] = np.inf
        yield [{"observation.state": rng.normal(size=state_dim).astype(np.float32),
                "observation.environment_state": rng.normal(size=4).astype(np.float32), "action": action[t],
                "task": "t"} for t in range(length)]


def small_dataset(root: Path, **kwargs) -> Path:
    features = dict(FEATURES)
    if "state_dim" in kwargs:
        features["observation.state"] = {**features["observation.state"], "shape": (kwargs["state_dim"],)}
    write_dataset(root, f"local/{root.name}", fps=10, features=features, episodes=episodes(**kwargs))
    return root


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` and its bytes: what must still be there, unchanged."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def inf_dataset(tmp_path_factory) -> Path:
    """A dataset whose actions hold one inf (episode 1, frame 5)."""
    return small_dataset(tmp_path_factory.mktemp("inf") / "inf_action", inf_at=(1, 5))


@pytest.fixture(scope="module")
def saved_tokenizer(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("tok") / "fsq"
    tok = tokenizer("fsq")
    tok.config.normalization = ActionNormalization(min=[-1.0, -1.0], max=[1.0, 1.0])
    tok.save_pretrained(folder)
    return folder


def copy_tree(source: Path, target: Path) -> Path:
    import shutil

    return Path(shutil.copytree(source, target))


# ---- tokenizers: non-finite actions, codes out of range ------------------------------------------------------

@pytest.mark.parametrize("value", [float("nan"), float("inf")], ids=["nan", "inf"])
@pytest.mark.parametrize("kind", list(TOKENIZERS))
def test_encode_refuses_non_finite_actions(kind, value):
    tok = tokenizer(kind)
    actions = torch.zeros(2, tok.chunk_size, 2)
    actions[1, 3, 1] = value
    with pytest.raises(ValueError, match=rf"actions contain NaN or inf values \(first at chunk 1, step 3, action\[1\]"):
        tok.encode(actions)


@pytest.mark.parametrize("bad", [1000, -1, 10 ** 9], ids=["1000", "-1", "1e9"])
@pytest.mark.parametrize("kind", list(TOKENIZERS))
def test_decode_refuses_codes_outside_the_codebook(kind, bad):
    tok = make_tokenizer(tiny_fsq(action_dim=2, fsq_levels=[8, 5, 5, 5]) if kind == "fsq" else tiny_rvq(action_dim=2))
    codes = torch.zeros(1, tok.tokens_per_chunk, dtype=torch.long)
    codes[0, -1] = bad  # FSQ [8, 5, 5, 5] has 1000 codes: 1000 used to decode as code 0
    with pytest.raises(ValueError, match=rf"codes must lie in \[0, {tok.codebook_size}\)"):
        tok.decode(codes)


@pytest.mark.parametrize("kind", list(TOKENIZERS))
def test_decode_refuses_float_codes(kind):
    tok = tokenizer(kind)
    with pytest.raises(ValueError, match=rf"{kind} tokenizer decodes integer codes, got a torch.float32 tensor"):
        tok.decode(torch.zeros(1, tok.tokens_per_chunk))


# ---- tokenizers: loading ---------------------------------------------------------------------------------------

def test_missing_folder_is_no_such_folder_and_never_looked_up_on_the_hub():
    # The whole message: the Hub fallback's would go on with "could not be fetched from the Hugging Face Hub".
    with pytest.raises(FileNotFoundError, match=r"^no such tokenizer folder: /no/such/dir$"):
        ActionTokenizer.from_pretrained("/no/such/dir")


def test_relative_missing_folder_that_looks_like_a_hub_id_says_both(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"no such tokenizer folder: outputs/tok, and 'outputs/tok' could not "
                                                r"be fetched from the Hugging Face Hub"):
        ActionTokenizer.from_pretrained("outputs/tok")


def test_a_policy_folder_is_named_as_such(tmp_path):
    policy = make_policy("quest")
    policy.save_pretrained(tmp_path / "pretrained_model")
    with pytest.raises(ValueError, match=r"is a 'quest' policy checkpoint, not an action tokenizer; its tokenizer "
                                         r"is in .*pretrained_model/tokenizer"):
        load_frozen_tokenizer(str(tmp_path / "pretrained_model"), policy.config.tokenizer)
    assert ActionTokenizer.from_pretrained(tmp_path / "pretrained_model" / "tokenizer").action_dim == 2


@pytest.mark.parametrize("damage", ["empty", "zeroed", "truncated"])
def test_damaged_tokenizer_weights_name_the_file(saved_tokenizer, tmp_path, damage):
    folder = copy_tree(saved_tokenizer, tmp_path / "tok")
    weights = folder / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes({"empty": b"", "zeroed": bytes(len(data)), "truncated": data[: len(data) // 2]}[damage])
    with pytest.raises(ValueError, match=rf"{re.escape(str(weights))}: cannot read the tokenizer weights \(\d+ bytes; the file is "
                                         r"empty, truncated or damaged"):
        ActionTokenizer.from_pretrained(folder)


def test_missing_tokenizer_weights_name_the_file(saved_tokenizer, tmp_path):
    folder = copy_tree(saved_tokenizer, tmp_path / "tok")
    (folder / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=re.escape(f"tokenizer weights not found: {folder / 'model.safetensors'}")):
        ActionTokenizer.from_pretrained(folder)


def test_non_finite_tokenizer_weights_are_refused_as_frozen_tokenizer(saved_tokenizer, tmp_path):
    from safetensors.torch import load_file, save_file

    folder = copy_tree(saved_tokenizer, tmp_path / "tok")
    weights = load_file(folder / "model.safetensors")
    weights["action_head.weight"][0, 0] = float("nan")
    save_file(weights, folder / "model.safetensors")
    config = policy_config("quest")
    config.tokenizer_path = str(folder)
    with pytest.raises(ValueError, match=r"weight 'action_head.weight' holds 1 NaN or inf value"):
        QuestPolicy(config)


def test_non_finite_normalisation_in_a_saved_tokenizer_is_refused(saved_tokenizer, tmp_path):
    folder = copy_tree(saved_tokenizer, tmp_path / "tok")
    raw = json.loads((folder / "config.json").read_text())
    raw["normalization"]["max"][1] = float("inf")
    (folder / "config.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"config.json: tokenizer.normalization: max\[1\] is inf \(not finite\)"):
        ActionTokenizer.from_pretrained(folder)


def test_frozen_tokenizer_with_another_chunk_length_is_refused(saved_tokenizer):
    expected = tiny_fsq(action_dim=2, chunk_size=16)
    with pytest.raises(ValueError, match=rf"tokenizer {re.escape(str(saved_tokenizer))} encodes chunks of 8 actions "
                                         r"but policy.tokenizer.chunk_size is 16; pass "
                                         r"--policy.tokenizer.chunk_size=8"):
        load_frozen_tokenizer(str(saved_tokenizer), expected)


@pytest.mark.parametrize(("data_min", "data_max", "refused"), [
    ([-1.19, 0.0], [1.0, 2.19], None),  # within 10 % of each range ([-1, 1], [0, 2]): fits
    ([-1.21, 0.0], [1.0, 2.0], 0), ([-1.0, 0.0], [1.0, 2.21], 1), ([-1.0, -0.21], [1.0, 2.0], 1)])
def test_a_frozen_tokenizer_fits_actions_within_a_tenth_of_its_range(data_min, data_max, refused):
    normalization = ActionNormalization(min=[-1.0, 0.0], max=[1.0, 2.0])
    stats = {"min": np.array(data_min), "max": np.array(data_max)}
    if refused is None:
        normalization.check_fits(stats, "tok")
        return
    with pytest.raises(ValueError, match=rf"tok: the dataset's action\[{refused}\] spans .* outside the range the "
                                         r"tokenizer was trained on .*its normalisation does not fit this dataset"):
        normalization.check_fits(stats, "tok")


def test_non_finite_action_stats_are_refused_by_the_tokenizer_normalisation():
    stats = {"min": np.array([-1.0, -1.0]), "max": np.array([1.0, np.inf]), "mean": np.zeros(2),
             "std": np.array([1.0, np.nan])}
    with pytest.raises(ValueError, match=r"statistics of 'action': max\[1\] is inf"):
        ActionNormalization.from_stats(stats)


# ---- the tokenizer CLI -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("flag", ["--steps=0", "--batch_size=0"])
def test_tokenizer_cli_refuses_a_run_that_trains_nothing(tmp_path, capsys, flag):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        tokenizer_cli.main(["train", "--dataset.repo_id=local/none", f"--output_dir={out}", flag])
    name = flag.split("=")[0]
    assert f"{name} must be >= 1, got 0 (the tokenizer would be saved untrained)" in str(exit_info.value.code)
    assert not out.exists()  # nothing was written


@pytest.mark.parametrize("flag", ["--log_freq=0", "--val_freq=0", "--save_freq=-1"])
def test_tokenizer_cli_refuses_frequencies_below_one(tmp_path, flag):
    out = tmp_path / "run"
    name, value = flag.split("=")
    with pytest.raises(SystemExit, match=rf"lerobot-quest-tokenizer train: {name} must be >= 1, got {value}$"):
        tokenizer_cli.main(["train", "--dataset.repo_id=local/none", f"--output_dir={out}", flag])
    assert not out.exists()


def test_tokenizer_cli_refuses_a_dataset_with_inf_actions(inf_dataset, tmp_path):
    before = snapshot(inf_dataset)
    out = tmp_path / "run"
    # Episode 1 frame 5 of episodes of 12 frames: frame 17 of the dataset.
    with pytest.raises(SystemExit, match=r"lerobot-quest-tokenizer train: the dataset's 'action' contains NaN or inf "
                                         r"\(first at frame 17\)"):
        tokenizer_cli.main(["train", f"--dataset.repo_id=local/{inf_dataset.name}", f"--dataset.root={inf_dataset}",
                            f"--output_dir={out}", "--steps=2", "--batch_size=2"])
    assert not out.exists() and snapshot(inf_dataset) == before


@pytest.mark.parametrize("argv", [["train", "--help"], ["plot", "--help"], *([fmt, "--help"] for fmt in (
    "libero", "vqbet-kitchen", "minari-kitchen", "vqbet-ant", "pusht-zarr"))], ids=lambda argv: argv[0])
def test_every_subcommand_help_exits_zero(argv, capsys):
    main = tokenizer_cli.main if argv[0] in ("train", "plot") else convert_cli.main
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code in (0, None) and "usage" in capsys.readouterr().out.lower()


@pytest.mark.slow
def test_every_console_script_has_help_that_exits_zero():
    """Each console script of the package, called as its wrapper calls it (the entry point's function with
    `--help`), all in one interpreter so LeRobot is imported once."""
    scripts = importlib.metadata.distribution("lerobot_policy_quest").entry_points.select(group="console_scripts")
    assert {s.name for s in scripts} >= {"lerobot-quest-generate", "lerobot-quest-tokenizer", "lerobot-quest-convert",
                                         "lerobot-quest-libero-setup", "lerobot-quest-policy-server"}
    assert all((BIN / s.name).is_file() for s in scripts)
    code = f"""import contextlib, importlib.metadata, io, json, sys
ends = {{}}
for script in importlib.metadata.distribution("lerobot_policy_quest").entry_points.select(group="console_scripts"):
    sys.argv, out = [script.name, "--help"], io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            script.load()()
        code = "returned"
    except SystemExit as error:
        code = error.code
    ends[script.name] = [code, "usage" in out.getvalue().lower()]
print(json.dumps(ends))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ends = json.loads(proc.stdout.strip().splitlines()[-1])
    assert ends == {s.name: [0, True] for s in scripts}, ends


def test_unknown_subcommand_is_named():
    with pytest.raises(SystemExit, match="unknown format 'zarr'"):
        convert_cli.main(["zarr", "--input=x"])


# ---- two-stage schedule ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", list(POLICIES))
def test_tokenizer_steps_not_below_steps_is_refused(kind):
    config = policy_config(kind, tokenizer_steps=10)
    optimizer = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))])
    with pytest.raises(ValueError, match=r"--policy.tokenizer_steps \(10\) must be smaller than --steps \(10\)"):
        config.get_scheduler_preset().build(optimizer, 10)
    TwoStageCosineSchedulerConfig(stage1_steps=10).build(optimizer, 11)  # one prior step: fine


# ---- LeRobot's policy contract -----------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", list(POLICIES))
def test_policy_builds_from_its_config_alone_and_round_trips(kind, tmp_path):
    policy = make_policy(kind)  # no dataset metadata: no task list, no statistics
    policy.save_pretrained(tmp_path)
    loaded = POLICIES[kind].from_pretrained(tmp_path, config=policy.config)
    for (name, a), b in zip(policy.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    loaded.reset()
    assert loaded.select_action({k: torch.zeros(2, *f.shape) for k, f in STATE.items()} | {"task": ["a", "b"]}
                                ).shape == (2, 2)


@pytest.mark.parametrize("kind", list(POLICIES))
def test_config_annotation_is_the_config_class(kind):
    cls = POLICIES[kind]
    assert inspect.signature(cls.__init__).parameters["config"].annotation is cls.config_class


# ---- non-finite statistics and losses ----------------------------------------------------------------------------

@pytest.mark.parametrize("kind", list(POLICIES))
def test_non_finite_dataset_statistics_are_refused_when_the_policy_is_built(inf_dataset, kind):
    before = snapshot(inf_dataset)
    meta = LeRobotDatasetMetadata(f"local/{inf_dataset.name}", root=inf_dataset)
    with pytest.raises(ValueError, match=r"the dataset statistics of 'action' are not finite \(max\[1\] = inf\)"):
        make_policy(kind, dataset_meta=meta)
    assert snapshot(inf_dataset) == before


@pytest.mark.parametrize("kind", list(POLICIES))
def test_non_finite_loss_stops_naming_step_and_stage(kind):
    policy = make_policy(kind, tokenizer_steps=2 if kind == "quest" else 0).train()
    broken = policy.tokenizer.action_head if kind == "quest" else policy.heads.offset_head[-1]
    with torch.no_grad():
        broken.weight.fill_(float("nan"))
    stage = "stage 1 \\(tokenizer\\)" if kind == "quest" else "stage 2 \\(prior\\)"
    with pytest.raises(FloatingPointError, match=rf"{kind}: the loss is nan at training step 1, {stage}"):
        policy.forward(training_batch(policy))


# ---- features of another shape ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", list(POLICIES))
def test_observation_of_another_shape_is_refused_naming_both(kind):
    policy = make_policy(kind).eval()
    obs = {"observation.state": torch.zeros(2, 5), "observation.environment_state": torch.zeros(2, 4),
           "task": ["t", "t"]}
    with pytest.raises(ValueError) as error:
        policy.select_action(obs)
    message = str(error.value)
    assert "'observation.state'" in message and "(3,)" in message and ("(5,)" in message or "(2, 5)" in message)


def test_fine_tuning_on_a_dataset_of_another_shape_is_refused(tmp_path):
    root = small_dataset(tmp_path / "state5", state_dim=5)
    config = policy_config("quest")
    config.pretrained_path = tmp_path / "checkpoint"  # input features as a checkpoint trained on 3-d states had them
    with pytest.raises(ValueError, match=r"the dataset's 'observation.state' has shape \(5,\) but the policy was "
                                         r"trained on \(3,\)"):
        QuestPolicy(config, dataset_meta=LeRobotDatasetMetadata("local/state5", root=root))


def test_damaged_policy_checkpoint_names_the_file(tmp_path):
    policy = make_policy("quest")
    policy.save_pretrained(tmp_path)
    weights = tmp_path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ValueError, match=re.escape(f"{weights}: cannot read the checkpoint weights")):
        QuestPolicy.from_pretrained(tmp_path, config=policy.config)


def test_missing_policy_checkpoint_weights_name_the_file(tmp_path):
    policy = make_policy("quest")
    policy.save_pretrained(tmp_path)
    (tmp_path / "model.safetensors").unlink()
    weights = tmp_path / "model.safetensors"
    with pytest.raises(FileNotFoundError, match=re.escape(f"checkpoint weights not found: {weights}")):
        QuestPolicy.from_pretrained(tmp_path, config=policy.config)


@pytest.mark.parametrize("kind", list(POLICIES))
def test_non_finite_policy_checkpoint_weights_name_the_file_and_tensor(kind, tmp_path):
    from safetensors.torch import load_file, save_file

    policy = make_policy(kind)
    policy.save_pretrained(tmp_path)
    weights = load_file(tmp_path / "model.safetensors")
    name = next(key for key in weights if key.startswith("observation_encoder.low_dim") and key.endswith("weight"))
    weights[name][0, 0] = float("inf")
    save_file(weights, tmp_path / "model.safetensors")
    file = re.escape(str(tmp_path / "model.safetensors"))
    with pytest.raises(ValueError, match=rf"{file}: weight '{re.escape(name)}' holds 1 NaN or inf value\(s\) of \d+; "
                                         r"the weights are broken"):
        POLICIES[kind].from_pretrained(tmp_path, config=policy.config)


@pytest.mark.parametrize("kind", list(POLICIES))
def test_another_action_dimension_is_refused_naming_both_shapes(kind):
    tok = tiny_fsq(action_dim=3) if kind == "quest" else tiny_rvq(action_dim=3)
    with pytest.raises(ValueError, match=r"policy.tokenizer.action_dim \(3\) does not match the action dimension of "
                                         r"the dataset or environment: 'action' has shape \(2,\), the policy expects "
                                         r"\(3,\)"):
        make_policy(kind, tokenizer=tok)


@pytest.mark.parametrize("kind", list(POLICIES))
def test_non_finite_observation_statistics_are_refused_naming_the_feature(kind, tmp_path):
    def episodes_with_inf_state():
        for episode in episodes():
            episode[3]["observation.environment_state"] = np.array([0, 0, -np.inf, 0], dtype=np.float32)
            yield episode

    root = tmp_path / "inf_state"
    write_dataset(root, "local/inf_state", fps=10, features=FEATURES, episodes=episodes_with_inf_state())
    meta = LeRobotDatasetMetadata("local/inf_state", root=root)
    with pytest.raises(ValueError, match=r"the dataset statistics of 'observation.environment_state' are not finite "
                                         r"\(min\[2\] = -inf\)"):
        make_policy(kind, dataset_meta=meta)


@pytest.mark.parametrize("kind", list(POLICIES))
def test_a_normaliser_other_than_identity_for_observations_is_refused(kind):
    from lerobot.configs.types import NormalizationMode

    config = policy_config(kind)
    config.normalization_mapping = {**config.normalization_mapping, "ENV": NormalizationMode.MIN_MAX}
    with pytest.raises(ValueError, match=rf"policy.normalization_mapping\['ENV'\] must be IDENTITY for {kind}"):
        POLICIES[kind](config)


# ---- the dataset writer never deletes what it did not make ----------------------------------------------------------

def test_a_dataset_that_appears_during_writing_is_kept(tmp_path):
    root = tmp_path / "data"

    def racing_episodes():
        yield from episodes(n=1)
        small_dataset(root)  # another run finishes first
        yield from episodes(n=1)

    with pytest.raises(FileExistsError, match=re.escape(f"dataset root {root} already exists")):
        write_dataset(root, "local/data", fps=10, features=FEATURES, episodes=racing_episodes())
    assert LeRobotDataset("local/data", root=root).num_episodes == 2  # the other run's dataset, intact
    assert [p.name for p in tmp_path.iterdir()] == ["data"]  # and no temporary folder left


def test_convert_refuses_a_root_that_contains_the_input(tmp_path):
    precious = tmp_path / "precious"
    write_ant(precious / "ant")
    (precious / "notes.txt").write_text("keep me")
    before = snapshot(precious)
    with pytest.raises(SystemExit, match=re.escape(f"dataset root {precious} contains the input")):
        convert_cli.main(["vqbet-ant", f"--input={precious / 'ant'}", f"--root={precious}", "--overwrite=true"])
    assert snapshot(precious) == before


@pytest.mark.parametrize("where", [".", ".."], ids=["working-dir", "its-parent"])
def test_root_that_is_the_working_directory_or_a_parent_is_refused(tmp_path, monkeypatch, where):
    work = tmp_path / "work"
    work.mkdir()
    (work / "keep.txt").write_text("x")
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    with pytest.raises(FileExistsError, match="is the working directory or one of its parents"):
        write_dataset(Path(where), "local/x", fps=10, features=FEATURES, episodes=episodes(), overwrite=True)
    assert snapshot(tmp_path) == before


def test_overwrite_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    root = tmp_path / "mine"
    root.mkdir()
    (root / "thesis.tex").write_text("years of work")
    with pytest.raises(FileExistsError, match=r"is a folder that is not a LeRobotDataset \(no meta/info.json\)"):
        write_dataset(root, "local/x", fps=10, features=FEATURES, episodes=episodes(), overwrite=True)
    assert snapshot(root) == {"thesis.tex": b"years of work"}


def test_overwrite_fills_an_empty_folder(tmp_path):
    root = tmp_path / "empty"
    root.mkdir()
    write_dataset(root, "local/empty", fps=10, features=FEATURES, episodes=episodes(n=1), overwrite=True)
    assert LeRobotDataset("local/empty", root=root).num_episodes == 1


def test_overwrite_replaces_a_dataset(tmp_path):
    root = small_dataset(tmp_path / "data")
    write_dataset(root, "local/data", fps=10, features=FEATURES, episodes=episodes(n=3), overwrite=True)
    assert LeRobotDataset("local/data", root=root).num_episodes == 3


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temporary_folders_of_killed_runs_are_cleaned_up(tmp_path):
    import socket

    host = socket.gethostname()
    stale = tmp_path / ".data.tmp-killed"
    (stale / "dataset" / "data").mkdir(parents=True)
    (stale / OWNER_FILE).write_text(json.dumps({"pid": _dead_pid(), "host": host}))
    orphan = tmp_path / ".data.tmp-noowner"  # an older version's, or one killed before it wrote its owner
    orphan.mkdir()
    running = tmp_path / ".data.tmp-running"
    running.mkdir()
    (running / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "host": host}))
    other = tmp_path / ".other.tmp-x"  # another root's: not ours to touch
    other.mkdir()
    small_dataset(tmp_path / "data")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".data.tmp-running", ".other.tmp-x", "data"]


def test_a_dataset_moved_aside_by_a_killed_run_is_restored(tmp_path):
    previous = small_dataset(tmp_path / "old")
    before = snapshot(previous)
    stale = tmp_path / ".data.tmp-killed"
    stale.mkdir()
    previous.rename(stale / "previous")  # killed mid-swap: the old dataset aside, the new one not yet in place
    with pytest.raises(FileExistsError, match="already exists"):  # the restored dataset is not overwritten
        write_dataset(tmp_path / "data", "local/data", fps=10, features=FEATURES, episodes=episodes())
    assert snapshot(tmp_path / "data") == before and not stale.exists()


# ---- converters --------------------------------------------------------------------------------------------------

def test_damaged_minari_hdf5_names_the_file(tmp_path):
    source = write_minari_kitchen(tmp_path / "kitchen")
    path = source / "data" / "main_data.hdf5"
    data = path.read_bytes()
    path.write_bytes(data[:200] + bytes([0xAB]) * 4000 + data[4200:])  # header intact, group structure garbled
    with pytest.raises(ConvertInputError, match=re.escape(f"{path}: the Minari dataset file is damaged")):
        convert_minari_kitchen(MinariKitchenConvertConfig(input=source, root=tmp_path / "out"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kitchen"]  # nothing written, no temporary folder


def test_generate_refuses_an_existing_root_with_a_sentence(tmp_path, monkeypatch):
    root = small_dataset(tmp_path / "data")
    before = snapshot(root)
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", "--env=maze", f"--root={root}"])
    with pytest.raises(SystemExit, match=re.escape(f"lerobot-quest-generate: dataset root {root} already exists")):
        generate_main()
    assert snapshot(root) == before


@pytest.mark.parametrize("env, obs_type", [("metaworld", "pixels_agent_pos"), ("maze", "pixels_robot_state")])
def test_generate_refuses_an_obs_type_its_env_has_not(env, obs_type, tmp_path, monkeypatch):
    """Named as the flag, with the env's choices, before anything is written (pixels_robot_state is MetaWorld's)."""
    root = tmp_path / "data"
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", f"--env={env}", f"--obs_type={obs_type}",
                                      f"--root={root}"])
    choices = ("state", "pixels_state", "pixels_robot_state") if env == "metaworld" else ("state", "pixels_state")
    with pytest.raises(SystemExit, match=re.escape(f"lerobot-quest-generate: --obs_type of --env={env} must be one "
                                                   f"of {choices}, got {obs_type!r}")):
        generate_main()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("env, obs_type", [("kitchen", "pixels_agent_pos"), ("ant_multimodal", "pixels_robot_state")])
def test_generate_refuses_an_obs_type_the_planning_experts_env_has_not(env, obs_type, tmp_path, monkeypatch):
    root = tmp_path / "data"
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", f"--env={env}", f"--obs_type={obs_type}",
                                      f"--root={root}"])
    with pytest.raises(SystemExit, match=re.escape(f"--obs_type of --env={env} must be one of")):
        generate_main()
    assert list(tmp_path.iterdir()) == []


def test_generate_refuses_an_unknown_kitchen_task_naming_the_flag_and_the_choices(tmp_path, monkeypatch):
    root = tmp_path / "data"
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", "--env=kitchen", "--tasks=[microwave,oven]",
                                      f"--root={root}"])
    with pytest.raises(SystemExit, match=r"lerobot-quest-generate: --tasks: env.tasks must be distinct names from "
                                         r"\['microwave', .*got \['microwave', 'oven'\]"):
        generate_main()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flags, sentence", [
    (["--suite=libero_10"], "--suite must be one of ('libero_spatial', 'libero_object') (the pick-and-place suites "
                            "the expert scripts), got 'libero_10'"),
    (["--suite=libero_object", "--task_ids=[3,10]"], "--task_ids must be distinct task ids of libero_object (0..9), "
                                                     "got [3, 10]"),
    (["--tasks=[put-it-there]"], "--tasks is not a libero setting: name the suite's tasks by --task_ids"),
])
def test_generate_refuses_a_libero_suite_or_task_the_expert_has_not(flags, sentence, tmp_path, monkeypatch):
    pytest.importorskip("lerobot_quest.envs.libero", exc_type=ImportError)
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", "--env=libero", *flags, f"--root={tmp_path / 'data'}"])
    with pytest.raises(SystemExit, match=re.escape(f"lerobot-quest-generate: {sentence}")):
        generate_main()
    assert list(tmp_path.iterdir()) == []


def test_generate_refuses_libero_flags_for_another_env(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", "--env=maze", "--task_ids=[0]",
                                      f"--root={tmp_path / 'data'}"])
    with pytest.raises(SystemExit, match=re.escape("lerobot-quest-generate: --suite and --task_ids are libero's "
                                                   "(--env=maze has no LIBERO suite)")):
        generate_main()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("env", ["kitchen", "ant_multimodal", "libero"])
def test_generate_keeps_an_existing_root_and_plays_no_attempt(env, tmp_path, monkeypatch):
    """Refused before the expert plays anything or an attempts folder appears beside the dataset."""
    root = small_dataset(tmp_path / "data")
    before = snapshot(root)
    monkeypatch.setattr(sys, "argv", ["lerobot-quest-generate", f"--env={env}", f"--root={root}"])
    with pytest.raises(SystemExit, match=re.escape(f"lerobot-quest-generate: dataset root {root} already exists")):
        generate_main()
    assert snapshot(root) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


# ---- the real CLIs -------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_lerobot_train_refuses_an_inf_action_dataset(inf_dataset, tmp_path):
    proc = train(inf_dataset, tmp_path / "run", *TINY_QUEST, "--steps=2", "--policy.tokenizer_steps=1", check=False)
    assert proc.returncode != 0
    assert "the dataset statistics of 'action' are not finite (max[1] = inf)" in proc.stderr
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.slow
def test_lerobot_eval_on_an_env_whose_features_do_not_fit(tmp_path):
    """A policy trained on 3-d states, evaluated on the maze (4-d states): the feature and both shapes."""
    root = small_dataset(tmp_path / "state3")
    train(root, tmp_path / "run", *TINY_QUEST, "--steps=2", "--policy.tokenizer_steps=1", "--save_freq=2")
    proc = run_cli("lerobot-eval", f"--policy.path={tmp_path / 'run/checkpoints/last/pretrained_model'}",
                   "--env.type=maze", "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1",
                   "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}", "--policy.device=cpu",
                   check=False)
    assert proc.returncode != 0
    assert "'observation.state' has shape (4,) but the policy was trained on (3,)" in proc.stderr
