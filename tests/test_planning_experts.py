"""The Kitchen and Ant experts end to end: `lerobot-quest-generate` records a few episodes, each replays in a fresh
env to the tasks (goals) it recorded by the env's own check, and a policy trained on them by `lerobot-train` is
evaluated by `lerobot-eval` on the same env type."""

from __future__ import annotations

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_quest.data.expert import TRAIN_SEED_OFFSET, ExpertReport
from lerobot_quest.data.generate import GenerateConfig, generate
from lerobot_quest.envs.ant import MultimodalAntEnv
from lerobot_quest.envs.kitchen import KitchenStateEnv
from tests.conftest import TINY_QUEST, load_json, run_cli, train

pytest.importorskip("gymnasium_robotics")

CASES = {  # env type: (obs type, episodes, the env that replays them)
    "kitchen": ("environment_state_agent_pos", 2, KitchenStateEnv),
    "ant_multimodal": ("state", 1, MultimodalAntEnv),
}


def replay(env, seed: int, frames: dict[str, np.ndarray]) -> tuple[float, dict]:
    """The recorded actions from the recorded reset: every observation as recorded, the summed reward."""
    obs, info = env.reset(seed=seed)
    total = 0.0
    for t, action in enumerate(frames["action"]):
        np.testing.assert_allclose(obs["agent_pos"], frames["observation.state"][t], atol=1e-5)
        if "observation.environment_state" in frames:
            np.testing.assert_allclose(obs["environment_state"], frames["observation.environment_state"][t],
                                       atol=1e-5)
        obs, reward, terminated, truncated, info = env.step(action)
        assert reward == frames["next.reward"][t]
        total += reward
    return total, info


@pytest.mark.slow
@pytest.mark.parametrize("env_type", list(CASES))
def test_recorded_episodes_replay_train_and_evaluate(env_type, tmp_path):
    obs_type, n_episodes, env_class = CASES[env_type]
    root, report = tmp_path / env_type, ExpertReport()
    generate(GenerateConfig(env=env_type, obs_type=obs_type, episodes_per_task=n_episodes, root=root,
                            repo_id=f"local/{env_type}"), report)
    assert not (tmp_path / f"{env_type}.attempts").exists()  # the attempts go once the dataset is in place
    assert len(report.kept_seeds) == n_episodes and all(s >= TRAIN_SEED_OFFSET for s in report.kept_seeds)
    data = LeRobotDataset(f"local/{env_type}", root=root).hf_dataset.with_format("numpy")
    index = np.asarray(data["episode_index"])
    env = env_class(obs_type=obs_type, episode_length=data.num_rows)
    for episode, seed in enumerate(report.kept_seeds):
        frames = {key: np.asarray(data[key])[index == episode] for key in data.column_names
                  if key.startswith(("observation", "action", "next"))}
        frames |= {key: frames[key].reshape(-1) for key in ("next.reward", "next.success")}  # (T,) or (T, 1)
        assert frames["next.success"][-1] and not frames["next.success"][:-1].any()
        total, info = replay(env, seed, frames)
        assert total == frames["next.reward"].sum() == 4  # four tasks (corners), each rewarded once
        assert info["goal_order"] == report.orders[episode]
    env.close()

    run = tmp_path / "run"
    env_args = [f"--env.type={env_type}", f"--env.obs_type={obs_type}", "--env.episode_length=8", "--env.image_size=32"]
    train(root, run, *TINY_QUEST, *env_args, "--env_eval_freq=0", "--steps=2", "--save_freq=2",
          "--policy.tokenizer_steps=1")
    run_cli("lerobot-eval", f"--policy.path={run / 'checkpoints' / 'last' / 'pretrained_model'}", *env_args,
            "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false",
            f"--output_dir={tmp_path / 'eval'}", "--policy.device=cpu")
    overall = load_json(tmp_path / "eval" / "eval_info.json")["overall"]
    # lerobot-eval ran to its end, so every action was finite (the envs refuse NaN/inf: tests/test_envs.py). An
    # untrained policy reaches a whole number of goals (+1 reward each) in 8 steps, never all four (success).
    assert overall["n_episodes"] == 1 and overall["avg_sum_reward"] in (0.0, 1.0, 2.0, 3.0), overall
    assert overall["pc_success"] == 0.0, overall
    assert list((tmp_path / "eval" / "videos").rglob("*.mp4"))
