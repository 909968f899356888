"""The multimodal-Ant expert (lerobot_quest.data.ant): its planner's rollouts are the env's own steps, a short
attempt walks to its first planned corner, its recorded actions replay the episode bit for bit, and the actions
do not depend on the observation type or on earlier attempts. A full four-corner episode (~40 CPU-s) is left to
the recording itself."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lerobot_quest.data.ant import AntEpisode, AntExpert
from lerobot_quest.data.expert import TRAIN_SEED_OFFSET
from lerobot_quest.envs.ant import ANT_GOALS, ANT_TASK_DESCRIPTION, ANT_TORQUE_LIMIT, MultimodalAntEnv

SEED = TRAIN_SEED_OFFSET + 1  # its first corner is reached at step 91 of the default planner
SHORT = 150  # steps: the first corner (77-116 steps) but never all four (~540-640)
PREFIX = 20


def full_state(env: MultimodalAntEnv) -> np.ndarray:
    state = np.empty(mujoco.mj_stateSize(env.model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(env.model, env.data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return state


def actions(episode: AntEpisode) -> np.ndarray:
    return np.stack([frame["action"] for frame in episode.frames])


@pytest.fixture(scope="module")
def short_episode() -> AntEpisode:
    expert = AntExpert(episode_length=SHORT)
    try:
        return expert.play(SEED)
    finally:
        expert.close()


def test_planner_rollout_is_env_step():
    """The property the expert rests on: a planned sequence ends where env.step takes the env, bit for bit (also
    when it is not the first of the sequences rolled out together)."""
    expert = AntExpert()
    try:
        env = expert.env
        env.reset(seed=SEED)
        for _ in range(3):  # away from the reset, with contacts and a non-trivial warm start
            env.step(np.full(8, 10.0, np.float32))
        torques = np.random.default_rng(0).uniform(-ANT_TORQUE_LIMIT, ANT_TORQUE_LIMIT, (2, 6, 8)).astype(np.float32)
        planned = expert.planner.rollout(env.data, torques.astype(np.float64))
        for t, action in enumerate(torques[1]):
            env.step(action)
            np.testing.assert_array_equal(planned[1, t], full_state(env))
    finally:
        expert.close()


def test_short_attempt_reaches_its_first_corner(short_episode):
    episode = short_episode
    assert len(episode.frames) == SHORT  # truncated by the env's step limit
    assert sorted(episode.planned_order) == [0, 1, 2, 3]
    attempt = episode.attempt()
    assert not attempt.success and attempt.frames is None
    assert attempt.score >= 1
    assert attempt.order == episode.planned_order[:len(attempt.order)]
    first = np.array(ANT_GOALS[episode.planned_order[0]])
    start, end = (np.linalg.norm(episode.frames[t]["observation.state"][:2] - first) for t in (0, 40))
    assert end < start - 2.0  # walking toward it (the start is ~9.8 m away)
    frames = episode.frames
    assert sum(float(f["next.reward"][0]) for f in frames) == attempt.score
    assert not any(bool(f["next.success"][0]) or bool(f["next.done"][0]) for f in frames)
    assert {f["task"] for f in frames} == {ANT_TASK_DESCRIPTION}
    assert set(frames[0]) == {"observation.state", "observation.environment_state", "action", "next.reward",
                              "next.done", "next.success", "task"}
    assert frames[0]["observation.state"].dtype == np.float32 and frames[0]["observation.state"].shape == (29,)
    reached = [int(f["observation.environment_state"].sum()) for f in frames]
    assert reached[0] == 0 and reached[-1] == attempt.score - float(frames[-1]["next.reward"][0])


def test_recorded_actions_replay_the_episode(short_episode):
    """The stored float32 actions are exactly the executed ones: replayed from the reset seed they give every
    recorded observation and the same goals, bit for bit."""
    env = MultimodalAntEnv(episode_length=SHORT)
    try:
        obs, info = env.reset(seed=SEED)
        for frame in short_episode.frames:
            np.testing.assert_array_equal(frame["observation.state"], obs["agent_pos"].astype(np.float32))
            np.testing.assert_array_equal(frame["observation.environment_state"],
                                          obs["environment_state"].astype(np.float32))
            obs, reward, _, _, info = env.step(frame["action"])
            assert reward == frame["next.reward"][0]
        assert info == short_episode.info
    finally:
        env.close()


def test_actions_are_valid_and_independent_of_obs_type_and_earlier_attempts(short_episode):
    taken = actions(short_episode)
    assert taken.dtype == np.float32 and taken.shape == (SHORT, 8)
    assert np.abs(taken).max() <= ANT_TORQUE_LIMIT
    expert = AntExpert(obs_type="pixels_state", episode_length=PREFIX, image_size=32)
    try:
        expert.play(SEED + 1)  # an earlier attempt leaves nothing behind
        episode = expert.play(SEED)
    finally:
        expert.close()
    np.testing.assert_array_equal(actions(episode), taken[:PREFIX])
    for frame, state_frame in zip(episode.frames, short_episode.frames):
        np.testing.assert_array_equal(frame["observation.state"], state_frame["observation.state"])
    image = episode.frames[0]["observation.image"]
    assert image.dtype == np.uint8 and image.shape == (32, 32, 3)


def test_success_needs_all_corners_in_the_planned_order():
    frames = [{"action": np.zeros(8, np.float32)}]

    def episode(order, success):
        return AntEpisode(0, [2, 0, 3, 1], frames,
                          {"is_success": success, "goal_order": order, "goals_reached": len(order)})

    done = episode([2, 0, 3, 1], True).attempt()
    assert done.success and done.frames is frames and done.score == 4 and done.order == [2, 0, 3, 1]
    crossed = episode([2, 3, 0, 1], True).attempt()  # a corner crossed on the way to another
    assert not crossed.success and crossed.frames is None and crossed.order == [2, 3, 0, 1]
    short = episode([2, 0], False).attempt()
    assert not short.success and short.frames is None and short.score == 2


def test_unknown_planner_is_refused():
    with pytest.raises(ValueError, match="planner"):
        AntExpert(planner="cem")
