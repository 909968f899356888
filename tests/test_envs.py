"""The kitchen, ant_multimodal and maze envs through LeRobot's make_env, their goal bookkeeping and metrics, the
maze expert through lerobot-quest-generate, and a tiny QueST trained and evaluated by lerobot-eval on each env;
MetaWorld's `pixels_robot_state` (the QueST authors' observation) in the env, in recorded demonstrations and end
to end."""

from __future__ import annotations

import math
from itertools import permutations
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.factory import make_env

from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.envs.ant import ANT_GOALS, AntMultimodalEnvConfig
from lerobot_quest.envs.kitchen import (KITCHEN_TASKS, KitchenEnvConfig, joint_positions, kitchen_features,
                                        task_distances)
from lerobot_quest.envs.maze import MAZE_FPS, MAZE_GOALS, MazeEnvConfig, maze_features
from lerobot_quest.envs.metaworld import (AUTHORS_CORNER2_POS, MetaWorldStateEnvConfig, metaworld_features,
                                          task_description)
from lerobot_quest.envs.multigoal import (GoalProgress, goal_order_entropy, orders_from_flags, points_within,
                                         reach_fractions)
from tests.conftest import TINY_QUEST, assert_evaluated, load_json, run_cli, train


def single_env(cfg):
    """The one env inside the vector env LeRobot's make_env builds from `cfg`."""
    (suite,) = make_env(cfg, n_envs=1).values()
    return suite[0], suite[0].envs[0]


def random_episodes(cfg, n_episodes: int, steps: int, scale: float, seed: int = 0):
    """Short episodes of uniform random actions in [-scale, scale], recorded in the env's dataset layout."""
    _, env = single_env(cfg)
    rng = np.random.default_rng(seed)
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        frames = []
        for _ in range(steps):
            action = rng.uniform(-scale, scale, env.action_space.shape).astype(np.float32)
            frame = {"observation.state": obs["agent_pos"].astype(np.float32), "action": action,
                     "task": env.task_description}
            if "environment_state" in obs:
                frame["observation.environment_state"] = obs["environment_state"].astype(np.float32)
            frames.append(frame)
            obs, *_ = env.step(action)
        yield frames
    env.close()


@pytest.mark.parametrize(("env_type", "value"), [("maze", float("inf")), *((env_type, float("nan")) for env_type in (
    "maze", "kitchen", "ant_multimodal", "metaworld_state"))], ids=lambda v: str(v))
def test_non_finite_actions_are_refused_naming_the_env(env_type, value):
    """Clipping keeps NaN and MuJoCo resets an unstable simulation silently: without the refusal a policy
    emitting NaN scores like an idle one and lerobot-eval exits 0."""
    from lerobot.envs.configs import EnvConfig

    vector_env, env = single_env(EnvConfig.get_choice_class(env_type)())
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[1] = value
    with pytest.raises(ValueError, match=rf"env.type={env_type}: the action holds NaN or inf \(first at action\[1\]"):
        env.step(action)
    vector_env.close()


# --- goal bookkeeping and metrics ------------------------------------------------------------------------------

def test_goal_progress_records_each_goal_once_in_order():
    progress = GoalProgress(4)
    assert progress.mark([2]) == 1 and progress.mark([2, 0]) == 1 and progress.mark([]) == 0
    assert progress.order == [2, 0] and progress.reached.tolist() == [1, 0, 1, 0] and not progress.complete
    assert progress.mark([3, 1]) == 2
    assert progress.info() == {"goals_reached": 4, "goal_order": [2, 0, 3, 1], "is_success": True}
    with pytest.raises(IndexError, match="goal index 4"):
        progress.mark([4])
    progress.reset()
    assert progress.info() == {"goals_reached": 0, "goal_order": [], "is_success": False}


def test_points_within_radius():
    goals = np.array(MAZE_GOALS)
    assert points_within(np.array([1.1, 1.1, 5.0, 5.0]), goals, 0.25) == [3]
    assert points_within(np.array([0.0, 0.0]), goals, 0.25) == []
    assert points_within(np.array([0.0, 0.0]), goals, 1.5) == [0, 1, 2, 3]


