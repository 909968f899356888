"""The Hub round trip through the real `huggingface_hub` client, against the local stand-in server
`../shared/hub_server/hub_server.py` (beside the repo), started here on a free port.

Every Hub client call runs in a process this file starts, with HF_ENDPOINT at the server, HF_HUB_OFFLINE=0 and a
fresh HF_HOME: huggingface_hub reads those when it is imported, and the test process itself stays offline.
Fast tier: push_to_hub / from_pretrained from Python in one fresh process (re-push, revisions, private repos, a
policy repo's tokenizer/, a folder of any repo, the refusals, push failures). Slow tier: the CLIs
(lerobot-quest-tokenizer train --push_to_hub, lerobot-train --policy.push_to_hub / --policy.tokenizer_path /
--policy.path, lerobot-eval --policy.path with Hub ids). The one request routed: LeRobot's policy push validates its
model card with huggingface_hub's RepoCard.validate, which posts to https://huggingface.co/api/validate-yaml whatever
HF_ENDPOINT says; the lerobot-train processes these tests start send it to the local server (ROUTED_LEROBOT_TRAIN).
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from huggingface_hub import ModelCard
from safetensors.torch import load, load_file

from tests.conftest import (
    BIN,
    TINY_QUEST,
    TINY_VQBET,
    assert_tensors_equal,
    cli_env,
    eval_on_metaworld,
    load_json,
    run_cli,
    train,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
HUB_SERVER = Path(__file__).resolve().parents[2] / "shared" / "hub_server" / "hub_server.py"
TOKEN, USER = "hf_local_test", "tester"
# What a trained tokenizer folder holds, locally and on the Hub (spelled out: the package's own list is under test).
TOKENIZER_FOLDER = ["README.md", "config.json", "metrics.json", "model.safetensors"]
SERVER_LIFETIME_S = 1500  # the whole module, slow tier included, with room to spare
SMALL_TOKENIZER = ["--tokenizer.hidden_dim=32", "--tokenizer.n_heads=2", "--tokenizer.encoder_layers=1",
                   "--tokenizer.decoder_layers=1", "--tokenizer.chunk_size=8", "--batch_size=32", "--steps=4",
                   "--save_freq=4", "--val_freq=4"]


@dataclass
class Hub:
    endpoint: str
    store: Path  # the server's storage: <store>/models/<user>/<name>/files/ is the repo's main

    def files(self, repo_id: str) -> dict[str, bytes]:
        """What the server holds on main (the .gitattributes of every new repo left out)."""
        root = self.store / "models" / repo_id / "files"
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*")
                if p.is_file() and p.name != ".gitattributes"}

    def env(self, home: Path, token: str | None = TOKEN) -> dict[str, str]:
        """A client's environment: this server, online, its own empty HF_HOME, `token` (None: no token)."""
        env = {**cli_env(), "HF_ENDPOINT": self.endpoint, "HF_HUB_OFFLINE": "0", "HF_HOME": str(home)}
        for name in ("HF_TOKEN", "HUGGING_FACE_HUB_TOKEN", "HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE", "HF_TOKEN_PATH"):
            env.pop(name, None)
        return env if token is None else {**env, "HF_TOKEN": token}


