"""Deployment: the `pusht_sim` robot (LeRobot's pusht simulator behind LeRobot's `Robot`), LeRobot's rollout CLI
and its async inference stack (LeRobot's PolicyServer through `lerobot-quest-policy-server`, LeRobot's
RobotClient) running our policies on it; bad input named."""

from __future__ import annotations

import json
import logging
import signal
import socket
import subprocess
import sys
import time
from concurrent import futures
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.robots.config import RobotConfig
from lerobot.robots.utils import make_robot_from_config
from lerobot.utils.errors import DeviceNotConnectedError
from tests.conftest import TINY_QUEST, TINY_VQBET, cli_env, run_cli, tiny_fsq, tiny_rvq, train

from lerobot_quest.data.pusht import TRAIN_SEED_OFFSET, PushTExpert, Tee
from lerobot_quest.envs.pusht import PUSHT_TASK, make_pusht_env, pusht_features
from lerobot_quest.robots import PushTSim, PushTSimConfig

RENAME = '--rename_map={"observation.images.top": "observation.image"}'


@pytest.fixture
def robot(tmp_path):
    robot = PushTSim(PushTSimConfig(episode_length=5, results_path=tmp_path / "episodes.jsonl",
                                    calibration_dir=tmp_path / "calibration"))
    robot.connect()
    yield robot
    if robot.is_connected:
        robot.disconnect()


# ---- the robot ---------------------------------------------------------------------------------------------


def test_registered_robot_type_builds_the_simulator_through_lerobot_s_factory(tmp_path):
    """`--robot.type=pusht_sim` is a RobotConfig choice once the plugin is imported, and LeRobot's own
    make_robot_from_config finds the robot class beside its config."""
    config = RobotConfig.get_choice_class("pusht_sim")(calibration_dir=tmp_path)
    robot = make_robot_from_config(config)
    assert isinstance(robot, PushTSim) and robot.is_calibrated and not robot.is_connected
    with pytest.raises(DeviceNotConnectedError):
        robot.get_observation()


def test_robot_features_are_the_pusht_dataset_s_under_lerobot_s_naming():
    """LeRobot's recorders turn the robot's features into observation.state (2) and observation.images.top
    (96x96x3): the shapes of our generated PushT data, the camera under a robot's name (hence --rename_map for
    policies trained on observation.image). The keypoint type puts the 16 keypoints after the agent in
    observation.state: LeRobot files every scalar of a robot there."""
    from lerobot.utils.feature_utils import hw_to_dataset_features

    generated = pusht_features("pixels_agent_pos")
    expected = {"pixels_agent_pos": {"observation.state": generated["observation.state"]["shape"],
                                     "observation.images.top": generated["observation.image"]["shape"]},
                "environment_state_agent_pos": {"observation.state": (18,)}}
    for obs_type, features in expected.items():
        robot = PushTSim(PushTSimConfig(obs_type=obs_type))
        observed = hw_to_dataset_features(robot.observation_features, "observation")
        assert {k: tuple(v["shape"]) for k, v in observed.items()} == features
        assert hw_to_dataset_features(robot.action_features, "action")["action"]["shape"] == (2,)


@pytest.mark.parametrize("obs_type", ["pixels_agent_pos", "environment_state_agent_pos"])
def test_observations_and_steps_are_the_env_s(obs_type, tmp_path):
    """The robot observes and steps exactly as LeRobot's pusht env built the same way, from seed 1000 (the first
    seed lerobot-eval uses)."""
    robot = PushTSim(PushTSimConfig(obs_type=obs_type, calibration_dir=tmp_path))
    robot.connect()
    env = make_pusht_env(obs_type)
    obs, _ = env.reset(seed=1000)
    rng = np.random.default_rng(0)
    for _ in range(5):
        observation = robot.get_observation()
        np.testing.assert_allclose([observation["x.pos"], observation["y.pos"]], obs["agent_pos"])
        if obs_type == "pixels_agent_pos":
            np.testing.assert_array_equal(observation["top"], obs["pixels"])
        else:
            np.testing.assert_allclose([observation[f"keypoint_{i}_{a}.pos"] for i in range(8) for a in "xy"],
                                       obs["environment_state"], rtol=1e-6)
        target = rng.uniform(100, 400, 2).astype(np.float32)
        sent = robot.send_action({"x.pos": float(target[0]), "y.pos": float(target[1])})
        assert sent == {"x.pos": float(target[0]), "y.pos": float(target[1])}
        obs, *_ = env.step(target)
    robot.disconnect()
    env.close()


