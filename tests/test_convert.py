"""`lerobot-quest-convert`: each released layout, written here in small, becomes a LeRobotDataset that loads with
the env's features, trains with `lerobot-train`, and bad sources are refused with nothing left behind."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import zarr
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_quest.data.convert import load_format, main
from lerobot_quest.data.convert.inputs import ConvertInputError
from lerobot_quest.data.convert.pusht import tee_keypoints
from lerobot_quest.data.writer import write_dataset
from tests.conftest import TINY_QUEST, run_cli, train

LENGTHS = [12, 15, 10]  # longer than TINY_QUEST's chunk of 8
IMAGE = 32


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def kitchen_states(length: int, tasks: list[tuple[str, int]], rng) -> np.ndarray:
    """(length, 30) qpos far from every goal, then each (task, step) reaching its goal from that step on."""
    state = rng.uniform(-0.1, 0.1, (length, 30))
    for task, indices in OBS_ELEMENT_INDICES.items():
        state[:, indices] = OBS_ELEMENT_GOALS[task] + 2.0
    for task, step in tasks:
        state[step:, OBS_ELEMENT_INDICES[task]] = OBS_ELEMENT_GOALS[task]
    return state


KITCHEN_TASKS = [[("microwave", 3), ("kettle", 7)], [("light switch", 2)], []]
KITCHEN_TASK_STRINGS = ["microwave, kettle", "light switch", "no task completed"]  # with --task_from_completions
KITCHEN_ENV_TASK = "microwave, kettle, light switch, slide cabinet, hinge cabinet, top burner, bottom burner"


# --- the released layouts, in small -----------------------------------------------------------------------------

# Two libero_goal tasks: (name, the instruction inside its released file, the string the env reports).
LIBERO_TASKS = [("open_the_top_drawer_and_put_the_bowl_inside",
                 "open the top layer of the drawer and put the bowl inside",
                 "open the top drawer and put the bowl inside"),
                ("put_the_wine_bottle_on_top_of_the_cabinet", "put the wine bottle on the top of the drawer",
                 "put the wine bottle on top of the cabinet")]


def write_libero(folder: Path, drop: str | None = None, short: str | None = None) -> Path:
    """Two task files (LIBERO `create_dataset.py` layout, `<task>_demo.hdf5`), demos of LENGTHS[:2] and
    LENGTHS[2:]."""
    folder.mkdir(parents=True)
    rng = _rng(1)
    for (name, task, _), lengths in zip(LIBERO_TASKS, [LENGTHS[:2], LENGTHS[2:]], strict=True):
        with h5py.File(folder / f"{name}_demo.hdf5", "w") as handle:
            data = handle.create_group("data")
            data.attrs["problem_info"] = json.dumps({"problem_name": "libero_tabletop_manipulation",
                                                     "domain_name": "tabletop", "language_instruction": task})
            data.attrs["env_args"] = json.dumps({"type": 1, "env_name": "Libero_Tabletop_Manipulation"})
            data.attrs["macros_image_convention"] = "opengl"
            for demo, length in enumerate(lengths):
                group = data.create_group(f"demo_{demo}")
                group.create_dataset("actions", data=rng.uniform(-1, 1, (length, 7)))
                group.create_dataset("states", data=rng.normal(size=(length, 40)))
                obs = {"agentview_rgb": rng.integers(0, 256, (length, IMAGE, IMAGE, 3), dtype=np.uint8),
                       "eye_in_hand_rgb": rng.integers(0, 256, (length, IMAGE, IMAGE, 3), dtype=np.uint8),
                       "ee_pos": rng.normal(size=(length, 3)), "ee_ori": rng.uniform(-1, 1, (length, 3)),
                       "gripper_states": rng.normal(size=(length, 2)), "joint_states": rng.normal(size=(length, 7))}
                obs["ee_states"] = np.concatenate([obs["ee_pos"], obs["ee_ori"]], axis=1)
                for key, value in obs.items():
                    if key != drop:
                        group.create_dataset(f"obs/{key}", data=value[:-1] if key == short else value)
    return folder


def write_pusht(path: Path, ends: list[int] | None = None, state_dim: int = 5) -> Path:
    """Diffusion Policy's replay buffer as a zarr v2 directory store."""
    rng = _rng(2)
    steps = sum(LENGTHS)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    # Smooth, different in each channel and step (video keeps them within a few levels; a swap or flip shows).
    t, y, x = np.meshgrid(np.arange(steps), np.arange(96), np.arange(96), indexing="ij")
    img = np.stack([2 * x + t, 2 * y + 10, 255 - 2 * x], axis=-1) + rng.uniform(-0.4, 0.4, (steps, 96, 96, 3))
    root.create_array("data/img", data=np.clip(img, 0, 255).astype(np.float32))
    state = np.concatenate([rng.uniform(50, 450, (steps, 4)), rng.uniform(0, 2 * np.pi, (steps, 1))], axis=1)
    root.create_array("data/state", data=state[:, :state_dim].astype(np.float32))
    root.create_array("data/action", data=rng.uniform(0, 512, (steps, 2)).astype(np.float32))
    root.create_array("data/keypoint", data=rng.uniform(0, 512, (steps, 9, 2)).astype(np.float32))
    root.create_array("data/n_contacts", data=np.zeros((steps, 1), dtype=np.float32))
    root.create_array("meta/episode_ends", data=np.array(ends or np.cumsum(LENGTHS), dtype=np.int64))
    return path