@pytest.fixture(scope="module")
def hub(tmp_path_factory) -> Iterator[Hub]:
    """The stand-in server on a free port (it writes the port file), for this module's lifetime at most; stopped
    by its PID."""
    if not HUB_SERVER.is_file():
        pytest.skip(f"the local Hub stand-in is absent: {HUB_SERVER} (it lives beside the repo, in "
                    f"../shared/hub_server/)")
    root = tmp_path_factory.mktemp("hub")
    port_file, log = root / "port", (root / "server.log").open("w")
    proc = subprocess.Popen([sys.executable, str(HUB_SERVER), str(root / "store"), "--port", "0", "--port-file",
                             str(port_file), "--lifetime", str(SERVER_LIFETIME_S), "--token", TOKEN, "--user", USER],
                            stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30
    while not port_file.is_file():
        if proc.poll() is not None or time.monotonic() > deadline:
            os.kill(proc.pid, signal.SIGTERM)
            pytest.fail(f"the Hub stand-in did not start: {(root / 'server.log').read_text()[-2000:]}")
        time.sleep(0.05)
    yield Hub(f"http://127.0.0.1:{int(port_file.read_text())}", root / "store")
    if proc.poll() is None:  # not yet gone by its lifetime
        os.kill(proc.pid, signal.SIGTERM)
    proc.wait(timeout=30)
    log.close()


def run_python(code: str, env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    """`code` in a fresh Python of this venv (from the repo root, so `tests` imports), failing with its stderr."""
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600, env=env,
                          cwd=REPO_ROOT)
    assert proc.returncode == 0, proc.stderr[-6000:]
    return proc


# ---- fast tier: push_to_hub and from_pretrained from Python, in one fresh process --------------------------------

PYTHON_ROUND_TRIP = r'''
"""Pushes and pulls through the real client; what the tests check is written to argv[1] as JSON. Each section
runs on its own: one that raises is recorded under "errors" and the others still run."""
import json, os, sys, traceback
from pathlib import Path

import torch
from huggingface_hub import HfApi

from lerobot_quest.tokenizers import ActionTokenizer, FSQSkillTokenizer
from lerobot_quest.tokenizers.base import upload_tokenizer_folder
from lerobot_quest.tokenizers.training import push_trained_tokenizer
from tests.conftest import tiny_fsq

out, work = Path(sys.argv[1]), Path(sys.argv[2])
facts = {"errors": {}}
api = HfApi()
torch.manual_seed(0)
tokenizer = FSQSkillTokenizer(tiny_fsq(action_dim=3)).eval()
actions = torch.rand(4, 8, 3) * 2 - 1
# A saved folder as lerobot-quest-tokenizer train leaves it (model card, metrics), and a stray file.
folder = work / "saved"
tokenizer.save_pretrained(folder, model_card="---\nlibrary_name: lerobot\n---\n# card\n")
(folder / "metrics.json").write_text('{"recon_l1": 0.5}')
(folder / "notes.txt").write_text("not part of a tokenizer")


def same(loaded, expected=tokenizer) -> bool:
    """The same weights, codes and decoded actions as `expected` (bit for bit)."""
    state, want = loaded.state_dict(), expected.state_dict()
    codes = expected.encode(actions)
    return (state.keys() == want.keys() and all(torch.equal(state[k], v) for k, v in want.items())
            and torch.equal(loaded.encode(actions), codes)
            and torch.equal(loaded.decode(codes), expected.decode(codes)))


def error(call) -> str:
    try:
        call()
    except Exception as err:
        return f"{type(err).__name__}: {err}"
    return "no error"


def section(run):
    try:
        run()
    except Exception:
        facts["errors"][run.__name__] = traceback.format_exc()[-3000:]


def commits(repo_id: str) -> list[str]:
    return [c.commit_id for c in api.list_repo_commits(repo_id)]


@section
def repush_and_revisions():
    repo = tokenizer.push_to_hub("tester/tok")
    first = commits(repo)
    tokenizer.push_to_hub(repo)
    facts["commits_after_repush"] = len(commits(repo)) - len(first)
    facts["loaded_by_hub_id"] = same(ActionTokenizer.from_pretrained(repo))
    changed = FSQSkillTokenizer(tiny_fsq(action_dim=3)).eval()
    changed.load_state_dict(tokenizer.state_dict())
    with torch.no_grad():
        next(changed.parameters()).add_(1.0)
    changed.push_to_hub(repo)
    facts["commits_after_change"] = len(commits(repo)) - len(first)
    facts["main_is_new"] = same(ActionTokenizer.from_pretrained(repo), changed)
    facts["revision_pins_old"] = same(ActionTokenizer.from_pretrained(repo, revision=first[0]))


@section
def folder_upload():
    upload_tokenizer_folder(folder, "tester/folder")
    facts["folder_files"] = sorted(api.list_repo_files("tester/folder"))


@section
def private_repo():
    tokenizer.push_to_hub("tester/secret", private=True)
    token = os.environ.pop("HF_TOKEN")
    facts["private_without_token"] = error(lambda: ActionTokenizer.from_pretrained("tester/secret"))
    os.environ["HF_TOKEN"] = token
    facts["private_with_token"] = same(ActionTokenizer.from_pretrained("tester/secret"))


@section
def policy_repos():
    # lerobot-train's layout: config.json and weights at the root, the tokenizer in tokenizer/.
    policy = work / "policy"
    tokenizer.save_pretrained(policy / "tokenizer")
    (policy / "config.json").write_text(json.dumps({"type": "quest", "input_features": {}, "output_features": {}}))
    (policy / "model.safetensors").write_bytes(b"\0" * 1_000_000)
    api.create_repo("tester/policy")
    api.upload_folder(repo_id="tester/policy", folder_path=policy)
    facts["policy_repo"] = same(ActionTokenizer.from_pretrained("tester/policy"))
    facts["policy_repo_subfolder_form"] = same(ActionTokenizer.from_pretrained("tester/policy/tokenizer"))
    snapshots = Path(os.environ["HF_HOME"]) / "hub" / "models--tester--policy" / "snapshots"
    facts["policy_downloaded"] = sorted(p.relative_to(s).as_posix() for s in snapshots.iterdir()
                                        for p in s.rglob("*") if p.is_file())
    # A policy without a tokenizer/ (LeRobot's own policies).
    for name in ("config.json", "model.safetensors"):
        (policy / "tokenizer" / name).unlink()
    api.create_repo("tester/act")
    api.upload_folder(repo_id="tester/act", folder_path=policy)
    facts["neither_policy"] = error(lambda: ActionTokenizer.from_pretrained("tester/act"))


@section
def folders_of_any_repo():
    api.create_repo("tester/misc")
    api.upload_folder(repo_id="tester/misc", folder_path=folder, path_in_repo="tokenizers/fsq")
    facts["subfolder"] = same(ActionTokenizer.from_pretrained("tester/misc/tokenizers/fsq"))
    facts["neither_root"] = error(lambda: ActionTokenizer.from_pretrained("tester/misc"))
    facts["neither_folder"] = error(lambda: ActionTokenizer.from_pretrained("tester/misc/tokenizers"))
    facts["no_such_repo"] = error(lambda: ActionTokenizer.from_pretrained("tester/nothing"))


@section
def failed_pushes():
    facts["bad_token"] = error(lambda: push_trained_tokenizer(folder, "tester/pushed", token="hf_wrong"))
    facts["no_token"] = error(lambda: push_trained_tokenizer(folder, "tester/pushed", token=False))
    facts["bad_repo_id"] = error(lambda: push_trained_tokenizer(folder, "tester/bad name"))


out.write_text(json.dumps(facts, indent=1))
'''


class Facts(dict):
    """The round trip's facts; one its section did not reach fails the test with that section's traceback."""

    def __missing__(self, key: str):
        pytest.fail(f"the round trip never recorded {key!r}: {self['errors']}")


@pytest.fixture(scope="module")
def python_round_trip(hub, tmp_path_factory) -> Facts:
    work = tmp_path_factory.mktemp("python_round_trip")
    run_python(PYTHON_ROUND_TRIP, hub.env(work / "hf_home"), str(work / "facts.json"), str(work))
    return Facts(load_json(work / "facts.json"), work=work)


def test_push_then_load_by_hub_id_gives_the_same_tokenizer(python_round_trip):
    assert python_round_trip["loaded_by_hub_id"], "weights, codes or decoded actions differ after the round trip"


def test_repush_of_unchanged_weights_makes_no_commit(python_round_trip):
    assert python_round_trip["commits_after_repush"] == 0
    assert python_round_trip["commits_after_change"] == 1


def test_a_revision_pins_the_old_weights(python_round_trip):
    assert python_round_trip["main_is_new"], "main does not hold the last push"
    assert python_round_trip["revision_pins_old"], "the first commit did not give the first weights"


def test_a_saved_folder_is_pushed_whole_and_nothing_else(python_round_trip):
    assert python_round_trip["folder_files"] == sorted([".gitattributes", *TOKENIZER_FOLDER])


def test_a_private_repo_needs_the_token(python_round_trip):
    assert python_round_trip["private_without_token"] == (
        "FileNotFoundError: no such tokenizer folder: tester/secret, and 'tester/secret' could not be fetched from the "
        "Hugging Face Hub (RepositoryNotFoundError: no such repo, or a private one that needs a token with access "
        "(HF_TOKEN, `hf auth login`))")
    assert python_round_trip["private_with_token"]


def test_a_policy_repo_gives_its_tokenizer_folder_and_nothing_else(python_round_trip):
    assert python_round_trip["policy_repo"] and python_round_trip["policy_repo_subfolder_form"]
    assert python_round_trip["policy_downloaded"] == ["tokenizer/config.json", "tokenizer/model.safetensors"]


def test_a_folder_of_any_repo(python_round_trip):
    assert python_round_trip["subfolder"]


@pytest.mark.parametrize("case, repo, where", [("neither_policy", "tester/act", "at its root or in tokenizer/"),
                                               ("neither_root", "tester/misc", "at its root or in tokenizer/"),
                                               ("neither_folder", "tester/misc", "in its folder tokenizers/")])
def test_a_repo_without_a_tokenizer_names_both_forms(python_round_trip, case, repo, where):
    message = python_round_trip[case]
    assert message.startswith(f"FileNotFoundError: the Hub repo '{repo}' holds no action tokenizer {where}: pass "
                              f"`{repo}` for a tokenizer repo"), message
    assert f"or `{repo}/<folder>` for a tokenizer in a folder of any repo" in message


def test_an_unknown_repo_says_it_could_not_be_fetched(python_round_trip):
    assert python_round_trip["no_such_repo"].startswith(
        "FileNotFoundError: no such tokenizer folder: tester/nothing, and 'tester/nothing' could not be fetched")


@pytest.mark.parametrize("case, cause", [("bad_token", "authentication: "), ("no_token", "authentication: "),
                                         ("bad_repo_id", "--repo_id is not a valid repo id")])
def test_a_failed_push_names_the_repo_the_cause_and_the_local_copy(python_round_trip, case, cause):
    folder = python_round_trip["work"] / "saved"
    repo = "tester/bad name" if case == "bad_repo_id" else "tester/pushed"
    message = python_round_trip[case]
    assert message.startswith(f"PushError: the tokenizer was trained and saved in {folder}, but pushing it to the Hub "
                              f"repo {repo!r} failed: {cause}"), message
    assert message.endswith(f". Push it again with: hf upload {shlex.quote(repo)} {folder} ."), message


def test_an_invalid_repo_id_is_refused_before_training():
    from lerobot.configs.default import DatasetConfig

    from lerobot_quest.tokenizers.training import TrainTokenizerConfig

    cfg = TrainTokenizerConfig(dataset=DatasetConfig(repo_id="local/data"), output_dir=Path("unused"),
                               push_to_hub=True, repo_id="me/bad name")
    with pytest.raises(ValueError, match=r"^--repo_id=me/bad name is not a Hub repo id \(Repo id must"):
        cfg.validate()


# ---- slow tier: the command lines ---------------------------------------------------------------------------------

# lerobot-train, with the one request huggingface_hub's RepoCard.validate makes to a fixed public URL
# (https://huggingface.co/api/validate-yaml, which ignores HF_ENDPOINT; LeRobot's policy push validates its model card
# with it) routed to HF_ENDPOINT through huggingface_hub's own client factory, in this process only. Every other
# request already goes to HF_ENDPOINT; nothing else is changed.
ROUTED_LEROBOT_TRAIN = r'''
import os, sys
import httpx
import huggingface_hub
from lerobot.scripts.lerobot_train import main

VALIDATE_YAML = "https://huggingface.co/api/validate-yaml"
LOCAL = httpx.URL(os.environ["HF_ENDPOINT"] + "/api/validate-yaml")


def route(request: httpx.Request) -> None:
    if request.url == VALIDATE_YAML:
        request.url = LOCAL
        request.headers["Host"] = LOCAL.netloc.decode()


hooks = huggingface_hub.get_session().event_hooks  # the library's own (offline mode, request ids), kept
huggingface_hub.set_client_factory(lambda: httpx.Client(
    event_hooks={"request": [route, *hooks["request"]], "response": hooks["response"]},
    follow_redirects=True, timeout=None))
sys.exit(main())
'''


def train_and_push(hub: Hub, dataset: Path, run: Path, repo_id: str, *policy_args: str) -> subprocess.CompletedProcess:
    """lerobot-train ... --policy.push_to_hub=true --policy.repo_id=repo_id (model card validation routed)."""
    args = [f"--dataset.repo_id=local/{dataset.name}", f"--dataset.root={dataset}", f"--output_dir={run}",
            "--num_workers=0", "--batch_size=4", "--log_freq=1", "--seed=7", *policy_args, "--steps=4",
            "--save_freq=4", "--policy.tokenizer_steps=2", "--policy.push_to_hub=true", f"--policy.repo_id={repo_id}"]
    return run_python(ROUTED_LEROBOT_TRAIN, hub.env(run.parent / "hf_home"), *args)


def tokenizer_train(dataset: Path, out: Path, *args: str, env: dict[str, str],
                    check: bool = True) -> subprocess.CompletedProcess:
    return run_cli("lerobot-quest-tokenizer", "train", f"--dataset.repo_id=local/{dataset.name}",
                   f"--dataset.root={dataset}", *SMALL_TOKENIZER, f"--output_dir={out}", *args, env=env, check=check)


@pytest.fixture(scope="module")
def pushed_tokenizer(hub, metaworld_dataset, tmp_path_factory) -> Path:
    """`lerobot-quest-tokenizer train --push_to_hub=true --repo_id=tester/mw-fsq`; its run folder."""
    out = tmp_path_factory.mktemp("tokenizer") / "run"
    tokenizer_train(metaworld_dataset, out, "--push_to_hub=true", "--repo_id=tester/mw-fsq",
                    env=hub.env(out.parent / "hf_home"))
    return out


@pytest.mark.slow
def test_cli_push_in_offline_mode_is_refused_before_training(metaworld_dataset, tmp_path):
    proc = tokenizer_train(metaworld_dataset, tmp_path / "run", "--push_to_hub=true", "--repo_id=tester/offline",
                           env=cli_env(), check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert proc.stderr.strip().endswith("lerobot-quest-tokenizer train: --push_to_hub=true but HF_HUB_OFFLINE is set, "
                                        "so nothing could be pushed: set HF_HUB_OFFLINE=0, or train without "
                                        "--push_to_hub and push the tokenizer/ folder later with `hf upload`")
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_cli_push_holds_the_local_tokenizer_with_lerobot_metadata(hub, pushed_tokenizer):
    local = {p.name: p.read_bytes() for p in (pushed_tokenizer / "tokenizer").iterdir()}
    assert sorted(local) == TOKENIZER_FOLDER
    assert hub.files("tester/mw-fsq") == local
    card = ModelCard(local["README.md"].decode())
    assert card.data.library_name == "lerobot" and card.data.datasets == ["local/mw_two_tasks"]
    assert {"lerobot", "robotics", "lerobot-quest", "action-tokenizer", "fsq"} <= set(card.data.tags)


PULL = r'''
import sys
import torch
from lerobot_quest.tokenizers import ActionTokenizer

tokenizer = ActionTokenizer.from_pretrained(sys.argv[1])
torch.manual_seed(0)
actions = torch.rand(6, tokenizer.chunk_size, tokenizer.action_dim) * 2 - 1
codes = tokenizer.encode(actions)
torch.save({"state": tokenizer.state_dict(), "codes": codes, "decoded": tokenizer.decode(codes)}, sys.argv[2])
'''


@pytest.mark.slow
def test_cli_pushed_tokenizer_loads_by_hub_id_in_a_fresh_process(hub, pushed_tokenizer, tmp_path):
    """A fresh process with an empty HF_HOME and no token: the weights, codes and decoded actions of the local one."""
    run_python(PULL, hub.env(tmp_path / "hf_home", token=None), "tester/mw-fsq", str(tmp_path / "hub.pt"))
    run_python(PULL, cli_env(), str(pushed_tokenizer / "tokenizer"), str(tmp_path / "local.pt"))
    pulled, local = (torch.load(tmp_path / name) for name in ("hub.pt", "local.pt"))
    assert_tensors_equal(pulled["state"], local["state"], "the pulled tokenizer")
    assert torch.equal(pulled["codes"], local["codes"]) and torch.equal(pulled["decoded"], local["decoded"])
    snapshot = next((tmp_path / "hf_home" / "hub" / "models--tester--mw-fsq" / "snapshots").iterdir())
    assert sorted(p.name for p in snapshot.iterdir()) == TOKENIZER_FOLDER


def closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("failure", ["no token", "no network"])
def test_cli_push_failure_keeps_the_tokenizer_and_says_how_to_push_again(hub, metaworld_dataset, tmp_path, failure):
    out, repo = tmp_path / "run", f"tester/retry-{failure.replace(' ', '-')}"
    env = hub.env(tmp_path / "hf_home", token=None if failure == "no token" else TOKEN)
    if failure == "no network":
        env["HF_ENDPOINT"] = f"http://127.0.0.1:{closed_port()}"
    proc = tokenizer_train(metaworld_dataset, out, "--push_to_hub=true", f"--repo_id={repo}", env=env, check=False)
    cause = "authentication: " if failure == "no token" else f"network: {env['HF_ENDPOINT']} could not be reached"
    expected = (f"lerobot-quest-tokenizer train: the tokenizer was trained and saved in {out / 'tokenizer'}, but "
                f"pushing it to the Hub repo {repo!r} failed: {cause}")
    assert proc.returncode == 1 and expected in proc.stderr and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert sorted(p.name for p in (out / "tokenizer").iterdir()) == TOKENIZER_FOLDER
    # The command the sentence gives pushes it, once the cause is gone.
    command = re.search(r"Push it again with: (hf upload .*)$", proc.stderr.strip()).group(1)
    subprocess.run([str(BIN / "hf"), *shlex.split(command)[1:]], check=True, capture_output=True, timeout=120,
                   env=hub.env(tmp_path / "hf_home"))
    assert hub.files(repo) == {p.name: p.read_bytes() for p in (out / "tokenizer").iterdir()}


def frozen_tokenizer_of(run: Path) -> dict[str, torch.Tensor]:
    """The `tokenizer.*` tensors of a lerobot-train run's last checkpoint."""
    weights = load_file(run / "checkpoints" / "last" / "pretrained_model" / "model.safetensors")
    return {key.removeprefix("tokenizer."): value for key, value in weights.items() if key.startswith("tokenizer.")}


def assert_trained_frozen_from_hub(hub: Hub, dataset: Path, run: Path, hub_id: str, expected: Path,
                                   *policy_args: str) -> None:
    """lerobot-train --policy.tokenizer_path=<hub id> skips stage 1 and keeps the tokenizer of `expected` (a
    model.safetensors) bit for bit."""
    proc = train(dataset, run, *policy_args, f"--policy.tokenizer_path={hub_id}", "--steps=2", "--save_freq=2",
                 env=hub.env(run.parent / "hf_home"))
    assert "stage:1.000" not in proc.stdout + proc.stderr
    assert_tensors_equal(frozen_tokenizer_of(run), load_file(expected), f"the tokenizer from {hub_id}")


@pytest.mark.slow
def test_quest_trains_with_a_tokenizer_repo_by_hub_id(hub, pushed_tokenizer, metaworld_dataset, tmp_path):
    assert_trained_frozen_from_hub(hub, metaworld_dataset, tmp_path / "run", "tester/mw-fsq",
                                   pushed_tokenizer / "tokenizer" / "model.safetensors", *TINY_QUEST)


@pytest.mark.slow
def test_quest_vqbet_pushed_then_trained_with_its_tokenizer_by_policy_hub_id(hub, metaworld_dataset, tmp_path):
    """The tokenizer/ folder of a policy pushed by lerobot-train, read by the policy's Hub id: only that folder is
    downloaded. The push's model-card validation request (RepoCard.validate, a fixed huggingface.co URL) is routed
    to the local server in the lerobot-train process this test starts, and nowhere else (ROUTED_LEROBOT_TRAIN)."""
    pushed = tmp_path / "pushed" / "run"
    train_and_push(hub, metaworld_dataset, pushed, "tester/vqbet-policy", *TINY_VQBET)
    assert "tokenizer/model.safetensors" in hub.files("tester/vqbet-policy")
    run = tmp_path / "reuse" / "run"
    checkpoint = pushed / "checkpoints" / "last" / "pretrained_model"
    assert_trained_frozen_from_hub(hub, metaworld_dataset, run, "tester/vqbet-policy",
                                   checkpoint / "tokenizer" / "model.safetensors", *TINY_VQBET)
    snapshot = next((run.parent / "hf_home" / "hub" / "models--tester--vqbet-policy" / "snapshots").iterdir())
    assert sorted(p.relative_to(snapshot).as_posix() for p in snapshot.rglob("*") if p.is_file()) == [
        "tokenizer/config.json", "tokenizer/model.safetensors"]


def episodes(output_dir: Path) -> list[tuple[float, float, bool]]:
    """Each episode's sum and max reward and success, from lerobot-eval's eval_info.json."""
    metrics = load_json(output_dir / "eval_info.json")["per_task"][0]["metrics"]
    return list(zip(metrics["sum_rewards"], metrics["max_rewards"], metrics["successes"], strict=True))


@pytest.mark.slow
def test_quest_pushed_by_lerobot_train_evaluates_and_fine_tunes_by_hub_id(hub, metaworld_dataset, tmp_path):
    """lerobot-train --policy.push_to_hub=true (its model-card validation request, RepoCard.validate's fixed
    huggingface.co URL, routed to the local server in that lerobot-train process only: ROUTED_LEROBOT_TRAIN), then
    lerobot-eval --policy.path=<hub id> plays the local checkpoint's episodes, and lerobot-train --policy.path=<hub
    id> fine-tunes from the pushed weights."""
    run = tmp_path / "pushed" / "run"
    train_and_push(hub, metaworld_dataset, run, "tester/quest-policy", *TINY_QUEST)
    local = run / "checkpoints" / "last" / "pretrained_model"
    pushed = hub.files("tester/quest-policy")
    assert {"config.json", "model.safetensors", "train_config.json", "README.md", "tokenizer/config.json",
            "tokenizer/model.safetensors"} <= pushed.keys(), sorted(pushed)
    for name in ("model.safetensors", "tokenizer/model.safetensors"):
        assert_tensors_equal(load(pushed[name]), load_file(local / name), name)
    env = hub.env(tmp_path / "eval_home", token=None)
    from_hub = eval_on_metaworld("tester/quest-policy", tmp_path / "eval_hub", env=env)
    from_local = eval_on_metaworld(local, tmp_path / "eval_local")
    outcome = ("avg_sum_reward", "avg_max_reward", "pc_success", "n_episodes")
    assert {k: from_hub[k] for k in outcome} == {k: from_local[k] for k in outcome}
    assert episodes(tmp_path / "eval_hub") == episodes(tmp_path / "eval_local")
    # Fine-tuning from the Hub id starts from the pushed weights (stage 2: the tokenizer stays frozen).
    tuned = tmp_path / "tuned" / "run"
    proc = train(metaworld_dataset, tuned, "--policy.path=tester/quest-policy", "--policy.device=cpu",
                 "--policy.push_to_hub=false", "--steps=1", "--save_freq=1",
                 env=hub.env(tmp_path / "tuned" / "hf_home"))
    assert "stage:1.000" not in proc.stdout + proc.stderr
    assert_tensors_equal(frozen_tokenizer_of(tuned), load_file(local / "tokenizer" / "model.safetensors"),
                         "the fine-tuned policy's tokenizer")
    assert load_json(tuned / "checkpoints" / "last" / "pretrained_model" / "config.json")["type"] == "quest"
