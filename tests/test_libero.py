"""LIBERO for real: files in LIBERO's release layout recorded from LeRobot's `libero` env, converted, matched
against what the env and LeRobot's LIBERO processor give, trained on, and evaluated with `lerobot-eval
--env.type=libero` on an offline machine set up by `lerobot-quest-libero-setup`."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from tests.conftest import TINY_QUEST, load_json, run_cli, train

pytestmark = pytest.mark.slow  # every test here builds LIBERO's env or runs the CLIs on its files

SUITE, TASK_IDS, STEPS = "libero_spatial", (0, 1), 12
SIZE = 128  # the released files' camera size
# Where LIBERO's own instruction (the BDDL `:language`) differs from the string the env reports, per suite
# (the survey): what the converter's default must not use.
FILE_INSTRUCTION_DIFFERS = {"libero_spatial": 10, "libero_object": 10, "libero_goal": 5, "libero_90": 4,
                            "libero_10": 0}


@pytest.fixture(scope="module", autouse=True)
def libero_home(tmp_path_factory):
    """A fresh home folder set up offline the way the README says (assets linked, LIBERO's config written),
    for every test here: hf-libero reads both from the home folder."""
    home = tmp_path_factory.mktemp("home")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HOME", str(home))
        patch.delenv("LIBERO_CONFIG_PATH", raising=False)
        proc = run_cli("lerobot-quest-libero-setup")
        assert (home / ".cache" / "libero" / "assets" / "scenes").is_dir(), proc.stdout
        yield home


@pytest.fixture(scope="module")
def release_files(tmp_path_factory) -> Path:
    """One short rollout of two libero_spatial tasks, one `<task>_demo.hdf5` each, as LIBERO releases them."""
    from libero.libero import benchmark

    from lerobot_quest.envs.libero import record_release_file

    folder = tmp_path_factory.mktemp("libero_files")
    suite = benchmark.get_benchmark_dict()[SUITE]()
    for task_id in TASK_IDS:
        record_release_file(folder / f"{suite.get_task(task_id).name}_demo.hdf5", SUITE, task_id, episodes=1,
                            steps=STEPS, seed=task_id, image_size=SIZE)
    return folder


def _convert(files: Path, root: Path, *flags: str) -> Path:
    run_cli("lerobot-quest-convert", "libero", f"--input={files}", f"--root={root}", f"--repo_id=local/{root.name}",
            *flags)
    return root


@pytest.fixture(scope="module")
def converted(release_files, tmp_path_factory) -> Path:
    return _convert(release_files, tmp_path_factory.mktemp("data") / "libero_two_tasks")


def test_task_strings_are_the_envs_for_every_task_of_every_suite():
    from lerobot.envs.libero import LiberoEnv
    from libero.libero import benchmark, get_libero_path

    from lerobot_quest.data.convert.libero import _file_instruction, _task_string
    from libero.libero.envs import bddl_utils

    from lerobot_quest.envs.libero import LIBERO_SUITES, task_languages

    languages = task_languages()
    differs = {}
    for suite_name in LIBERO_SUITES:
        suite = benchmark.get_benchmark_dict()[suite_name]()
        differs[suite_name] = 0
        for task_id in range(suite.n_tasks):
            task = suite.get_task(task_id)
            reported = LiberoEnv(suite, task_id, suite_name, init_states=False).task_description
            bddl = Path(get_libero_path("bddl_files")) / task.problem_folder / task.bddl_file
            instruction = bddl_utils.get_problem_info(str(bddl))["language_instruction"]
            # Both ways a file names its task: the bddl attribute create_dataset.py writes, and the file name.
            with h5py.File(f"{task.name}.hdf5", "w", driver="core", backing_store=False) as handle:
                data = handle.create_group("data")
                data.attrs["problem_info"] = f'{{"language_instruction": "{instruction}"}}'
                by_name = _task_string(data, Path(f"/released/{task.name}_demo.hdf5"), languages)
                data.attrs["bddl_file_name"] = str(bddl)
                by_bddl = _task_string(data, Path("/renamed.hdf5"), languages)
                assert _file_instruction(data, Path("x.hdf5")) == instruction
            assert by_name == by_bddl == reported, (suite_name, task_id)
            differs[suite_name] += instruction != reported
    assert differs == FILE_INSTRUCTION_DIFFERS


def test_a_task_outside_the_suites_is_refused_unless_the_file_instruction_is_asked_for(release_files, tmp_path):
    source = next(release_files.glob("*.hdf5"))
    renamed = tmp_path / "files" / "my_own_task_demo.hdf5"
    renamed.parent.mkdir()
    with h5py.File(source) as src, h5py.File(renamed, "w") as dst:
        src.copy("data", dst)
        del dst["data"].attrs["bddl_file_name"]
    proc = run_cli("lerobot-quest-convert", "libero", f"--input={renamed.parent}", f"--root={tmp_path / 'out'}",
                   check=False)
    assert proc.returncode != 0 and "my_own_task" in proc.stderr and "--task_strings=file" in proc.stderr
    assert not (tmp_path / "out").exists()
    from lerobot_quest.data.convert.libero import LiberoConvertConfig, convert_libero

    dataset = convert_libero(LiberoConvertConfig(input=renamed.parent, root=tmp_path / "own", repo_id="local/own",
                                                 task_strings="file"))
    with h5py.File(renamed) as handle:
        instruction = json.loads(handle["data"].attrs["problem_info"])["language_instruction"]
    assert list(dataset.meta.tasks.index) == [instruction]


def dataset_tasks(root: Path) -> list[str]:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return list(LeRobotDatasetMetadata(f"local/{root.name}", root=root).tasks.index)


def _env_frames(actions: np.ndarray, task_id: int, seed: int) -> list[dict[str, torch.Tensor]]:
    """What lerobot-eval's policy sees after each action: LeRobot's env, preprocess_observation, LIBERO processor."""
    from lerobot.envs.configs import LiberoEnv as LiberoEnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    env_cfg = LiberoEnvConfig(task=SUITE, task_ids=[task_id], observation_height=SIZE, observation_width=SIZE)
    processor = env_cfg.get_env_processors()[0]
    env = make_env(env_cfg, n_envs=1)[SUITE][task_id]
    try:
        env.reset(seed=seed)
        frames = []
        for action in actions:
            obs, *_ = env.step(action[None].astype(np.float32))
            frames.append(processor(preprocess_observation(obs)))
        return frames
    finally:
        env.close()


def test_converted_frames_are_what_the_env_and_processor_give_at_the_same_state(release_files, converted,
                                                                                tmp_path):
    """Replaying a file's actions in LeRobot's env reaches the recorded states; there, the converted frames (video
    by default, PNG with --video=false) equal what the env + LeRobot's LIBERO processor give the policy."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cameras = ("observation.images.image", "observation.images.image2")
    datasets = {}
    for video, root in ((True, converted), (False, _convert(release_files, tmp_path / "png", "--video=false"))):
        info = load_json(root / "meta" / "info.json")["features"]
        assert {info[camera]["dtype"] for camera in cameras} == {"video" if video else "image"}
        assert info["observation.state"]["shape"] == [8] and info["action"]["shape"] == [7]
        dataset = LeRobotDataset(f"local/{root.name}", root=root)
        assert dataset.meta.episodes[0]["length"] == STEPS
        datasets[video] = [dataset[i] for i in range(STEPS)]  # episode 0: the first task's rollout
    actions = np.stack([row["action"].numpy() for row in datasets[False]])
    for t, env_frame in enumerate(_env_frames(actions, TASK_IDS[0], seed=TASK_IDS[0])):
        for video, rows in datasets.items():
            torch.testing.assert_close(rows[t]["observation.state"], env_frame["observation.state"][0], atol=1e-5,
                                       rtol=0)
            for camera in cameras:
                ours, theirs = rows[t][camera], env_frame[camera][0]
                assert ours.shape == theirs.shape == (3, SIZE, SIZE)
                error = (ours - theirs).abs().mean().item()
                if not video:
                    assert error == 0, (t, camera, error)
                    continue
                # Lossy AV1: close, and far closer than the same frame the other way up.
                unrotated = (ours - theirs.flip(1, 2)).abs().mean().item()
                assert error < 0.02 and unrotated > 5 * error, (t, camera, error, unrotated)


def test_quest_trains_on_converted_libero_and_lerobot_eval_runs_each_task(converted, tmp_path):
    from libero.libero import benchmark

    suite = benchmark.get_benchmark_dict()[SUITE]()
    assert sorted(dataset_tasks(converted)) == sorted(suite.get_task(i).language for i in TASK_IDS)
    out = tmp_path / "quest"
    train(converted, out, *TINY_QUEST, "--steps=4", "--policy.tokenizer_steps=2", "--policy.image_feature_dim=16",
          "--policy.low_dim_feature_dim=16", "--save_freq=4")
    eval_dir = tmp_path / "eval"
    run_cli("lerobot-eval", f"--policy.path={out / 'checkpoints' / 'last' / 'pretrained_model'}",
            "--env.type=libero", f"--env.task={SUITE}", f"--env.task_ids=[{','.join(map(str, TASK_IDS))}]",
            f"--env.observation_height={SIZE}", f"--env.observation_width={SIZE}", "--env.episode_length=6",
            "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false", "--policy.device=cpu",
            f"--output_dir={eval_dir}")
    info = load_json(eval_dir / "eval_info.json")
    assert info["overall"]["n_episodes"] == len(TASK_IDS), info["overall"]
    assert sorted(int(entry["task_id"]) for entry in info["per_task"]) == list(TASK_IDS), info["per_task"]


def test_data_loading_benchmark_smoke(release_files, tmp_path):
    """The smallest run of benchmarks/data_loading.py, on this module's files (its numbers are not tested)."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "data_loading.py"
    subprocess.run([sys.executable, str(script), "--files", str(release_files), "--presets", "quest_cpu.yaml",
                    "--cpu-steps", "2", "--batch-size", "2", "--workers", "0", "--timed-samples", "2",
                    "--results-dir", str(tmp_path)],
                   check=True, capture_output=True, timeout=900)
    rows = load_json(tmp_path / "data_loading.json")
    # torchcodec's rows too where FFmpeg is installed
    assert {"quest_cpu.yaml, PNG in parquet rows", "quest_cpu.yaml, video, PyAV"} <= set(rows)
    assert all(rows[name]["sample_ms"] > 0 and rows[name]["update_s"] > 0 for name in rows if name != "meta")


def test_the_setup_links_the_assets_over_the_empty_folder_a_run_before_it_leaves(tmp_path, monkeypatch):
    """Building a LIBERO env before `lerobot-quest-libero-setup` leaves hf-libero's asset cache as an empty folder
    (its download fails offline); the setup replaces that, and still refuses a folder with anything in it."""
    from lerobot_quest.envs.libero_setup import hf_libero_asset_cache, install_assets

    monkeypatch.setenv("HOME", str(tmp_path))
    hf_libero_asset_cache().mkdir(parents=True)
    assert install_assets().is_symlink() and (hf_libero_asset_cache() / "scenes").is_dir()
    hf_libero_asset_cache().unlink()
    (hf_libero_asset_cache() / "scenes").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="lacks the asset folders"):
        install_assets()