def write_relay_kitchen(folder: Path, obs_dim: int = 60, nan: bool = False) -> Path:
    """relay_kitchen/*.npy, time-major (T, N, ...) as released."""
    folder.mkdir(parents=True)
    rng, horizon = _rng(3), max(LENGTHS) + 3
    observations = np.zeros((horizon, len(LENGTHS), 60))
    actions = np.zeros((horizon, len(LENGTHS), 9))
    mask = np.zeros((horizon, len(LENGTHS)))
    for episode, (length, tasks) in enumerate(zip(LENGTHS, KITCHEN_TASKS)):
        observations[:length, episode, :30] = kitchen_states(length, tasks, rng)
        observations[:length, episode, 30:] = rng.normal(size=(length, 30))
        actions[:length, episode] = rng.uniform(-1, 1, (length, 9))
        mask[:length, episode] = 1
    if nan:
        actions[4, 2, 0] = np.nan
    np.save(folder / "observations_seq.npy", observations[..., :obs_dim].astype(np.float32))
    np.save(folder / "actions_seq.npy", actions.astype(np.float32))
    np.save(folder / "existence_mask.npy", mask.astype(np.float32))
    return folder


def write_ant(folder: Path, action_dim: int = 8) -> Path:
    """Multimodal-Ant ob_save / goal_save / a_save / mask_save, episode-major (N, T, ...)."""
    folder.mkdir(parents=True)
    rng, horizon = _rng(4), max(LENGTHS) + 2
    mask = (np.arange(horizon)[None, :] < np.array(LENGTHS)[:, None]).astype(np.float32)
    goals = np.concatenate([np.tile([0, 0, 16, 0, 0, 16, 16, 16], (len(LENGTHS), horizon, 1)),
                            rng.integers(0, 2, (len(LENGTHS), horizon, 4))], axis=2)
    np.save(folder / "ob_save.npy", rng.normal(size=(len(LENGTHS), horizon, 29)).astype(np.float32))
    np.save(folder / "goal_save.npy", goals.astype(np.float32))
    np.save(folder / "a_save.npy", rng.uniform(-30, 30, (len(LENGTHS), horizon, action_dim)).astype(np.float32))
    np.save(folder / "mask_save.npy", mask)
    return folder