def test_goal_order_entropy_and_reach_fractions():
    all_orders = [list(p) for p in permutations(range(4))]
    assert goal_order_entropy(all_orders) == pytest.approx(math.log2(24))
    assert goal_order_entropy(all_orders, length=1) == pytest.approx(2.0)  # 4 first goals, equally often
    assert goal_order_entropy([[0, 1, 2, 3]] * 5) == 0.0
    assert goal_order_entropy([[0, 1], [1, 0], [0, 1], [1, 0]]) == pytest.approx(1.0)
    # pk-entropy: episodes with fewer than k goals do not count; the rest count by their first k goals.
    orders = [[0, 1, 2, 3], [0, 1, 3, 2], [1, 0], [2]]
    p = np.array([2 / 3, 1 / 3])  # (0, 1) twice, (1, 0) once
    assert goal_order_entropy(orders, length=2) == pytest.approx(-(p * np.log2(p)).sum())
    assert goal_order_entropy(orders, length=4) == pytest.approx(1.0)
    assert goal_order_entropy([[0]], length=2) == 0.0
    assert reach_fractions(orders, 4) == [1.0, 0.75, 0.5, 0.5]
    assert reach_fractions([["microwave", "kettle"], []], 2) == [0.5, 0.5]
    with pytest.raises(ValueError, match="length"):
        goal_order_entropy(orders, length=0)


def test_goal_orders_read_off_the_reached_flags():
    flags = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [0, 1, 0, 1], [1, 1, 0, 1],  # episode 0: 1, 3, 0, then 2
                      [0, 0, 0, 0], [0, 0, 1, 0]], dtype=np.float32)          # episode 1: 2, then 0 or 1 or 3
    episodes = np.array([0, 0, 0, 0, 1, 1])
    assert orders_from_flags(flags, episodes, [4, 1]) == [[1, 3, 0, 2], [2]]
    assert orders_from_flags(flags, episodes, [3, 1]) == [[1, 3, 0], [2]]
    # A last goal that the flags cannot show: the only one left, else the one that came nearest over the episode
    # (as a fraction of its first distance), else unknown.
    assert orders_from_flags(flags, episodes, [4, 2]) == [[1, 3, 0, 2], [2]]
    distances = np.ones((6, 4))
    distances[5, 3] = 0.1
    assert orders_from_flags(flags, episodes, [4, 2], distances) == [[1, 3, 0, 2], [2, 3]]
    # Kitchen: goal 0 (a door swinging shut) worked on from 3.0 to 1.3, goal 1 never touched at 1.2.
    distances = np.array([[9, 9, 9, 9], [9, 9, 9, 9], [9, 9, 9, 9], [9, 9, 9, 9],
                          [3.0, 1.2, 5.0, 4.0], [1.3, 1.2, 0.5, 4.0]])
    assert orders_from_flags(flags, episodes, [4, 2], distances) == [[1, 3, 0, 2], [2, 0]]


# --- the envs through make_env ---------------------------------------------------------------------------------

def test_maze_goals_reached_by_placing_the_ball():
    vec, env = single_env(MazeEnvConfig(episode_length=50, obs_type="pixels_state", image_size=32))
    obs, _ = vec.reset(seed=0)
    assert obs["agent_pos"].shape == (1, 4) and obs["environment_state"].tolist() == [[0, 0, 0, 0]]
    assert obs["pixels"].shape == (1, 32, 32, 3) and obs["pixels"].std() > 0
    rewards = []
    for goal in (2, 0, 3, 1):
        env.set_position(MAZE_GOALS[goal])
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        rewards.append(reward)
    assert rewards == [1.0, 1.0, 1.0, 1.0] and terminated and not truncated
    assert info == {"goals_reached": 4, "goal_order": [2, 0, 3, 1], "is_success": True}
    assert obs["environment_state"].tolist() == [1, 1, 1, 1]
    obs, _ = env.reset(seed=1)
    assert obs["environment_state"].tolist() == [0, 0, 0, 0] and np.abs(obs["agent_pos"][:2]).max() <= 0.25
    env.set_position([0.0, 1.45])  # beyond the top wall's inner face: the wall pushes the ball back
    for _ in range(3):
        env.step(np.array([0.0, 1.0]))
    assert env.state[1] < 1.45
    vec.close()


