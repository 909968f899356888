"""Deployment on the simulated robot, with LeRobot's own CLIs and async stack (2 cores, fixed seeds).

1. Success of one trained PushT image policy (trained on `lerobot-quest-generate --env=pusht` data) through
   `lerobot-rollout --robot.type=pusht_sim` (episodes scored by the robot, reset seeds 1000, 1001, ...) and through
   `lerobot-eval --env.type=pusht` (LeRobot's evaluator, the same seeds). The rollout's wall-clock rate is
   `--rollout-fps` (the simulator advances 1/10 s per action whatever the wall clock does, so a faster loop only
   saves time); unlike lerobot-eval, LeRobot's rollout does not reset the policy when the robot's episode resets.
2. Async inference: `lerobot-quest-policy-server` (LeRobot's PolicyServer) and LeRobot's `RobotClient` on
   pusht_sim over gRPC on 127.0.0.1, for quest and quest_vqbet at their PushT preset sizes: LeRobot's own
   observation-to-chunk latency (its client's "Network latency (server->client)": chunk received minus the
   capture time of the observation it was computed from) and the control rate the robot achieved. LeRobot's async
   stack has no rename of camera keys, so these policies are trained (2 steps: latency does not depend on the
   weights) on a pusht_sim recording made by `lerobot-rollout --strategy.type=episodic` with the policy of (1).

    python benchmarks/deploy.py --policy outputs/quest_pusht/checkpoints/last/pretrained_model --episodes 20
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

BIN = Path(sys.executable).parent
CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "policy"
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONUNBUFFERED": "1"}
RENAME = '--rename_map={"observation.images.top": "observation.image"}'
TASK = "Push the T-shaped block onto the T-shaped target."
SEED = 1000


def run(*args: str, log: Path, timeout: float = 3600) -> None:
    with log.open("w") as f:
        subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=ENV, timeout=timeout, check=True)


def episodes(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def lerobot_eval(policy: Path, n: int, work: Path) -> dict:
    out = work / "eval"
    run(str(BIN / "lerobot-eval"), f"--policy.path={policy}", "--policy.device=cpu", "--env.type=pusht",
        f"--eval.n_episodes={n}", f"--eval.batch_size={min(n, 10)}", "--eval.use_async_envs=false", f"--seed={SEED}",
        f"--output_dir={out}", log=work / "eval.log")
    overall = json.loads((out / "eval_info.json").read_text())["overall"]
    return {"success": overall["pc_success"] / 100, "max_reward": overall["avg_max_reward"],
            "sum_reward": overall["avg_sum_reward"]}


def lerobot_rollout(policy: Path, n: int, fps: float, work: Path) -> dict:
    """lerobot-rollout until the robot has reported `n` finished episodes, then SIGINT (LeRobot's own shutdown)."""
    results = work / "rollout.jsonl"
    results.unlink(missing_ok=True)
    with (work / "rollout.log").open("w") as log:
        proc = subprocess.Popen([str(BIN / "lerobot-rollout"), "--strategy.type=base", f"--policy.path={policy}",
                                 "--policy.device=cpu", "--robot.type=pusht_sim", f"--robot.seed={SEED}",
                                 f"--robot.results_path={results}", RENAME, f"--fps={fps}",
                                 "--return_to_initial_position=false", "--play_sounds=false"],
                                stdout=log, stderr=subprocess.STDOUT, env=ENV)
        start = time.monotonic()
        while len([e for e in episodes(results) if e["ended"] != "disconnect"]) < n:
            if proc.poll() is not None:
                raise RuntimeError(f"lerobot-rollout exited ({proc.returncode}): see {work / 'rollout.log'}")
            time.sleep(1)
        wall = time.monotonic() - start
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    done = [e for e in episodes(results) if e["ended"] != "disconnect"][:n]
    return {"success": statistics.mean(e["success"] for e in done),
            "max_reward": statistics.mean(e["max_reward"] for e in done),
            "sum_reward": statistics.mean(e["sum_reward"] for e in done),
            "control_hz": statistics.median(e["control_hz"] for e in done), "wall_s": wall}


def record_and_train(policy: Path, work: Path) -> dict[str, Path]:
    """A short pusht_sim recording (robot feature names) and both preset-size policies trained 2 steps on it."""
    root = work / "rollout_pusht"
    if not root.exists():
        run(str(BIN / "lerobot-rollout"), "--strategy.type=episodic", f"--policy.path={policy}", "--policy.device=cpu",
            "--robot.type=pusht_sim", RENAME, "--fps=10", "--dataset.fps=10", "--dataset.repo_id=local/rollout_pusht",
            f"--dataset.root={root}", "--dataset.num_episodes=1", "--dataset.episode_time_s=12",
            "--dataset.reset_time_s=0", f"--dataset.single_task={TASK}", "--dataset.push_to_hub=false",
            "--strategy.reset_to_initial_position=false", "--return_to_initial_position=false", "--play_sounds=false",
            log=work / "record.log")
    policies = {}
    for name, preset in [("quest", "quest_pusht.yaml"), ("quest_vqbet", "quest_vqbet_pusht.yaml")]:
        out = work / f"train_{name}"
        if not out.exists():
            run(str(BIN / "lerobot-train"), f"--policy=include {CONFIGS / preset}", "--policy.device=cpu",
                "--policy.push_to_hub=false", "--policy.tokenizer_steps=1", "--steps=2", "--save_freq=2",
                "--batch_size=16", "--num_workers=0", "--dataset.repo_id=local/rollout_pusht", f"--dataset.root={root}",
                f"--output_dir={out}", log=work / f"train_{name}.log")
        policies[name] = out / "checkpoints" / "last" / "pretrained_model"
    return policies


class _Latencies(logging.Handler):
    """Collects LeRobot's client log line 'Network latency (server->client): X ms'."""

    def __init__(self) -> None:
        super().__init__()
        self.ms: list[float] = []

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if "Network latency (server->client):" in message:
            self.ms.append(float(message.split("Network latency (server->client):")[1].split("ms")[0]))


def async_inference(name: str, policy: Path, seconds: float, actions_per_chunk: int, work: Path) -> dict:
    from lerobot.async_inference.configs import RobotClientConfig

    from lerobot_quest.extras import require
    from lerobot_quest.robots import PushTSimConfig

    robot_client = require("lerobot.async_inference.robot_client", "deploy", "LeRobot's async inference (gRPC)")

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server_log = work / f"server_{name}.log"
    server = subprocess.Popen([sys.executable, "-m", "lerobot_quest.policy_server", f"--port={port}", "--fps=10",
                               "--inference_latency=0"], stdout=server_log.open("w"), stderr=subprocess.STDOUT,
                              env=ENV, cwd=work)
    results = work / f"async_{name}.jsonl"
    results.unlink(missing_ok=True)
    try:
        while "PolicyServer started" not in server_log.read_text():
            if server.poll() is not None:
                raise RuntimeError(f"policy server exited: see {server_log}")
            time.sleep(0.2)
        client = robot_client.RobotClient(RobotClientConfig(
            policy_type=name, pretrained_name_or_path=str(policy), actions_per_chunk=actions_per_chunk, fps=10,
            robot=PushTSimConfig(results_path=results), server_address=f"127.0.0.1:{port}", task=TASK))
        latencies = _Latencies()
        logging.getLogger("robot_client").addHandler(latencies)
        if not client.start():
            raise RuntimeError(f"the client could not start: see {server_log}")
        # As LeRobot's async_client runs them, with its verbose logging (which reports the latency).
        receiver = threading.Thread(target=client.receive_actions, kwargs={"verbose": True}, daemon=True)
        receiver.start()
        threading.Timer(seconds, client.shutdown_event.set).start()
        client.control_loop(task=TASK, verbose=True)
        client.stop()
        receiver.join(timeout=30)
        logging.getLogger("robot_client").removeHandler(latencies)
    finally:
        server.terminate()
        server.wait(timeout=60)
    steps = sum(e["steps"] for e in episodes(results))
    ms = latencies.ms[1:]  # the first chunk includes the server's first-call warm-up
    return {"chunks": len(latencies.ms), "actions_executed": steps, "latency_ms_median": statistics.median(ms),
            "latency_ms_p90": sorted(ms)[int(0.9 * (len(ms) - 1))], "control_hz": episodes(results)[-1]["control_hz"],
            "actions_per_chunk": actions_per_chunk}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, required=True,
                        help="a PushT image policy checkpoint (observation.image)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--rollout-fps", type=float, default=50.0)
    parser.add_argument("--async-seconds", type=float, default=30.0)
    parser.add_argument("--work", type=Path, default=Path("outputs/bench_deploy"))
    parser.add_argument("--skip-success", action="store_true")
    parser.add_argument("--skip-async", action="store_true")
    parser.add_argument("--record-policy", type=Path, default=None,
                        help="the policy whose pusht_sim rollouts train the async models (default: --policy)")
    args = parser.parse_args()
    args.work = args.work.resolve()
    args.policy = args.policy.resolve()
    args.record_policy = args.record_policy.resolve() if args.record_policy else None
    args.work.mkdir(parents=True, exist_ok=True)
    os.chdir(args.work)  # LeRobot's async modules write their logs/ into the working directory
    report: dict = {"policy": str(args.policy), "episodes": args.episodes, "seed": SEED}
    if not args.skip_success:
        report["lerobot_eval"] = lerobot_eval(args.policy, args.episodes, args.work)
        report["lerobot_rollout"] = lerobot_rollout(args.policy, args.episodes, args.rollout_fps, args.work)
    if not args.skip_async:
        policies = record_and_train(args.record_policy or args.policy, args.work)
        # The presets' chunks: quest 16 (it replans every 4 in lerobot-rollout), quest_vqbet 5.
        report["async"] = {name: async_inference(name, path, args.async_seconds,
                                                 {"quest": 16, "quest_vqbet": 5}[name], args.work)
                           for name, path in policies.items()}
    (args.work / "deploy.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    if "lerobot_eval" in report:
        print("\n| path | episodes | success | mean max reward | mean sum of rewards |\n|---|---|---|---|---|")
        for path in ("lerobot_eval", "lerobot_rollout"):
            r = report[path]
            print(f"| {path} | {args.episodes} | {100 * r['success']:.0f} % | {r['max_reward']:.3f} | "
                  f"{r['sum_reward']:.2f} |")
    if "async" not in report:
        return
    print("\n| policy | chunks | actions executed | latency median (ms) | p90 (ms) | control rate (Hz) |\n"
          "|---|---|---|---|---|---|")
    for name, r in report["async"].items():
        print(f"| {name} | {r['chunks']} | {r['actions_executed']} | {r['latency_ms_median']:.0f} | "
              f"{r['latency_ms_p90']:.0f} | {r['control_hz']:.2f} |")


if __name__ == "__main__":
    main()