def write_minari_kitchen(folder: Path, drop_actions_of: int | None = None, extra_action: bool = False) -> Path:
    """A Minari dataset folder: data/main_data.hdf5 with episode_<id> groups (observations hold T+1 steps)."""
    rng = _rng(5)
    (folder / "data").mkdir(parents=True)
    with h5py.File(folder / "data" / "main_data.hdf5", "w") as handle:
        for episode, (length, tasks) in enumerate(zip(LENGTHS, KITCHEN_TASKS)):
            group = handle.create_group(f"episode_{episode}")
            group.attrs["id"], group.attrs["total_steps"] = episode, length
            qpos = kitchen_states(length + 1, tasks, rng)
            observation = np.concatenate([qpos[:, :9], rng.normal(size=(length + 1, 9)), qpos[:, 9:],
                                          rng.normal(size=(length + 1, 20))], axis=1)
            group.create_dataset("observations/observation", data=observation)
            for task in OBS_ELEMENT_GOALS:
                group.create_dataset(f"observations/achieved_goal/{task}", data=qpos[:, OBS_ELEMENT_INDICES[task]])
                group.create_dataset(f"observations/desired_goal/{task}",
                                     data=np.tile(OBS_ELEMENT_GOALS[task], (length + 1, 1)))
            if episode != drop_actions_of:
                group.create_dataset("actions", data=rng.uniform(-1, 1, (length + int(extra_action), 9)))
            for key in ("rewards", "terminations", "truncations"):
                group.create_dataset(key, data=np.zeros(length))
            group.create_group("infos")
    return folder


SOURCES = {"libero": lambda tmp: write_libero(tmp / "libero"),
           "pusht-zarr": lambda tmp: write_pusht(tmp / "pusht_cchi_v7_replay.zarr"),
           "vqbet-kitchen": lambda tmp: write_relay_kitchen(tmp / "relay_kitchen"),
           "vqbet-ant": lambda tmp: write_ant(tmp / "ant"),
           "minari-kitchen": lambda tmp: write_minari_kitchen(tmp / "kitchen-mixed-v2")}

EXPECTED = {  # feature -> shape, fps, task strings per episode
    "libero": ({"observation.images.image": (IMAGE, IMAGE, 3), "observation.images.image2": (IMAGE, IMAGE, 3),
                "observation.state": (8,), "action": (7,)}, 20,
               [LIBERO_TASKS[0][2]] * 2 + [LIBERO_TASKS[1][2]]),
    "pusht-zarr": ({"observation.image": (96, 96, 3), "observation.state": (2,), "action": (2,)}, 10,
                   ["Push the T-shaped block onto the T-shaped target."] * 3),
    "vqbet-kitchen": ({"observation.state": (30,), "action": (9,)}, 12, KITCHEN_TASK_STRINGS),
    "vqbet-ant": ({"observation.state": (29,), "observation.environment_state": (4,), "action": (8,)}, 10,
                  ["reach all four corners of the arena"] * 3),
    "minari-kitchen": ({"observation.state": (30,), "action": (9,)}, 12, [KITCHEN_ENV_TASK] * 3),
}


def convert(fmt: str, source: Path, root: Path, **flags):
    config_cls, run = load_format(fmt)
    return run(config_cls(input=source, root=root, repo_id=f"local/{root.name}", **flags))


