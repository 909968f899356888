"""The scripted Franka Kitchen expert: each subtask alone, a 4-task episode that replays from its recorded actions by
the env's own check, and the same actions whatever the observation type."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from lerobot_quest.data.expert import TRAIN_SEED_OFFSET  # noqa: E402
from lerobot_quest.data.kitchen import KITCHEN_EPISODE_LENGTH, KitchenExpert, sample_task_order  # noqa: E402
from lerobot_quest.envs.kitchen import (KITCHEN_SPLIT_STATE, KITCHEN_TASKS, KitchenStateEnv,  # noqa: E402
                                        task_distances)


@pytest.fixture(scope="module")
def expert():
    expert = KitchenExpert()
    yield expert
    expert.close()


def actions(frames) -> np.ndarray:
    return np.stack([frame["action"] for frame in frames])


@pytest.mark.parametrize("task", KITCHEN_TASKS)
def test_each_subtask_alone_succeeds_from_the_reset_state(expert, task):
    attempt = expert.attempt(TRAIN_SEED_OFFSET, order=[task])
    assert attempt.success and attempt.order == [KITCHEN_TASKS.index(task)] and attempt.score == 1
    # the episode ends at the step the env reports the task done, the only frame marked a success
    assert [bool(frame["next.success"][0]) for frame in attempt.frames] == [False] * (len(attempt.frames) - 1) + [True]
    assert sum(float(frame["next.reward"][0]) for frame in attempt.frames) == 1.0


def test_sampled_orders_are_four_distinct_tasks_drawn_from_the_seed():
    orders = [sample_task_order(TRAIN_SEED_OFFSET + i) for i in range(300)]
    assert all(len(order) == 4 == len(set(order)) and set(order) <= set(KITCHEN_TASKS) for order in orders)
    assert orders[:5] == [sample_task_order(TRAIN_SEED_OFFSET + i) for i in range(5)]
    assert len(set(orders)) > 200  # of the 840 ordered sequences
    assert {order[0] for order in orders} == set(KITCHEN_TASKS)


def test_four_task_episode_succeeds_in_its_planned_order_and_replays(expert):
    seed = TRAIN_SEED_OFFSET
    planned = [KITCHEN_TASKS.index(task) for task in sample_task_order(seed)]
    attempt = expert.attempt(seed)
    assert attempt.success and attempt.score == 4 and attempt.order == planned
    recorded = actions(attempt.frames)
    assert recorded.dtype == np.float32 and recorded.shape == (len(attempt.frames), 9)
    assert np.abs(recorded).max() <= 1.0 and len(attempt.frames) <= KITCHEN_EPISODE_LENGTH
    assert attempt.frames[-1]["next.success"][0] and not any(frame["next.success"][0] for frame in attempt.frames[:-1])
    assert {frame["task"] for frame in attempt.frames} == {expert.env.task_description}
    # the same episode again, after other attempts on the same expert: attempts are reproducible on their own
    expert.attempt(seed + 1, order=["kettle"])
    np.testing.assert_array_equal(actions(expert.attempt(seed).frames), recorded)

    env = KitchenStateEnv(tasks=KITCHEN_TASKS, episode_length=KITCHEN_EPISODE_LENGTH)
    try:
        obs, _ = env.reset(seed=seed)
        rewards, states = [], []
        for action in recorded:
            states.append(obs["agent_pos"].astype(np.float32))
            obs, reward, _, _, info = env.step(action)
            rewards.append(reward)
        assert info["goal_order"] == planned
        np.testing.assert_array_equal(rewards, [frame["next.reward"][0] for frame in attempt.frames])
        np.testing.assert_array_equal(states, [frame["observation.state"] for frame in attempt.frames])
        # every planned task is still done at the end, by the env's own criterion
        assert (task_distances(env._env.data.qpos[None], [KITCHEN_TASKS[i] for i in planned]) < 1).all()
    finally:
        env.close()


def test_actions_do_not_depend_on_the_observation_type(expert):
    """The state and image datasets are recorded as separate runs from the same seeds: they must hold the same
    episodes. (A short episode: rendering takes ~0.1 s a step.)"""
    seed, order = TRAIN_SEED_OFFSET + 7, ["light switch"]
    reference = expert.attempt(seed, order=order)
    for obs_type in ("pixels_state", KITCHEN_SPLIT_STATE):
        other = KitchenExpert(obs_type=obs_type)
        try:
            attempt = other.attempt(seed, order=order)
        finally:
            other.close()
        assert attempt.success
        np.testing.assert_array_equal(actions(attempt.frames), actions(reference.frames))
        if obs_type == "pixels_state":
            image = attempt.frames[0]["observation.image"]
            assert image.shape == (112, 112, 3) and image.dtype == np.uint8
            np.testing.assert_array_equal(attempt.frames[-1]["observation.state"],
                                          reference.frames[-1]["observation.state"])
        else:
            frame = attempt.frames[-1]
            np.testing.assert_array_equal(np.concatenate([frame["observation.state"],
                                                          frame["observation.environment_state"]]),
                                          reference.frames[-1]["observation.state"])


def test_episodes_draw_from_the_given_tasks():
    assert set(sample_task_order(TRAIN_SEED_OFFSET, ("kettle", "microwave"))) == {"kettle", "microwave"}
    assert len(set(sample_task_order(TRAIN_SEED_OFFSET + i, n_tasks=2) for i in range(100))) > 30  # of 42


def test_bad_settings_are_refused(expert):
    with pytest.raises(ValueError, match="tasks_per_episode"):
        KitchenExpert(tasks_per_episode=0)
    with pytest.raises(ValueError, match="env.tasks"):
        KitchenExpert(tasks=["fridge"])
    with pytest.raises(ValueError, match="env.tasks"):
        expert.attempt(0, order=["microwave", "fridge"])