def test_an_episode_resets_on_timeout_and_is_reported(robot, tmp_path):
    for _ in range(7):
        robot.send_action({"x.pos": 256.0, "y.pos": 256.0})
    (first,) = robot.episodes
    assert first["ended"] == "timeout" and first["steps"] == 5 and not first["success"] and first["seed"] == 1000
    assert robot.steps == 2  # the next episode has run 2 steps
    robot.disconnect()
    lines = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [(e["ended"], e["steps"], e["seed"]) for e in lines] == [("timeout", 5, 1000), ("disconnect", 2, 1001)]
    assert robot.success_rate == 0.0


def test_an_episode_ends_when_the_env_reports_success(tmp_path):
    """Driven by our scripted PushT expert, the robot's episode ends at the step the env reports success, is
    scored a success, and the simulator restarts from the next seed."""
    seed = TRAIN_SEED_OFFSET
    robot = PushTSim(PushTSimConfig(seed=seed, calibration_dir=tmp_path))
    robot.connect()
    expert = PushTExpert(robot.env.unwrapped, Tee.from_gym_pusht())
    while not robot.episodes and robot.steps < 299:
        target = np.clip(expert.act(), 0.0, 512.0)
        robot.send_action({"x.pos": float(target[0]), "y.pos": float(target[1])})
    (episode,) = robot.episodes
    assert episode["ended"] == "success" and episode["success"] and episode["max_coverage"] > 0.95
    assert robot.success_rate == 1.0 and robot.steps == 0
    env = make_pusht_env("pixels_agent_pos")
    obs, _ = env.reset(seed=seed + 1)
    np.testing.assert_array_equal(robot.get_observation()["top"], obs["pixels"])
    robot.disconnect()


@pytest.mark.parametrize("action, message", [
    ({"x.pos": 600.0, "y.pos": 10.0}, r"action x.pos=600.0 is outside its action space \[0.0, 512.0\]"),
    ({"x.pos": 10.0, "y.pos": -1.0}, r"action y.pos=-1.0 is outside its action space"),
    ({"x.pos": float("nan"), "y.pos": 10.0}, r"action x.pos=nan is outside its action space"),
    ({"x.pos": 10.0}, r"missing \['y.pos'\]"),
    ({"x.pos": 10.0, "y.pos": 10.0, "gripper.pos": 0.0}, r"unknown \['gripper.pos'\]"),
])
def test_an_action_outside_the_action_space_is_refused_by_name(robot, action, message):
    with pytest.raises(ValueError, match=message):
        robot.send_action(action)
    assert robot.steps == 0  # the simulator did not step


def test_bad_config_and_calibration(tmp_path, caplog):
    with pytest.raises(ValueError, match=r"robot.obs_type must be one of \('pixels_agent_pos', "):
        PushTSimConfig(obs_type="pixels")
    with pytest.raises(ValueError, match="robot.episode_length must be >= 1"):
        PushTSimConfig(episode_length=0)
    robot = PushTSim(PushTSimConfig(calibration_dir=tmp_path))
    with caplog.at_level(logging.INFO):
        robot.calibrate()
    assert "nothing to calibrate" in caplog.text and robot.is_calibrated


# ---- LeRobot's async policy server -------------------------------------------------------------------------


