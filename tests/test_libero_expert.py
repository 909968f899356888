"""The scripted LIBERO expert: the suites and task ids it takes, the scenes it records on (never the shipped init
states lerobot-eval plays), a planned episode that succeeds by the env's own check and is reproducible on its own,
and end to end: `lerobot-quest-generate --env=libero` -> a recorded episode replays to success in LeRobot's env ->
`lerobot-train` -> `lerobot-eval --env.type=libero` on that task."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("lerobot_quest.envs.libero", exc_type=ImportError)  # the libero extra

from lerobot_quest.data.expert import TRAIN_SEED_OFFSET, ExpertReport  # noqa: E402
from lerobot_quest.data.generate import ENV_DEFAULTS, GenerateConfig, generate  # noqa: E402
from lerobot_quest.data.libero import (ARM_NOISE, EXPERT_SUITES, Box, LiberoExpert,  # noqa: E402
                                       check_task_ids)
from tests.conftest import TINY_QUEST, load_json, run_cli, train  # noqa: E402
from tests.test_libero import libero_home  # noqa: E402, F401  (the offline LIBERO home, set up once per module)

SIZE = 128
# libero_spatial's drawer task: its scene would depend on the env's earlier resets if the expert did not rebuild it.
DRAWER_TASK = 4


@pytest.fixture(scope="module")
def drawer_expert():
    expert = LiberoExpert("libero_spatial", DRAWER_TASK)
    yield expert
    expert.close()


def test_suites_and_task_ids_are_checked_naming_the_flag():
    assert check_task_ids("libero_object", None) == list(range(10))
    assert check_task_ids("libero_spatial", [3, 1]) == [3, 1]
    with pytest.raises(ValueError, match=r"--suite must be one of \('libero_spatial', 'libero_object'\).*'libero_10'"):
        check_task_ids("libero_10", None)
    for bad in ([10], [-1], [], [2, 2]):
        with pytest.raises(ValueError, match=r"--task_ids must be distinct task ids of libero_spatial \(0\.\.9\)"):
            check_task_ids("libero_spatial", bad)
    assert ENV_DEFAULTS["libero"].noise == ARM_NOISE and set(EXPERT_SUITES) == {"libero_spatial", "libero_object"}


def test_box_distances_follow_the_box_frame():
    quarter_turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # its x axis along world y
    box = Box("b", np.array([1.0, 0.0, 0.0]), quarter_turn, np.array([0.2, 0.1, 0.05]))
    points = np.array([[1.0, 0.3, 0.0], [1.3, 0.0, 0.0], [1.0, 0.0, 0.15], [1.05, 0.1, 0.0]])
    np.testing.assert_allclose(box.distance(points), [0.1, 0.2, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(box.xy_distance(points[:, :2]), [0.1, 0.2, 0.0, 0.0], atol=1e-12)
    assert box.top() == pytest.approx(0.05)


def test_recorded_layouts_are_none_of_the_shipped_init_states(drawer_expert):
    """Recording samples fresh layouts (init_states=False); lerobot-eval's default env plays the shipped ones."""
    from lerobot.envs.configs import LiberoEnv as LiberoEnvConfig
    from lerobot.envs.libero import get_task_init_states
    from libero.libero import benchmark

    assert LiberoEnvConfig().init_states and not drawer_expert.env_config.init_states
    assert not drawer_expert.planning_env.init_states
    shipped = get_task_init_states(benchmark.get_benchmark_dict()["libero_spatial"](), DRAWER_TASK)
    env = drawer_expert.planning_env
    env.reset(seed=TRAIN_SEED_OFFSET)
    raw = env._env.env
    model = raw.sim.model
    # the x, y of every object on a free joint; a flattened MuJoCo state is [time, qpos, qvel]
    addresses = [model.jnt_qposadr[model.body_jntadr[body]] for body in raw.obj_body_id.values()
                 if model.body_jntadr[body] >= 0 and model.jnt_type[model.body_jntadr[body]] == 0]
    xy = np.stack([raw.sim.data.qpos[a:a + 2] for a in addresses])
    shipped_xy = np.stack([shipped[:, 1 + a:3 + a] for a in addresses], axis=1)
    farthest_object = np.linalg.norm(shipped_xy - xy, axis=2).max(axis=1)  # per shipped state
    assert len(addresses) >= 5 and len(shipped) == 50 and farthest_object.min() > 0.01