@pytest.mark.slow
def test_each_format_needs_only_its_own_extras():
    """Without gymnasium-robotics (the kitchen extra) LIBERO still converts; a kitchen format names the extra."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['gymnasium_robotics'] = None\n"
            "from lerobot_quest.data.convert import load_format, main\n"
            "assert load_format('libero')[0].__name__ == 'LiberoConvertConfig'\n"
            "main(['vqbet-kitchen', '--help'])\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert ("vqbet-kitchen needs the convert,kitchen extras (no module named 'gymnasium_robotics'): "
            "pip install 'lerobot_policy_quest[convert,kitchen]'") in proc.stderr


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """Every format converted once: format -> (source, dataset root)."""
    tmp = tmp_path_factory.mktemp("convert")
    out = {}
    for fmt, write in SOURCES.items():
        source = write(tmp)
        root = tmp / "datasets" / fmt.replace("-", "_")
        flags = {"vqbet-kitchen": {"task_from_completions": True},
                 "libero": {"video": False}}.get(fmt, {})  # PNG: frames compared exactly (video: test_libero.py)
        convert(fmt, source, root, **flags)
        out[fmt] = (source, root)
    return out


def episode_tasks(dataset: LeRobotDataset) -> list[str]:
    return [dataset[int(start)]["task"] for start in dataset.meta.episodes["dataset_from_index"]]


@pytest.mark.parametrize("fmt", list(SOURCES))
def test_converted_dataset_loads_with_env_features(converted, fmt):
    _, root = converted[fmt]
    dataset = LeRobotDataset(f"local/{root.name}", root=root)
    shapes, fps, tasks = EXPECTED[fmt]
    assert {key: tuple(dataset.meta.features[key]["shape"]) for key in shapes} == shapes
    assert not set(dataset.meta.features) & {"observation.environment_state"} - set(shapes)
    assert dataset.fps == fps and dataset.meta.info.codebase_version == "v3.0"
    assert dataset.num_episodes == len(LENGTHS) and list(dataset.meta.episodes["length"]) == LENGTHS
    assert episode_tasks(dataset) == tasks
    assert [int(dataset[i]["episode_index"]) for i in (0, LENGTHS[0] - 1, LENGTHS[0])] == [0, 0, 1]


def released_values(fmt: str, source: Path) -> dict[str, list[np.ndarray]]:
    """Per feature, each episode's values as the released files hold them (what the dataset must store)."""
    if fmt == "vqbet-kitchen":  # time-major (T, N, ...)
        observations, actions = (np.load(source / f"{name}_seq.npy") for name in ("observations", "actions"))
        return {"observation.state": [observations[:n, e, :30] for e, n in enumerate(LENGTHS)],
                "action": [actions[:n, e] for e, n in enumerate(LENGTHS)]}
    if fmt == "minari-kitchen":  # T + 1 observations: robot qpos [:9], object qpos [18:39]; the last one dropped
        with h5py.File(source / "data" / "main_data.hdf5") as handle:
            episodes = [handle[f"episode_{e}"] for e in range(len(LENGTHS))]
            return {"observation.state": [np.concatenate([g["observations/observation"][:-1, :9],
                                                          g["observations/observation"][:-1, 18:39]], axis=1)
                                          for g in episodes],
                    "action": [g["actions"][:] for g in episodes]}
    if fmt == "vqbet-ant":  # episode-major (N, T, ...); goal_save: 4 corners (8), then the 4 reached flags
        state, goals, actions = (np.load(source / f"{name}_save.npy") for name in ("ob", "goal", "a"))
        return {"observation.state": [state[e, :n] for e, n in enumerate(LENGTHS)],
                "observation.environment_state": [goals[e, :n, 8:] for e, n in enumerate(LENGTHS)],
                "action": [actions[e, :n] for e, n in enumerate(LENGTHS)]}
    assert fmt == "pusht-zarr"
    store = zarr.open_group(str(source), mode="r")
    ends = np.asarray(store["meta/episode_ends"][:])
    starts = np.concatenate([[0], ends[:-1]])
    values = {"observation.state": store["data/state"][:, :2], "action": store["data/action"][:],
              "observation.image": np.round(store["data/img"][:]).astype(np.uint8)}
    return {key: [value[a:b] for a, b in zip(starts, ends, strict=True)] for key, value in values.items()}


@pytest.mark.parametrize("fmt", ["vqbet-kitchen", "minari-kitchen", "vqbet-ant", "pusht-zarr"])
def test_converted_values_are_the_released_ones(converted, fmt):
    """Every frame of every episode holds the released file's values; PushT's images, stored as video, within a
    few levels at the first and last frame of each episode."""
    source, root = converted[fmt]
    dataset = LeRobotDataset(f"local/{root.name}", root=root)
    expected = released_values(fmt, source)
    columns = dataset.hf_dataset.with_format("numpy")[:]
    starts = np.concatenate([[0], np.cumsum(LENGTHS)[:-1]])
    for key, episodes in expected.items():
        for episode, (start, values) in enumerate(zip(starts, episodes, strict=True)):
            if key == "observation.image":  # decoded frames (C, H, W) in [0, 1]
                got = np.stack([(dataset[int(start) + t][key].numpy().transpose(1, 2, 0) * 255).round()
                                for t in (0, len(values) - 1)]).astype(np.uint8)
                error = np.abs(got.astype(np.float64) - values[[0, -1]])
                assert error.mean() < 3 and error.max() < 40, (key, episode, error.mean(), error.max())
                continue
            got = np.stack(columns[key][start: start + len(values)])
            np.testing.assert_allclose(got, values, rtol=0, atol=1e-6, err_msg=f"{key}, episode {episode}")