def test_ant_arena_physics_and_goals():
    vec, env = single_env(AntMultimodalEnvConfig(episode_length=3))
    obs, _ = vec.reset(seed=0)
    assert obs["agent_pos"].shape == (1, 29) and obs["environment_state"].shape == (1, 4)
    assert 7.0 <= obs["agent_pos"][0, 0] <= 9.0 and 7.0 <= obs["agent_pos"][0, 1] <= 9.0
    assert env.model.opt.timestep == 0.02 and env.dt == pytest.approx(0.1)
    assert env.model.actuator_gear[:, 0].tolist() == [1.0] * 8 and env.action_space.high.tolist() == [30.0] * 8
    walls = [env.model.geom(f"wall_{i}") for i in range(16)]  # the ring of 8x8 blocks around [-4, 20]^2
    assert {tuple(w.pos[:2]) for w in walls} >= {(-8.0, -8.0), (24.0, 24.0), (8.0, -8.0), (-8.0, 16.0)}
    for step in range(3):
        obs, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
    assert truncated[0] and not terminated[0] and info["final_info"]["goals_reached"][0] == 0
    env.reset(seed=0)
    for goal in (3, 1):
        qpos = env.data.qpos.copy()
        qpos[:2] = ANT_GOALS[goal]
        env.set_state(qpos, np.zeros(env.model.nv))
        obs, reward, *_, info = env.step(np.zeros(8))
        assert reward == 1.0
    assert info["goal_order"] == [3, 1] and obs["environment_state"].tolist() == [0, 1, 0, 1]
    vec.close()


def test_kitchen_tasks_completed_by_setting_joints():
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    vec, env = single_env(KitchenEnvConfig(tasks=["microwave", "kettle"], episode_length=2,
                                           obs_type="pixels_state", image_size=32))
    obs, _ = vec.reset(seed=0)
    assert obs["agent_pos"].shape == (1, 30) and obs["pixels"].shape == (1, 32, 32, 3)
    # observation.state is the 30 joint positions (robot, then objects), up to FrankaKitchen's observation noise
    np.testing.assert_allclose(obs["agent_pos"][0], env._env.data.qpos, atol=1e-2)
    obs, reward, terminated, truncated, info = vec.step(np.zeros((1, 9)))
    assert reward[0] == 0.0
    for task in ("kettle", "microwave"):
        qpos = env._env.data.qpos.copy()
        qpos[OBS_ELEMENT_INDICES[task]] = OBS_ELEMENT_GOALS[task]
        env.set_joint_positions(qpos)
        obs, reward, terminated, truncated, info = env.step(np.zeros(9))
        assert reward == 1.0
    assert terminated and info["is_success"] and info["goal_order"] == [1, 0]
    assert info["tasks_completed"] == ["kettle", "microwave"]
    vec.close()


