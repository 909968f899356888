"""The planning experts' recording loop (lerobot_quest.data.expert): which attempts make the dataset, resuming from
the attempts a stopped recording finished, worker processes, and the attempts folder of another recording.

The expert here is a small EpisodeExpert of this file's (the loop's contract, not a simulator's): its outcome is a
function of the reset seed, and it counts the attempts it plays in a file, across processes.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_quest.data.expert import (TRAIN_SEED_OFFSET, Attempt, AttemptStore, ExpertReport, expert_episodes,
                                       reward_frame)


class SeedExpert:
    """Fails every third reset seed; an episode of 3 + seed % 4 frames whose state is the seed."""

    def __init__(self, log: Path):
        self.log = log

    def attempt(self, reset_seed: int) -> Attempt:
        with open(self.log, "a") as log:
            log.write(f"{reset_seed}\n")
        success = reset_seed % 3 != 0
        length = 3 + reset_seed % 4
        frames = [reward_frame({"agent_pos": np.full(2, reset_seed, np.float64)}, np.zeros(2), float(t == length - 1),
                               success and t == length - 1, "task") for t in range(length)]
        return Attempt(success=success, score=float(success), frames=frames if success else None,
                       order=[reset_seed % 2])

    def close(self) -> None:
        pass


def played(log: Path) -> list[int]:
    return [int(line) for line in log.read_text().split()] if log.is_file() else []


def record(tmp_path: Path, n: int, workers: int = 1, settings: dict | None = None) -> tuple[list[int], ExpertReport]:
    report = ExpertReport(score="goals")
    store = AttemptStore(tmp_path / "attempts", settings or {"env": "test"})
    episodes = expert_episodes(functools.partial(SeedExpert, tmp_path / "played.log"), n, 0, store, report, workers)
    return [int(episode[0]["observation.state"][0]) for episode in episodes], report


def expected(n: int) -> list[int]:
    seeds = (TRAIN_SEED_OFFSET + i for i in range(3 * n))
    return [s for s in seeds if s % 3 != 0][:n]


def test_the_first_successful_attempts_in_seed_order_are_kept(tmp_path):
    seeds, report = record(tmp_path, 5)
    assert seeds == expected(5)
    assert report.attempts == len(played(tmp_path / "played.log")) == seeds[-1] - TRAIN_SEED_OFFSET + 1
    assert report.successes == 5 and len(report.orders) == 5
    assert "5/" in str(report) and "order entropy" in str(report)


def test_a_stopped_recording_resumes_from_its_finished_attempts(tmp_path):
    first = expert_episodes(lambda: SeedExpert(tmp_path / "played.log"), 6, 0,
                            AttemptStore(tmp_path / "attempts", {"env": "test"}), ExpertReport())
    [next(first) for _ in range(3)]
    first.close()  # stopped after 3 episodes: their attempts (failed ones included) are kept
    before = played(tmp_path / "played.log")
    seeds, report = record(tmp_path, 6)
    assert seeds == expected(6)
    again = played(tmp_path / "played.log")[len(before):]
    assert not set(again) & set(before)  # nothing played twice
    assert report.played == len(again) and report.attempts == len(before) + len(again)  # the reused ones counted
    stored = AttemptStore(tmp_path / "attempts", {"env": "test"}).load(seeds[0])
    assert stored.success and len(stored.frames) == 3 + seeds[0] % 4 and stored.frames[0]["task"] == "task"


@pytest.mark.slow  # two spawned processes, each importing LeRobot
def test_worker_processes_keep_the_same_episodes(tmp_path):
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    serial, _ = record(tmp_path / "one", 4)
    parallel, report = record(tmp_path / "two", 4, workers=2)
    assert parallel == serial == expected(4)
    assert report.attempts == report.played == serial[-1] - TRAIN_SEED_OFFSET + 1
    # At most one attempt per worker past the last one needed.
    assert len(played(tmp_path / "two" / "played.log")) <= report.attempts + 2


def test_attempts_of_another_recording_are_refused_naming_what_differs(tmp_path):
    record(tmp_path, 2, settings={"env": "test", "noise": 0.01})
    with pytest.raises(FileExistsError, match=r"attempts of another recording \(noise=0.01 \(now 0.02\)\)"):
        record(tmp_path, 2, settings={"env": "test", "noise": 0.02})
    assert json.loads((tmp_path / "attempts" / "settings.json").read_text())["noise"] == 0.01