def _quaternion_xyzw(axis_angle: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(axis_angle)
    return np.concatenate([axis_angle / angle * np.sin(angle / 2), [np.cos(angle / 2)]])


def test_libero_frames_equal_lerobot_env_observations_after_its_processor(converted):
    """Feed the file's raw robosuite frame and robot state through LeRobot's own env path (`preprocess_observation`
    + `LiberoProcessorStep`): the result is the converted frame, images (rotated 180 degrees) and 8-d state alike."""
    from lerobot.envs.utils import preprocess_observation
    from lerobot.processor import LiberoProcessorStep

    source, root = converted["libero"]
    dataset = LeRobotDataset(f"local/{root.name}", root=root)
    step = 4
    frame = dataset[LENGTHS[0] + step]  # task 0, demo_1
    with h5py.File(source / f"{LIBERO_TASKS[0][0]}_demo.hdf5") as handle:
        obs = {key: value[step] for key, value in handle["data/demo_1/obs"].items()}
        action = handle["data/demo_1/actions"][step]
    batch = lambda x: np.asarray(x)[None]  # noqa: E731  (a vector env of one)
    raw = {"pixels": {"image": batch(obs["agentview_rgb"]), "image2": batch(obs["eye_in_hand_rgb"])},
           "robot_state": {"eef": {"pos": batch(obs["ee_pos"]), "quat": batch(_quaternion_xyzw(obs["ee_ori"])),
                                   "mat": batch(np.eye(3))},
                           "gripper": {"qpos": batch(obs["gripper_states"]), "qvel": batch(np.zeros(2))},
                           "joints": {"pos": batch(obs["joint_states"]), "vel": batch(np.zeros(7))}}}
    env_obs = LiberoProcessorStep().observation(preprocess_observation(raw))
    for key in ("observation.images.image", "observation.images.image2"):
        np.testing.assert_allclose(frame[key].numpy(), env_obs[key][0].numpy(), atol=1e-6)
    np.testing.assert_allclose(frame["observation.state"].numpy(), env_obs["observation.state"][0].numpy(), atol=1e-5)
    np.testing.assert_allclose(frame["action"].numpy(), action, rtol=1e-6)


def test_pusht_keypoints_match_gym_pusht():
    """The environment_state we compute from block poses equals what gym-pusht's env observes."""
    import gymnasium as gym
    import gym_pusht  # noqa: F401

    env = gym.make("gym_pusht/PushT-v0", obs_type="environment_state_agent_pos")
    poses, keypoints = [], []
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        for _ in range(5):
            poses.append(info["block_pose"])
            keypoints.append(obs["environment_state"])
            obs, _, _, _, info = env.step(env.action_space.sample())
    env.close()
    np.testing.assert_allclose(tee_keypoints(np.array(poses)), np.array(keypoints), atol=1e-6)


def test_pusht_environment_state_variant(tmp_path):
    source = write_pusht(tmp_path / "pusht.zarr")
    dataset = convert("pusht-zarr", source, tmp_path / "out", obs_type="environment_state_agent_pos")
    assert set(dataset.meta.features) >= {"observation.environment_state", "observation.state"}
    assert "observation.image" not in dataset.meta.features
    state = zarr.open_group(str(source), mode="r")["data/state"][:]
    np.testing.assert_allclose(dataset[3]["observation.environment_state"].numpy(), tee_keypoints(state[3:4, 2:])[0],
                               rtol=1e-5)


def test_episode_major_relay_kitchen(tmp_path):
    """`--time_major=false` reads a copy saved (N, T, ...); the default reading of it is refused, not misread.
    The default task string is the kitchen env's (what lerobot-eval --env.type=kitchen reports)."""
    from lerobot_quest.envs.kitchen import KitchenStateEnv

    folder = write_relay_kitchen(tmp_path / "relay")
    for name in ("observations_seq", "actions_seq", "existence_mask"):
        np.save(folder / f"{name}.npy", np.swapaxes(np.load(folder / f"{name}.npy"), 0, 1))
    with pytest.raises(ConvertInputError, match="existence_mask.*not a prefix of ones"):
        convert("vqbet-kitchen", folder, tmp_path / "wrong")
    dataset = convert("vqbet-kitchen", folder, tmp_path / "out", time_major=False)
    assert list(dataset.meta.episodes["length"]) == LENGTHS
    env = KitchenStateEnv()
    assert episode_tasks(dataset) == [env.task_description] * 3 == [KITCHEN_ENV_TASK] * 3
    env.close()


@pytest.mark.slow
def test_lerobot_train_iterates_converted_libero(converted, tmp_path):
    """Two cameras, state and language tasks through both QueST stages."""
    _, root = converted["libero"]
    proc = train(root, tmp_path / "run", *TINY_QUEST, "--steps=4", "--policy.tokenizer_steps=2", "--save_freq=4")
    assert "stage:2" in proc.stdout + proc.stderr
    assert (tmp_path / "run" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()


@pytest.mark.slow
def test_cli_converts_then_refuses_to_overwrite(tmp_path):
    source = write_ant(tmp_path / "ant")
    root = tmp_path / "datasets" / "ant"
    flags = [f"--input={source}", f"--root={root}", "--repo_id=local/ant"]
    run_cli("lerobot-quest-convert", "vqbet-ant", *flags)
    assert LeRobotDataset("local/ant", root=root).num_episodes == len(LENGTHS)
    with pytest.raises(SystemExit, match=f"vqbet-ant: dataset root {root} already exists; pass --overwrite=true"):
        main(["vqbet-ant", *flags])
    assert sorted(p.name for p in root.parent.iterdir()) == ["ant"]


def test_overwrite_replaces_only_when_complete(converted, tmp_path):
    """A failing conversion (NaN found mid-write) keeps the old dataset; a good one replaces it."""
    root = tmp_path / "datasets" / "kitchen"
    convert("vqbet-ant", converted["vqbet-ant"][0], root)
    bad = write_relay_kitchen(tmp_path / "nan_kitchen", nan=True)
    with pytest.raises(ConvertInputError, match=r"actions_seq \(episode 2\).*NaN"):
        convert("vqbet-kitchen", bad, root, overwrite=True)
    assert tuple(LeRobotDataset("local/kitchen", root=root).meta.features["action"]["shape"]) == (8,)
    assert sorted(p.name for p in root.parent.iterdir()) == ["kitchen"]
    good = write_relay_kitchen(tmp_path / "good_kitchen")
    assert tuple(convert("vqbet-kitchen", good, root, overwrite=True).meta.features["action"]["shape"]) == (9,)
    assert sorted(p.name for p in root.parent.iterdir()) == ["kitchen"]


def _corrupt(path: Path) -> Path:
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + b"not really" * 10)
    return path


def _truncate(path: Path) -> Path:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def _corrupt_zarr(store: Path, name: str) -> Path:
    (store / "data" / "action" / name).write_bytes(b"garbage{")
    return store


BAD_INPUTS = {
    # corrupt / unreadable
    "libero-not-hdf5": ("libero", lambda t: _corrupt(write_libero(t / "l") / f"{LIBERO_TASKS[1][0]}_demo.hdf5"),
                        rf"{LIBERO_TASKS[1][0]}_demo\.hdf5: cannot open LIBERO demonstration file as HDF5"),
    "minari-truncated-file": ("minari-kitchen", lambda t: _truncate(write_minari_kitchen(t / "m") / "data" /
                                                                    "main_data.hdf5"),
                              r"main_data\.hdf5: cannot open Minari dataset file as HDF5"),
    "ant-npy-garbage": ("vqbet-ant", lambda t: (_corrupt(write_ant(t / "a") / "a_save.npy"), t / "a")[1],
                        r"a_save\.npy: cannot read a_save\.npy"),
    "pusht-not-a-store": ("pusht-zarr", lambda t: (t / "p.zarr").mkdir() or t / "p.zarr",
                          r"p\.zarr: cannot open as a zarr group"),
    "pusht-corrupt-array-metadata": ("pusht-zarr", lambda t: _corrupt_zarr(write_pusht(t / "p.zarr"), ".zarray"),
                                     r"p\.zarr: cannot open zarr array 'data/action' \(JSONDecodeError"),
    "pusht-corrupt-chunk": ("pusht-zarr", lambda t: _corrupt_zarr(write_pusht(t / "p.zarr"), "0.0"),
                            r"p\.zarr: cannot read 'data/action'"),
    # truncated
    "pusht-ends-past-data": ("pusht-zarr", lambda t: write_pusht(t / "p.zarr", ends=[12, 27, 40]),
                             r"p\.zarr: 'meta/episode_ends' ends at step 40 but 'data/action' has 37"),
    "libero-obs-shorter-than-actions": ("libero", lambda t: write_libero(t / "l", short="gripper_states"),
                                        rf"{LIBERO_TASKS[0][0]}_demo\.hdf5: 'data/demo_0/obs/gripper_states' has 11 "
                                        r"steps but 'data/demo_0/actions' has 12"),
    "minari-actions-mismatch": ("minari-kitchen", lambda t: write_minari_kitchen(t / "m", extra_action=True),
                                r"main_data\.hdf5: 'episode_0/observations/observation' has 13 steps and "
                                r"'episode_0/actions' 13"),
    # mislabelled
    "libero-missing-camera": ("libero", lambda t: write_libero(t / "l", drop="eye_in_hand_rgb"),
                              rf"{LIBERO_TASKS[0][0]}_demo\.hdf5: missing dataset 'data/demo_0/obs/eye_in_hand_rgb'"),
    "minari-missing-actions": ("minari-kitchen", lambda t: write_minari_kitchen(t / "m", drop_actions_of=1),
                               r"main_data\.hdf5: missing dataset 'episode_1/actions'"),
    "kitchen-wrong-obs-dim": ("vqbet-kitchen", lambda t: write_relay_kitchen(t / "k", obs_dim=59),
                              r"observations_seq\.npy: 'observations_seq' has shape \(18, 3, 59\), expected "
                              r"\(18, 3, 60\)"),
    "ant-wrong-action-dim": ("vqbet-ant", lambda t: write_ant(t / "a", action_dim=7),
                             r"a_save\.npy: 'a_save' has shape \(3, 17, 7\), expected \(3, 17, 8\)"),
    "pusht-wrong-state-dim": ("pusht-zarr", lambda t: write_pusht(t / "p.zarr", state_dim=4),
                              r"p\.zarr: 'data/state' has shape \(37, 4\), expected \(N, 5\)"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_refused_naming_key_and_file(case, tmp_path):
    fmt, make, message = BAD_INPUTS[case]
    (tmp_path / "src").mkdir()
    source = make(tmp_path / "src")
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(ConvertInputError, match=message):
        convert(fmt, source, out / "dataset")
    assert list(out.iterdir()) == []


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                    reason="libsvtav1 moves its caller to SCHED_FIFO only where it may: as root")
def test_writing_a_video_dataset_leaves_the_scheduling_policy_as_it_was(tmp_path):
    features = {"observation.image": {"dtype": "image", "shape": (64, 64, 3), "names": ["height", "width", "channel"]},
                "action": {"dtype": "float32", "shape": (2,), "names": None}}
    frames = [{"observation.image": np.full((64, 64, 3), 40 * t, np.uint8), "action": np.zeros(2, np.float32),
               "task": "t"} for t in range(4)]
    before = os.sched_getscheduler(0)
    write_dataset(tmp_path / "video", "local/video", fps=10, features=features, episodes=[frames])
    assert os.sched_getscheduler(0) == before == os.SCHED_OTHER