def test_lerobot_s_server_module_sees_the_plugin_policy_types(tmp_path, monkeypatch):
    """The one seam: LeRobot's policy server checks its SUPPORTED_POLICIES list; our entry point extends that
    list object, which the server module imported."""
    monkeypatch.chdir(tmp_path)  # importing LeRobot's async modules creates logs/ in the working directory
    from lerobot.async_inference import policy_server

    from lerobot_quest.policy_server import admit_plugin_policies, plugin_policy_types

    assert {"quest", "quest_vqbet"} <= set(plugin_policy_types())
    assert "act" not in plugin_policy_types()
    supported = admit_plugin_policies()
    assert policy_server.SUPPORTED_POLICIES is supported
    assert {"quest", "quest_vqbet", "act", "vqbet"} <= set(policy_server.SUPPORTED_POLICIES)
    assert len(admit_plugin_policies()) == len(set(supported))  # admitting twice adds nothing


def test_server_refuses_an_unregistered_policy_type_naming_the_registered_ones(tmp_path, monkeypatch, capfd):
    """LeRobot's own RobotClient (on pusht_sim) asks LeRobot's PolicyServer, with our types admitted, for a type
    nobody registered, over gRPC on 127.0.0.1: the client cannot start and is told the type and the list."""
    monkeypatch.chdir(tmp_path)  # LeRobot's async loggers write logs/ into the working directory
    import grpc
    from lerobot.async_inference.configs import PolicyServerConfig, RobotClientConfig
    from lerobot.async_inference.policy_server import PolicyServer
    from lerobot.async_inference.robot_client import RobotClient
    from lerobot.transport import services_pb2_grpc

    from lerobot_quest.policy_server import admit_plugin_policies

    admit_plugin_policies()
    port = free_port()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(PolicyServer(PolicyServerConfig(host="127.0.0.1",
                                                                                           port=port)), server)
    server.add_insecure_port(f"127.0.0.1:{port}")
    server.start()
    client = RobotClient(RobotClientConfig(policy_type="juggler", pretrained_name_or_path="nowhere",
                                           robot=PushTSimConfig(calibration_dir=tmp_path), actions_per_chunk=4,
                                           server_address=f"127.0.0.1:{port}", fps=10))
    try:
        assert client.start() is False
    finally:
        client.stop()
        server.stop(0)
    # LeRobot's client logs the server's refusal (its loggers write to stderr, not through pytest's caplog).
    (refusal,) = [line for line in capfd.readouterr().err.splitlines() if "details =" in line]
    assert "Policy type juggler not supported" in refusal
    assert "'quest', 'quest_vqbet'" in refusal and "'act'" in refusal


def test_quest_predicts_a_chunk_from_single_frames_as_from_a_window():
    """LeRobot's policy server calls predict_action_chunk on single frames (B, ...): QueST takes them as the
    n_obs_steps window after reset() (the frame repeated), the same chunk for the same seed."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_quest.policies.quest import QuestConfig
    from lerobot_quest.policies.quest.modeling_quest import QuestPolicy

    config = QuestConfig(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (2,))},
                         output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))}, device="cpu",
                         embed_dim=32, n_layers=1, n_heads=2, tokenizer=tiny_fsq(), n_action_steps=4, n_obs_steps=2,
                         task_encoder="none")
    policy = QuestPolicy(config).eval()
    state = torch.rand(3, 2)
    torch.manual_seed(0)
    window = policy.predict_action_chunk({"observation.state": state.unsqueeze(1).expand(-1, 2, -1)})
    torch.manual_seed(0)
    single = policy.predict_action_chunk({"observation.state": state})
    assert single.shape == (3, 8, 2) and torch.equal(single, window)
    with pytest.raises(KeyError, match=r"quest is missing input feature\(s\) \['observation.state'\].*"
                                       r"the observation has \['observation.images.top'\]"):
        policy.predict_action_chunk({"observation.images.top": torch.rand(3, 3, 96, 96)})


def test_lerobot_s_rtc_backend_does_not_take_our_policies():
    """`lerobot-rollout --inference.type=rtc` refuses a policy for which LeRobot's supports_rtc_inference is false:
    RTC guides a flow-matching denoiser, and ours sample discrete codes (the README's answer)."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.rollout.inference.rtc import supports_rtc_inference

    from lerobot_quest.policies.quest import QuestConfig
    from lerobot_quest.policies.quest.modeling_quest import QuestPolicy
    from lerobot_quest.policies.quest_vqbet import QuestVQBeTConfig
    from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy

    features = dict(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (2,))},
                    output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))}, device="cpu")
    assert not supports_rtc_inference(QuestPolicy(QuestConfig(**features, tokenizer=tiny_fsq(), task_encoder="none")))
    assert not supports_rtc_inference(QuestVQBeTPolicy(QuestVQBeTConfig(**features, tokenizer=tiny_rvq())))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- the real CLIs on the simulated robot ------------------------------------------------------------------