def test_kitchen_split_state_and_the_task_check_on_observed_states():
    """environment_state_agent_pos gives the same 30 numbers as the robot's 9 and the objects' 21 (LeRobot's
    diffusion and ACT need an environment state); `task_distances` judges a task on them as the env does."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    cfg = KitchenEnvConfig(obs_type="environment_state_agent_pos", episode_length=3)
    assert cfg.features["agent_pos"].shape == (9,) and cfg.features["environment_state"].shape == (21,)
    features = kitchen_features("environment_state_agent_pos")
    assert features["observation.state"]["shape"] == (9,)
    assert features["observation.environment_state"]["shape"] == (21,)
    vec, env = single_env(cfg)
    obs, _ = env.reset(seed=0)
    state = joint_positions(obs["agent_pos"], obs["environment_state"])
    np.testing.assert_allclose(state, env._env.data.qpos, atol=1e-2)
    assert (task_distances(state[None]) > 1).all()  # nothing done at the reset
    qpos = env._env.data.qpos.copy()
    qpos[OBS_ELEMENT_INDICES["light switch"]] = OBS_ELEMENT_GOALS["light switch"]
    env.set_joint_positions(qpos)
    obs, reward, *_ = env.step(np.zeros(9))
    done = task_distances(joint_positions(obs["agent_pos"], obs["environment_state"])[None])[0] < 1
    assert reward == 1.0 and done.tolist() == [task == "light switch" for task in KITCHEN_TASKS]
    vec.close()


@pytest.mark.parametrize("cfg_cls, kwargs, message", [
    (KitchenEnvConfig, {"tasks": ["microwave", "fridge"]}, "env.tasks"),
    (KitchenEnvConfig, {"tasks": []}, "env.tasks"),
    (KitchenEnvConfig, {"obs_type": "pixels_agent_pos"}, "env.obs_type"),
    (MazeEnvConfig, {"obs_type": "rgb"}, "env.obs_type"),
    (AntMultimodalEnvConfig, {"obs_type": "pixels"}, "env.obs_type"),
    (MetaWorldStateEnvConfig, {"obs_type": "pixels_agent_pos"}, "env.obs_type"),
    (MazeEnvConfig, {"obs_type": "pixels_robot_state"}, "env.obs_type"),  # MetaWorld's only
])
def test_bad_env_config_names_the_field(cfg_cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cfg_cls(**kwargs)


# --- demonstrations, training and lerobot-eval -----------------------------------------------------------------

@pytest.fixture(scope="module")
def maze_dataset(tmp_path_factory) -> Path:
    """Four maze expert episodes written by lerobot-quest-generate's `generate` (in-process: saves a start-up)."""
    root = tmp_path_factory.mktemp("data") / "maze_expert"
    generate(GenerateConfig(env="maze", episodes_per_task=4, root=root, repo_id="local/maze_expert",
                            episode_length=60))
    return root


def test_maze_expert_dataset_visits_all_corners(maze_dataset):
    dataset = LeRobotDataset("local/maze_expert", root=maze_dataset)
    assert dataset.num_episodes == 4 and dataset.fps == MAZE_FPS
    for key, spec in maze_features().items():
        assert tuple(dataset.features[key]["shape"]) == spec["shape"]
    columns = dataset.hf_dataset.with_format("numpy")[:]
    orders = []
    for episode in range(4):
        flags = np.stack(columns["observation.environment_state"][columns["episode_index"] == episode])
        assert np.all(np.diff(flags, axis=0) >= 0)  # goals stay reached
        assert flags[-1].sum() == 3  # the last frame is the step before the fourth corner
        first_step = [int(np.argmax(flags[:, g] > 0)) if flags[:, g].any() else len(flags) for g in range(4)]
        orders.append(tuple(np.argsort(first_step, kind="stable")))
    assert len(set(orders)) > 1  # the expert picks a random order per episode
    with pytest.raises(FileExistsError, match="already exists"):
        generate(GenerateConfig(env="maze", episodes_per_task=1, root=maze_dataset, repo_id="local/maze_expert"))
    assert LeRobotDataset("local/maze_expert", root=maze_dataset).num_episodes == 4


@pytest.mark.slow
@pytest.mark.parametrize("env_type", ["maze", "kitchen"])  # ant_multimodal: tests/test_planning_experts.py
def test_tiny_quest_trains_and_lerobot_eval_runs(env_type, maze_dataset, tmp_path):
    if env_type == "maze":
        dataset = maze_dataset
    else:
        from lerobot_quest.data.writer import write_dataset

        dataset, cfg = tmp_path / "kitchen_random", KitchenEnvConfig()
        write_dataset(dataset, "local/kitchen_random", cfg.fps, kitchen_features(), random_episodes(cfg, 2, 16, 0.5))
    run = tmp_path / "run"
    env_args = [f"--env.type={env_type}", "--env.episode_length=8", "--env.image_size=32"]
    train(dataset, run, *TINY_QUEST, *env_args, "--env_eval_freq=0", "--steps=2", "--save_freq=2",
          "--policy.tokenizer_steps=1")
    run_cli("lerobot-eval", f"--policy.path={run / 'checkpoints' / 'last' / 'pretrained_model'}",
            *env_args, "--eval.n_episodes=1",
            "--eval.batch_size=1", "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}",
            "--policy.device=cpu")
    overall = load_json(tmp_path / "eval" / "eval_info.json")["overall"]
    # lerobot-eval ran to its end, so every action was finite (the envs refuse NaN/inf, tested above).
    # An untrained policy reaches a whole number of goals (+1 reward each) in 8 steps, never all four (success).
    assert overall["n_episodes"] == 1 and overall["avg_sum_reward"] in (0.0, 1.0, 2.0, 3.0), overall
    assert overall["pc_success"] == 0.0, overall
    assert list((tmp_path / "eval" / "videos").rglob("*.mp4"))


