"""A missing optional extra is named, with its install command, in one sentence: our CLIs print it and exit 1
(no traceback); the other places an extra is imported raise MissingExtra with the same sentence.

The cases run in a fresh interpreter where the optional module is blocked (`sys.modules[name] = None`, which
makes its import fail as if it were not installed, even once imported); nothing else is mocked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_quest.extras import MissingExtra, require

ROOT = Path(__file__).resolve().parents[1]

# (module blocked, extra named, what the sentence says needs it, why, the CLI run: module with `main`, its argv)
CLI_CASES = [
    ("gym_pusht", "pusht", "PushT (gym-pusht)", "no module named 'gym_pusht'", "lerobot_quest.data.generate",
     ["lerobot-quest-generate", "--env=pusht", "--episodes_per_task=1", "--root={tmp}/out", "--repo_id=local/o"]),
    ("metaworld", "metaworld", "MetaWorld", "no module named 'metaworld'", "lerobot_quest.data.generate",
     ["lerobot-quest-generate", "--env=metaworld", "--episodes_per_task=1", "--root={tmp}/out", "--repo_id=local/o"]),
    ("gymnasium_robotics", "kitchen", "Franka Kitchen (gymnasium-robotics)", "no module named 'gymnasium_robotics'",
     "lerobot_quest.data.generate",
     ["lerobot-quest-generate", "--env=kitchen", "--episodes_per_task=1", "--root={tmp}/out", "--repo_id=local/o"]),
    ("zarr", "convert", "lerobot-quest-convert pusht-zarr", "no module named 'zarr'", "lerobot_quest.data.convert",
     ["lerobot-quest-convert", "pusht-zarr", "--input={tmp}", "--root={tmp}/out", "--repo_id=local/o"]),
    ("h5py", "libero", "LIBERO", "no module named 'h5py'", "lerobot_quest.data.convert",
     ["lerobot-quest-convert", "libero", "--help"]),
    ("matplotlib", "viz", "lerobot-quest-tokenizer plot", "no module named 'matplotlib'",
     "lerobot_quest.tokenizers.cli", ["lerobot-quest-tokenizer", "plot", "--tokenizer_path={tmp}",
                                      "--dataset.repo_id=local/o", "--output_dir={tmp}/plots"]),
    ("grpc", "deploy", "LeRobot's async inference (gRPC)", "'grpcio' is required but not installed",
     "lerobot_quest.policy_server", ["lerobot-quest-policy-server"]),
]
# (module blocked, extra, what needs it, a call that reaches the import): the places reached inside LeRobot's own
# CLIs (lerobot-train, lerobot-eval) or after the CLI cases' first check; run in one interpreter, each module
# blocked there (each call reaches only its own).
CALL_CASES = [
    ("transformers", "text", "--policy.task_encoder=text",
     "from lerobot_quest.modules.task import embed_texts; embed_texts('any-model', ['a task'])"),
    ("sklearn", "viz", "lerobot-quest-tokenizer plot",
     "from lerobot_quest.tokenizers import inspection; inspection.tokenizer_figures(None)"),
    ("pymunk", "pusht", "PushT (gym-pusht)", "from lerobot_quest.data.pusht import Tee; Tee.from_gym_pusht()"),
    ("gymnasium_robotics", "kitchen", "Franka Kitchen (gymnasium-robotics)",
     "from lerobot_quest.envs.kitchen import KitchenEnvConfig; KitchenEnvConfig().create_envs(n_envs=1)"),
    ("gymnasium_robotics", "kitchen", "the point-mass maze (gymnasium-robotics)",
     "from lerobot_quest.envs.maze import MazeEnvConfig; MazeEnvConfig().create_envs(n_envs=1)"),
    ("gymnasium_robotics", "convert,kitchen", "lerobot-quest-convert vqbet-kitchen",
     "from lerobot_quest.data.convert import load_format; load_format('vqbet-kitchen')"),
]


def sentence(what: str, extra: str, reason: str) -> str:
    plural = "extras" if "," in extra else "extra"
    return f"{what} needs the {extra} {plural} ({reason}): pip install 'lerobot_policy_quest[{extra}]'"


def run_blocked(modules: set[str], code: str) -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter in which these modules cannot be imported."""
    bootstrap = "import sys\n" + "".join(f"sys.modules[{m!r}] = None\n" for m in sorted(modules)) + code
    return subprocess.run([sys.executable, "-c", bootstrap], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"})


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory) -> tuple[list[object], Path]:
    """How each CLI_CASES `main` ended (SystemExit's code: a string is printed as it is, without a traceback, with
    exit status 1), all run in one interpreter (LeRobot is imported once), each case's module blocked only while
    it runs; and the folder whose `<case index>/` each case wrote into."""
    root = tmp_path_factory.mktemp("extras")
    cases = [(module, entry, [arg.format(tmp=root / str(i)) for arg in argv])
             for i, (module, *_, entry, argv) in enumerate(CLI_CASES)]
    code = f"""import importlib, json
ends = []
for module, entry, argv in {cases!r}:
    saved, sys.modules[module], sys.argv = sys.modules.get(module), None, argv
    try:
        importlib.import_module(entry).main()
        ends.append("returned")
    except SystemExit as error:
        ends.append(error.code)
    except BaseException as error:
        ends.append("raised " + repr(error))
    if saved is None:
        del sys.modules[module]
    else:
        sys.modules[module] = saved
print(json.dumps(ends))
"""
    proc = run_blocked(set(), code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), root


@pytest.mark.parametrize("index", range(len(CLI_CASES)),
                         ids=[" ".join(case[5][:2]) + f" without {case[0]}" for case in CLI_CASES])
def test_a_cli_names_the_missing_extra_in_one_sentence(cli_runs, index):
    ends, root = cli_runs
    _, extra, what, reason, _, argv = CLI_CASES[index]
    assert ends[index] == f"{argv[0]}: {sentence(what, extra, reason)}"
    assert not (root / str(index) / "out").exists()  # nothing was written


@pytest.fixture(scope="module")
def call_sentences() -> list[str]:
    """What each CALL_CASES call raised (MissingExtra's message, or the other exception), in order."""
    calls = "".join(f"try:\n    {call}\nexcept Exception as error:\n    print(repr(error) if not isinstance("
                    f"error, MissingExtra) else error)\nelse:\n    print('no error')\n"
                    for *_, call in CALL_CASES)
    proc = run_blocked({case[0] for case in CALL_CASES}, "from lerobot_quest.extras import MissingExtra\n" + calls)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()[-len(CALL_CASES):]


@pytest.mark.parametrize("index", range(len(CALL_CASES)), ids=[f"{c[0]} for {c[2]}" for c in CALL_CASES])
def test_an_optional_import_raises_the_sentence(call_sentences, index):
    module, extra, what, _ = CALL_CASES[index]
    assert call_sentences[index] == sentence(what, extra, f"no module named {module!r}")


def test_require_returns_the_module_and_names_what_is_missing():
    assert require("json", "viz", "x").__name__ == "json"
    with pytest.raises(MissingExtra, match=r"^plotting needs the viz extra \(no module named 'no_such_module_x'\): "
                                           r"pip install 'lerobot_policy_quest\[viz\]'$"):
        require("no_such_module_x.sub", "viz", "plotting")
