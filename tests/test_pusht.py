"""PushT demonstrations from our scripted expert: its physics copy, the datasets it writes (features and frames
as LeRobot's pusht env gives them, episodes that succeed by gym-pusht's own check), bad input, and the real
lerobot-train / lerobot-eval --env.type=pusht on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tests.conftest import TINY_QUEST, load_json, run_cli, train
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.data.pusht import TRAIN_SEED_OFFSET, ExpertReport, PushSimulator, Tee, pusht_episodes
from lerobot_quest.envs.pusht import PUSHT_TASK, make_pusht_env

SEED = 3
EPISODES = 2

# The layout of the Hub's lerobot/pusht (meta/info.json, LeRobotDataset v3.0): what a policy trained on our data
# must find when a user swaps in the Hub's dataset, and the other way round.
HUB_PUSHT_FEATURES = {
    "observation.image": ("video", [96, 96, 3], ["height", "width", "channel"]),
    "observation.state": ("float32", [2], {"motors": ["motor_0", "motor_1"]}),
    "action": ("float32", [2], {"motors": ["motor_0", "motor_1"]}),
    "next.reward": ("float32", [1], None),
    "next.done": ("bool", [1], None),
    "next.success": ("bool", [1], None),
    "episode_index": ("int64", [1], None),
    "frame_index": ("int64", [1], None),
    "timestamp": ("float32", [1], None),
    "index": ("int64", [1], None),
    "task_index": ("int64", [1], None),
}


@pytest.fixture(scope="module")
def pusht_datasets(tmp_path_factory) -> dict[str, Path]:
    """The same expert episodes recorded with both of LeRobot's pusht observation types (PNG rows, so frames
    compare exactly)."""
    base = tmp_path_factory.mktemp("pusht")
    roots = {}
    for obs_type in ("pixels_agent_pos", "environment_state_agent_pos"):
        roots[obs_type] = base / obs_type
        generate(GenerateConfig(env="pusht", obs_type=obs_type, episodes_per_task=EPISODES, seed=SEED,
                                root=roots[obs_type], repo_id=f"local/{obs_type}", video=False))
    return roots


def columns(root: Path) -> dict[str, np.ndarray]:
    return LeRobotDataset(f"local/{root.name}", root=root).hf_dataset.with_format("numpy")[:]


def test_private_simulator_follows_the_env_step_for_step():
    """The planner's rebuilt pymunk world moves the agent and the T as gym-pusht's own env does."""
    env = make_pusht_env("environment_state_agent_pos")
    env.reset(seed=5)
    world = env.unwrapped
    simulator = PushSimulator(world)
    simulator.set_state(np.array(world.agent.position), np.array([*world.block.position, world.block.angle]))
    rng = np.random.default_rng(0)
    block = np.array(world.block.position)
    moved = 0.0
    for _ in range(40):  # drive the agent into the T so that the contacts are exercised
        target = block + rng.normal(0, 30, 2)
        env.step(target.astype(np.float32))
        simulator.step(target.astype(np.float32))
        np.testing.assert_allclose(simulator.agent.position, world.agent.position, atol=1e-3)
        np.testing.assert_allclose(simulator.block_pose, [*world.block.position, world.block.angle], atol=1e-3)
        moved = max(moved, float(np.linalg.norm(np.array(world.block.position) - block)))
    env.close()
    assert moved > 5.0  # the T was pushed, not just left alone


def test_the_expert_records_the_pinned_episodes():
    """The committed PushT benchmarks (benchmarks/pusht.py) regenerate their demonstrations on every fresh machine:
    a planner change that alters a decision (a faster geometry routine that rounds differently, a new candidate
    push) would make their numbers irreproducible. The first two episodes of seed 0, as every benchmark records them
    (5 % perturbation steps), pinned: their lengths, and their actions summed."""
    episodes = [np.stack([frame["action"] for frame in episode]).astype(np.float64)
                for episode in pusht_episodes(2, 0, 0.05, 300, "environment_state_agent_pos")]
    assert [len(e) for e in episodes] == [111, 170]
    np.testing.assert_allclose([e.sum(0) for e in episodes], [[28978.395233, 30315.747047],
                                                              [38711.503495, 59439.494354]], rtol=1e-9)


def test_expert_labels_keep_the_perturbed_states_and_relabel_only_the_perturbation_steps():
    """DART-style labels: the same episode (observations) as with the executed pushes recorded, each
    perturbation step labelled with the expert's action in that state instead, every other step unchanged."""
    noise, seed = 0.2, 0
    reports = {"executed": ExpertReport(), "expert": ExpertReport()}
    (executed,), (expert,) = (list(pusht_episodes(1, seed, noise, 300, "environment_state_agent_pos", report,
                                                  perturbation_labels=labels)) for labels, report in reports.items())
    assert all(report.attempts == 1 for report in reports.values())  # so the draws below are this episode's
    # The generator's draws, replayed: one uniform a step, and a perturbation's two normals where it is below noise.
    rng, perturbed = np.random.default_rng(seed), []
    for _ in executed:
        perturbed.append(bool(rng.random() < noise))
        if perturbed[-1]:
            rng.normal(size=2)
    assert len(executed) == len(expert) and 0.1 * len(executed) < sum(perturbed) < 0.3 * len(executed)
    for step, (a, b) in enumerate(zip(executed, expert)):
        np.testing.assert_array_equal(a["observation.environment_state"], b["observation.environment_state"])
        np.testing.assert_array_equal(a["observation.state"], b["observation.state"])
        assert (not np.array_equal(a["action"], b["action"])) == perturbed[step], step