def test_a_planned_episode_succeeds_with_the_envs_actions_and_is_reproducible_alone(drawer_expert):
    first = drawer_expert.plan(TRAIN_SEED_OFFSET)
    assert first.success and len(first.actions) <= 280
    actions = np.stack(first.actions)
    assert actions.dtype == np.float32 and actions.shape[1] == 7 and np.abs(actions).max() <= 1.0
    assert set(np.unique(actions[:, 6])) <= {-1.0, 0.0, 1.0}  # the gripper is sign-only
    # the same seed again on the same expert, whose env has reset since: the same scene, the same actions
    np.testing.assert_array_equal(np.stack(drawer_expert.plan(TRAIN_SEED_OFFSET).actions), actions)


@pytest.mark.slow
def test_recorded_episodes_replay_train_and_evaluate(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.envs.configs import LiberoEnv as LiberoEnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation
    from libero.libero import benchmark

    suite, task_id, root, report = "libero_object", 0, tmp_path / "libero", ExpertReport()
    generate(GenerateConfig(env="libero", suite=suite, task_ids=[task_id], episodes_per_task=2, root=root,
                            repo_id="local/libero"), report)
    assert not (tmp_path / "libero.attempts").exists()  # the attempts go once the dataset is in place
    assert len(report.kept_seeds) == 2 and all(seed >= TRAIN_SEED_OFFSET for seed in report.kept_seeds)
    dataset = LeRobotDataset("local/libero", root=root)
    assert set(dataset.meta.features) - {"timestamp", "frame_index", "episode_index", "index", "task_index"} == {
        "observation.images.image", "observation.images.image2", "observation.state", "action", "next.reward",
        "next.done", "next.success"}
    assert list(dataset.meta.tasks.index) == [benchmark.get_benchmark_dict()[suite]().get_task(task_id).language]
    data = dataset.hf_dataset.with_format("numpy")
    first = np.asarray(data["episode_index"]) == 0
    actions, states = np.asarray(data["action"])[first], np.asarray(data["observation.state"])[first]
    success = np.asarray(data["next.success"]).reshape(-1)[first]
    assert success[-1] and not success[:-1].any()

    # episode 0's actions from its reset seed in the env lerobot-eval builds (recording's layouts: init_states off)
    env_cfg = LiberoEnvConfig(task=suite, task_ids=[task_id], observation_height=SIZE, observation_width=SIZE,
                              init_states=False)
    processor = env_cfg.get_env_processors()[0]
    env = make_env(env_cfg, n_envs=1)[suite][task_id]
    try:
        obs, _ = env.reset(seed=[report.kept_seeds[0]])
        for t, action in enumerate(actions):
            seen = processor(preprocess_observation(obs))
            np.testing.assert_allclose(seen["observation.state"][0].numpy(), states[t], atol=1e-6)
            if t in (0, len(actions) - 1):  # the cameras as stored (lossy video), the policy's way up
                for camera in ("observation.images.image", "observation.images.image2"):
                    error = (dataset[t][camera] - seen[camera][0]).abs().mean().item()
                    assert error < 0.02, (t, camera, error)
            obs, _, terminated, _, info = env.step(action[None])
            assert bool(info["is_success"][0]) == bool(terminated[0]) == (t == len(actions) - 1), t
    finally:
        env.close()

    run = tmp_path / "run"
    train(root, run, *TINY_QUEST, "--steps=2", "--save_freq=2", "--policy.tokenizer_steps=1",
          "--policy.image_feature_dim=16", "--policy.low_dim_feature_dim=16")
    # lerobot-eval's own scenes: LIBERO's shipped init state 0, seed 1000
    run_cli("lerobot-eval", f"--policy.path={run / 'checkpoints' / 'last' / 'pretrained_model'}", "--env.type=libero",
            f"--env.task={suite}", f"--env.task_ids=[{task_id}]", f"--env.observation_height={SIZE}",
            f"--env.observation_width={SIZE}", "--env.episode_length=6", "--eval.n_episodes=1", "--eval.batch_size=1",
            "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={tmp_path / 'eval'}")
    overall = load_json(tmp_path / "eval" / "eval_info.json")["overall"]
    assert overall["n_episodes"] == 1, overall