# --- MetaWorld as the QueST authors observe it (obs_type=pixels_robot_state) -------------------------------------

def test_metaworld_authors_observation_is_camera_and_two_frames_of_hand_and_gripper():
    """agent_pos = hand position + gripper now and one frame earlier (MetaWorld's state[:4] and state[18:22]; at
    reset both are the current frame, as MetaWorld's reset sets them), no environment_state; the corner2 camera
    where the authors put it. pixels_state keeps its observation and MetaWorld's own camera position."""
    cfg = MetaWorldStateEnvConfig(task="reach-v3", obs_type="pixels_robot_state", image_size=32, episode_length=5)
    assert set(cfg.features) == {"action", "agent_pos", "pixels"} and cfg.features["agent_pos"].shape == (8,)
    vec, env = single_env(cfg)
    assert set(env.observation_space.spaces) == {"agent_pos", "pixels"}
    obs, _ = vec.reset(seed=0)
    assert set(obs) == {"agent_pos", "pixels"} and obs["pixels"].shape == (1, 32, 32, 3)
    state = obs["agent_pos"][0]
    np.testing.assert_array_equal(state[:4], state[4:])
    np.testing.assert_array_equal(state[:4], env.state[:4])
    previous = state[:4]
    for action in ([1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, -1.0]):  # the hand and the gripper move
        obs, *_ = vec.step(np.array([action]))
        state = obs["agent_pos"][0]
        np.testing.assert_array_equal(state[4:], previous)
        np.testing.assert_array_equal(state[:4], env.state[:4])
        assert not np.allclose(state[:4], previous)
        previous = state[:4]
    assert env._env.model.camera("corner2").pos.tolist() == list(AUTHORS_CORNER2_POS)
    vec.close()

    vec, env = single_env(MetaWorldStateEnvConfig(task="reach-v3", obs_type="pixels_state", image_size=32))
    obs, _ = vec.reset(seed=0)
    assert obs["agent_pos"].shape == (1, 4) and obs["environment_state"].shape == (1, 39)
    np.testing.assert_array_equal(obs["environment_state"][0], env.state)
    assert env._env.model.camera("corner2").pos.tolist() == [1.3, -0.2, 1.1]  # MetaWorld's xml
    vec.close()


def test_metaworld_builds_a_task_only_when_it_is_stepped_and_frees_it_on_close():
    """LeRobot's evaluator creates every task's envs before stepping the first: 45 tasks x 10 eager MuJoCo envs held
    ~10 GB. Only the task being evaluated may hold one (as LeRobot's own MetaWorld env)."""
    tasks = ["reach-v3", "door-open-v3", "drawer-close-v3"]
    (suite,) = make_env(MetaWorldStateEnvConfig(task=",".join(tasks)), n_envs=2).values()

    def built() -> list[int]:
        return [sum(env._env is not None for env in suite[task_id].envs) for task_id in range(len(tasks))]

    assert built() == [0, 0, 0]
    assert suite[1].call("task_description")[0] == task_description("door-open-v3")  # no env needed for that
    obs, _ = suite[0].reset(seed=0)
    suite[0].step(np.zeros((2, 4), dtype=np.float32))
    assert obs["environment_state"].shape == (2, 39) and built() == [2, 0, 0]
    suite[0].close()
    assert built() == [0, 0, 0]