@pytest.fixture(scope="module")
def pusht_policy(tmp_path_factory) -> Path:
    """A tiny QueST trained (2 steps) on `lerobot-quest-generate --env=pusht` data (observation.image)."""
    base = tmp_path_factory.mktemp("deploy")
    data = base / "pusht"
    run_cli("lerobot-quest-generate", "--env=pusht", "--episodes_per_task=2", f"--root={data}", "--repo_id=local/pusht")
    train(data, base / "quest", *TINY_QUEST, "--steps=2", "--save_freq=2", "--policy.tokenizer_steps=1")
    return base / "quest" / "checkpoints" / "last" / "pretrained_model"


def rollout(policy: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    return run_cli("lerobot-rollout", f"--policy.path={policy}", "--policy.device=cpu", "--robot.type=pusht_sim",
                   "--fps=10", "--return_to_initial_position=false", "--play_sounds=false", *args, check=check)


@pytest.mark.slow
def test_lerobot_rollout_runs_a_trained_quest_on_pusht_sim(pusht_policy, tmp_path):
    results = tmp_path / "episodes.jsonl"
    proc = rollout(pusht_policy, "--strategy.type=base", RENAME, "--duration=3", f"--robot.results_path={results}",
                   f"--robot.calibration_dir={tmp_path}")
    assert "Rollout finished" in proc.stderr
    episodes = [json.loads(line) for line in results.read_text().splitlines()]
    assert episodes[-1]["ended"] == "disconnect" and sum(e["steps"] for e in episodes) >= 5, episodes


@pytest.mark.slow
@pytest.mark.parametrize("args, message", [
    # LeRobot's own check, before the robot connects: the policy's camera is not the robot's.
    ((), "Visual feature mismatch between policy and robot hardware"),
    # A robot without the camera (keypoints in observation.state): the policy names what it lacks.
    ((RENAME, "--robot.obs_type=environment_state_agent_pos"),
     r"quest is missing input feature\(s\) \['observation.image'\]"),
])
def test_a_policy_that_does_not_fit_the_robot_is_refused_by_name(pusht_policy, tmp_path, args, message):
    import re

    proc = rollout(pusht_policy, "--strategy.type=base", "--duration=3", f"--robot.calibration_dir={tmp_path}",
                   *args, check=False)
    assert proc.returncode != 0 and re.search(message, proc.stderr), proc.stderr[-3000:]


@pytest.fixture(scope="module")
def recorded(pusht_policy, tmp_path_factory) -> Path:
    """Two episodes of the QueST policy on pusht_sim recorded by lerobot-rollout's episodic strategy (LeRobot
    0.6's policy recording: its lerobot-record takes only a teleoperator)."""
    root = tmp_path_factory.mktemp("recorded") / "rollout_pusht"
    rollout(pusht_policy, "--strategy.type=episodic", RENAME, "--dataset.repo_id=local/rollout_pusht",
            f"--dataset.root={root}", "--dataset.fps=10", "--dataset.num_episodes=2", "--dataset.episode_time_s=2",
            "--dataset.reset_time_s=0", f"--dataset.single_task={PUSHT_TASK}", "--dataset.push_to_hub=false",
            "--strategy.reset_to_initial_position=false", f"--robot.calibration_dir={root.parent}")
    return root


@pytest.fixture(scope="module")
def recorded_policies(recorded, tmp_path_factory) -> dict[str, Path]:
    """quest and quest_vqbet trained (2 steps) by lerobot-train on the recorded dataset: their inputs are the
    robot's own features (observation.images.top), as LeRobot's async stack needs (it has no rename)."""
    base = tmp_path_factory.mktemp("recorded_runs")
    policies = {}
    for name, flags in [("quest", TINY_QUEST), ("quest_vqbet", TINY_VQBET)]:
        train(recorded, base / name, *flags, "--steps=2", "--save_freq=2", "--policy.tokenizer_steps=1")
        policies[name] = base / name / "checkpoints" / "last" / "pretrained_model"
    return policies


@pytest.mark.slow
def test_recorded_rollouts_load_with_the_robot_s_features(recorded, recorded_policies):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("local/rollout_pusht", root=recorded)
    assert dataset.num_episodes == 2 and dataset.fps == 10 and dataset.meta.robot_type == "pusht_sim"
    features = dataset.meta.features
    assert features["observation.state"]["names"] == ["x.pos", "y.pos"] == features["action"]["names"]
    assert tuple(features["observation.images.top"]["shape"]) == (96, 96, 3)
    frame = dataset[0]
    assert frame["observation.images.top"].shape == (3, 96, 96) and frame["task"] == PUSHT_TASK
    actions = dataset.hf_dataset.with_format("numpy")[:]["action"]
    assert ((actions >= 0) & (actions <= 512)).all()  # the actions the robot executed
    for policy in recorded_policies.values():  # lerobot-train trained both policies on it
        config = json.loads((policy / "config.json").read_text())
        assert set(config["input_features"]) == {"observation.state", "observation.images.top"}


@pytest.mark.slow
def test_async_round_trip_executes_action_chunks_of_both_policies(recorded_policies, tmp_path):
    """`lerobot-quest-policy-server` (LeRobot's PolicyServer) on 127.0.0.1 and LeRobot's robot_client CLI on
    pusht_sim: the client streams observations, receives chunks and the robot executes them. Each simulated
    episode is one chunk long, so a reported episode is a whole chunk executed."""
    port = free_port()
    env = {**cli_env(), "PYTHONUNBUFFERED": "1"}
    server_log = tmp_path / "server.log"
    server = subprocess.Popen([sys.executable, "-m", "lerobot_quest.policy_server", f"--port={port}", "--fps=10",
                               "--inference_latency=0"], stdout=server_log.open("w"), stderr=subprocess.STDOUT,
                              env=env, cwd=tmp_path)
    try:
        wait_for(lambda: "PolicyServer started on localhost" in server_log.read_text(), server, 120)
        for name, policy in recorded_policies.items():
            results = tmp_path / f"{name}.jsonl"
            client = subprocess.Popen(
                [sys.executable, "-m", "lerobot.async_inference.robot_client", "--robot.type=pusht_sim",
                 f"--robot.results_path={results}", "--robot.episode_length=4", f"--robot.calibration_dir={tmp_path}",
                 f"--server_address=127.0.0.1:{port}", f"--policy_type={name}",
                 f"--pretrained_name_or_path={policy}", "--policy_device=cpu", "--actions_per_chunk=4", "--fps=10",
                 f"--task={PUSHT_TASK}"], stdout=(tmp_path / f"{name}.log").open("w"), stderr=subprocess.STDOUT,
                env=env, cwd=tmp_path)
            try:
                wait_for(lambda: results.is_file() and results.read_text().strip(), client, 120)
            finally:
                stop(client, signal.SIGINT)
            first = json.loads(results.read_text().splitlines()[0])
            assert first["ended"] == "timeout" and first["steps"] == 4, first
            assert f"Policy type: {name}" in server_log.read_text()
        assert server_log.read_text().count("Action chunk #") >= 2
    finally:
        stop(server, signal.SIGTERM)


def stop(process: subprocess.Popen, sig: int) -> None:
    """`sig`, then a kill if it has not exited within 30 s: LeRobot's robot_client does not always stop on SIGINT
    (seen once under load in the full suite, after its episodes were written), and the test has already read what
    it checks."""
    process.send_signal(sig)
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=30)


def wait_for(condition, process: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if process.poll() is not None:
            raise AssertionError(f"{process.args[:3]} exited ({process.returncode}) before it was ready")
        if time.monotonic() > deadline:
            raise AssertionError(f"{process.args[:3]} not ready after {timeout} s")
        time.sleep(0.2)