def test_tee_geometry_is_gym_pusht_s():
    import pymunk
    from gym_pusht.envs.pusht import PushTEnv

    tee = Tee.from_gym_pusht()
    _, shapes = PushTEnv.add_tee(pymunk.Space(), (0, 0), 0)
    np.testing.assert_array_equal(tee.keypoints, PushTEnv.get_keypoints(shapes))
    x, y = tee.outline[:, 0], tee.outline[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area == pytest.approx(120 * 30 + 30 * 90)  # counter-clockwise (positive), the T's area
    # Outward normals: a step along one leaves the T, a step against it enters.
    assert not any(_inside(c + 2 * n, tee.outline) for c, n in zip(tee.contacts, tee.normals))
    assert all(_inside(c - 2 * n, tee.outline) for c, n in zip(tee.contacts, tee.normals))


def _inside(point: np.ndarray, polygon: np.ndarray) -> bool:
    from shapely.geometry import Point, Polygon

    return Polygon(polygon).contains(Point(point))


def test_dataset_has_the_hub_pusht_layout_and_the_env_s_observations(pusht_datasets):
    """info.json lists lerobot/pusht's features (fps 10), and the policy features LeRobot reads off our dataset
    are the ones its pusht env and observation processor produce, for both observation types."""
    from lerobot.envs.configs import PushtEnv
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import close_envs, preprocess_observation
    from lerobot.utils.feature_utils import dataset_to_policy_features

    pixels = load_json(pusht_datasets["pixels_agent_pos"] / "meta" / "info.json")
    assert pixels["fps"] == 10 and pixels["codebase_version"] == "v3.0"
    layout = {key: (spec["dtype"], spec["shape"], spec["names"]) for key, spec in pixels["features"].items()}
    assert layout == {**HUB_PUSHT_FEATURES, "observation.image": ("image", [96, 96, 3], ["height", "width", "channel"])}
    state = load_json(pusht_datasets["environment_state_agent_pos"] / "meta" / "info.json")
    assert set(state["features"]) == set(HUB_PUSHT_FEATURES) - {"observation.image"} | {"observation.environment_state"}
    assert state["features"]["observation.environment_state"]["shape"] == [16]
    for obs_type, root in pusht_datasets.items():
        envs = make_env(PushtEnv(obs_type=obs_type), n_envs=1)
        (env,) = [e for group in envs.values() for e in group.values()]
        obs, _ = env.reset(seed=0)
        env_obs = preprocess_observation(obs)
        close_envs(envs)
        features = dataset_to_policy_features(load_json(root / "meta" / "info.json")["features"])
        observed = {key: tuple(value.shape[1:]) for key, value in env_obs.items()}
        assert observed == {key: tuple(f.shape) for key, f in features.items() if key.startswith("observation")}


def test_episodes_replay_to_success_and_frames_are_the_env_s(pusht_datasets):
    """Replaying each episode's actions from its reset seed in LeRobot's pusht env gives the recorded frames
    (camera, agent position, keypoints, rewards), and the env's own success check fires at the last step and
    not before."""
    data = {obs_type: columns(root) for obs_type, root in pusht_datasets.items()}
    # The expert reads the simulator, not the observations: both recordings hold the same episodes.
    np.testing.assert_array_equal(data["pixels_agent_pos"]["action"], data["environment_state_agent_pos"]["action"])
    for obs_type, recording in data.items():
        env = make_pusht_env(obs_type)
        for episode in range(EPISODES):
            frames = {key: value[recording["episode_index"] == episode] for key, value in recording.items()}
            obs, _ = env.reset(seed=TRAIN_SEED_OFFSET + SEED + episode)
            for t, action in enumerate(frames["action"]):
                if obs_type == "pixels_agent_pos":
                    np.testing.assert_array_equal(np.asarray(frames["observation.image"][t]), obs["pixels"])
                else:
                    np.testing.assert_allclose(frames["observation.environment_state"][t], obs["environment_state"],
                                               atol=1e-3)
                np.testing.assert_allclose(frames["observation.state"][t], obs["agent_pos"], atol=1e-3)
                obs, reward, terminated, _, info = env.step(action)
                assert terminated == (t == len(frames["action"]) - 1), (obs_type, episode, t)
                assert np.ravel(frames["next.success"][t])[0] == np.ravel(frames["next.done"][t])[0] == terminated
                assert np.ravel(frames["next.reward"][t])[0] == pytest.approx(reward, abs=1e-6)
            assert info["is_success"] and info["coverage"] > 0.95
        env.close()


@pytest.mark.parametrize("overrides, message", [
    ({"obs_type": "state"},
     r"--obs_type of --env=pusht must be one of \('pixels_agent_pos', 'environment_state_agent_pos'\)"),
    ({"obs_type": "pixels"}, "--obs_type of --env=pusht must be one of"),
    ({"noise": 1.5}, "--noise for pusht is the fraction of perturbation steps"),
    ({"perturbation_labels": "random"}, r"--perturbation_labels must be one of \('executed', 'expert'\)"),
])
def test_bad_generator_input_names_the_flag(overrides, message, tmp_path):
    root = tmp_path / "pusht"
    with pytest.raises(ValueError, match=message):
        generate(GenerateConfig(env="pusht", episodes_per_task=1, root=root, repo_id="local/pusht", **overrides))
    assert not root.exists() and not list(tmp_path.iterdir())  # nothing written, no staging folder left


def test_perturbation_labels_are_pusht_s_only(tmp_path):
    with pytest.raises(ValueError, match="--perturbation_labels is pusht's"):
        generate(GenerateConfig(env="maze", episodes_per_task=1, root=tmp_path / "maze", perturbation_labels="expert"))
    assert not list(tmp_path.iterdir())


def test_existing_root_is_kept(pusht_datasets):
    root = pusht_datasets["environment_state_agent_pos"]
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    with pytest.raises(FileExistsError, match=f"dataset root {root} already exists; pass --overwrite=true"):
        generate(GenerateConfig(env="pusht", obs_type="environment_state_agent_pos", episodes_per_task=1, root=root,
                                repo_id="local/again"))
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before
    assert LeRobotDataset("local/again", root=root).num_episodes == EPISODES


@pytest.mark.slow
@pytest.mark.parametrize("obs_type", ["pixels_agent_pos", "environment_state_agent_pos"])
def test_generate_train_and_lerobot_eval_on_pusht(obs_type, tmp_path):
    """The README's PushT path with the real commands: lerobot-quest-generate (video), lerobot-train, and
    lerobot-eval on LeRobot's own pusht env with its default flags (the task string our dataset stores is
    PushT's, which the env does not report: a single-task policy needs none)."""
    data = tmp_path / "pusht"
    run_cli("lerobot-quest-generate", "--env=pusht", f"--obs_type={obs_type}", "--episodes_per_task=5",
            f"--root={data}", "--repo_id=local/pusht")
    dataset = LeRobotDataset("local/pusht", root=data)
    assert dataset.num_episodes == 5 and dataset.meta.tasks.index.tolist() == [PUSHT_TASK]
    run = tmp_path / "run"
    train(data, run, *TINY_QUEST, "--steps=2", "--save_freq=2", "--policy.tokenizer_steps=1")
    run_cli("lerobot-eval", f"--policy.path={run / 'checkpoints' / 'last' / 'pretrained_model'}", "--env.type=pusht",
            f"--env.obs_type={obs_type}", "--env.episode_length=10", "--eval.n_episodes=2", "--eval.batch_size=2",
            "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}", "--policy.device=cpu")
    overall = load_json(tmp_path / "eval" / "eval_info.json")["overall"]
    # Two 10-step episodes ran: gym-pusht rewards coverage, finite and in [0, 1] at every step; an untrained policy
    # cannot finish the task in 10 steps.
    assert overall["n_episodes"] == 2 and overall["pc_success"] == 0.0, overall
    assert 0.0 <= overall["avg_max_reward"] <= 1.0 and np.isfinite(overall["avg_sum_reward"]), overall