@pytest.fixture(scope="module")
def metaworld_camera_dataset(tmp_path_factory) -> Path:
    """One noise-free reach-v3 expert episode (reset seed 0) with the authors' observation, 32x32 video."""
    root = tmp_path_factory.mktemp("data") / "mw_camera"
    generate(GenerateConfig(tasks=["reach-v3"], episodes_per_task=1, root=root, repo_id="local/mw_camera",
                            obs_type="pixels_robot_state", image_size=32, noise=0.0, episode_length=150))
    return root


def test_metaworld_camera_dataset_holds_what_the_env_gives(metaworld_camera_dataset):
    dataset = LeRobotDataset("local/mw_camera", root=metaworld_camera_dataset)
    cfg = MetaWorldStateEnvConfig(task="reach-v3", obs_type="pixels_robot_state", image_size=32)
    # Every feature of the env under the name LeRobot maps it to, and no other observation.
    env_features = {cfg.features_map[key]: tuple(f.shape) for key, f in cfg.features.items()}
    recorded = {key: tuple(spec["shape"]) for key, spec in dataset.features.items()
                if key.startswith("observation.") or key == "action"}
    assert recorded == env_features
    assert dataset.features["observation.image"]["dtype"] == "video"
    assert dataset.features["observation.state"]["names"] == metaworld_features("pixels_robot_state", 32)[
        "observation.state"]["names"] == ["hand_x", "hand_y", "hand_z", "gripper",
                                          "prev_hand_x", "prev_hand_y", "prev_hand_z", "prev_gripper"]
    states = np.stack(dataset.hf_dataset.with_format("numpy")[:]["observation.state"])
    np.testing.assert_array_equal(states[0, :4], states[0, 4:])
    np.testing.assert_array_equal(states[1:, 4:], states[:-1, :4])
    # The first frame is the env's first observation (reset seed 0), upright as the env gives it (video-coded:
    # ~4 grey levels off on average here; flipped or mirrored it is 30-50 off).
    _, env = single_env(cfg)
    first, _ = env.reset(seed=0)
    np.testing.assert_allclose(states[0], first["agent_pos"], rtol=1e-6)
    frame = (dataset[0]["observation.image"].permute(1, 2, 0).numpy() * 255).astype(np.float32)
    errors = [np.abs(frame - image).mean() for image in (first["pixels"], first["pixels"][::-1, ::-1],
                                                          first["pixels"][:, ::-1])]
    assert errors[0] < 10 < min(errors[1:]), errors
    env.close()


@pytest.mark.slow
def test_quest_trains_on_the_authors_metaworld_observation_and_lerobot_eval_runs(tmp_path):
    """lerobot-quest-generate -> lerobot-train -> lerobot-eval --env.obs_type=pixels_robot_state, all unchanged."""
    data = tmp_path / "mw_cam"
    run_cli("lerobot-quest-generate", "--env=metaworld", "--tasks=[reach-v3]", "--episodes_per_task=2",
            "--obs_type=pixels_robot_state", "--image_size=32", "--episode_length=150", f"--root={data}",
            "--repo_id=local/mw_cam")
    run = tmp_path / "run"
    train(data, run, *TINY_QUEST, "--steps=2", "--save_freq=2", "--policy.tokenizer_steps=1")
    policy_dir = run / "checkpoints" / "last" / "pretrained_model"
    inputs = load_json(policy_dir / "config.json")["input_features"]
    assert {key: value["shape"] for key, value in inputs.items()} == {"observation.image": [3, 32, 32],
                                                                      "observation.state": [8]}
    run_cli("lerobot-eval", f"--policy.path={policy_dir}", "--env.type=metaworld_state", "--env.task=reach-v3",
            "--env.obs_type=pixels_robot_state", "--env.image_size=32", "--env.episode_length=10",
            "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false",
            f"--output_dir={tmp_path / 'eval'}", "--policy.device=cpu")
    assert_evaluated(load_json(tmp_path / "eval" / "eval_info.json")["overall"], n_episodes=1)
