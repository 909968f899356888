"""What the planning experts (Kitchen, Ant) share: reset seeds away from lerobot-eval's, the loop that keeps the
first successful attempts, a report of what the expert achieved over every attempt, and a recording that resumes.

An expert is a picklable factory of `EpisodeExpert`s, each owning one env; `attempt(reset_seed)` plays one
episode from `env.reset(seed=reset_seed)` and returns its frames and outcome. Attempts are independent (each
draws its randomness from its reset seed), so they run in worker processes and are kept one file each in an
attempts folder beside the dataset: a recording killed part-way resumes from the attempts it finished, and the
dataset is the first `n` successful attempts in seed order whatever the number of workers or pieces.
"""

from __future__ import annotations

import ctypes
import json
import logging
import multiprocessing
import os
import shutil
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.writer import Frame, env_frame
from lerobot_quest.envs.multigoal import goal_order_entropy

# Reset seeds of generated episodes start here: `lerobot-eval` draws its episodes from --seed (1000 by default)
# upwards, so demonstrations never share an initial state with an evaluation of fewer than ~10^6 episodes.
TRAIN_SEED_OFFSET = 1_000_000
# How many attempts a recording may spend per episode it keeps before it gives up on the rest.
MAX_ATTEMPTS_PER_EPISODE = 3

def reward_columns(reward: float, success: bool) -> dict[str, np.ndarray]:
    """The env's answer to a recorded step (its reward, and whether it ended the episode successfully), as
    lerobot/pusht stores it: `REWARD_FEATURES`."""
    return {"next.reward": np.array([reward], np.float32), "next.done": np.array([success]),
            "next.success": np.array([success])}


def reward_frame(obs: dict[str, np.ndarray], action: np.ndarray, reward: float, success: bool, task: str) -> Frame:
    """A dataset frame: the env's observation (`env_frame`'s features), the action taken from it, and the env's
    answer to it (`reward_columns`)."""
    return {**env_frame(obs, np.asarray(action, np.float32), task), **reward_columns(reward, success)}


@dataclass
class Attempt:
    """One expert episode: its frames (kept only when successful), whether the env judged it a success, and the
    expert's score on it (tasks or goals reached)."""

    success: bool
    score: float
    frames: list[Frame] | None = None
    order: list[int] = field(default_factory=list)  # the tasks / goals in the order the env reported them


class EpisodeExpert(Protocol):
    def attempt(self, reset_seed: int) -> Attempt: ...

    def close(self) -> None: ...


@dataclass
class ExpertReport:
    """What the expert achieved over every attempt (kept or not); `score` names what `Attempt.score` counts."""

    score: str = "score"
    attempts: int = 0
    played: int = 0  # of the attempts, those this call played (the others a resumed recording had kept)
    successes: int = 0
    score_sum: float = 0.0
    orders: list[list[int]] = field(default_factory=list)  # of the kept episodes
    kept_seeds: list[int] = field(default_factory=list)  # their reset seeds, in the dataset's episode order

    def add(self, attempt: Attempt, kept: bool, reset_seed: int | None = None, played: bool = True) -> None:
        self.attempts += 1
        self.played += int(played)
        self.successes += int(attempt.success)
        self.score_sum += attempt.score
        if kept:
            self.orders.append(list(attempt.order))
            if reset_seed is not None:
                self.kept_seeds.append(reset_seed)

    def merge(self, other: ExpertReport) -> None:
        """Add the attempts of another recording (another task's) to this report."""
        self.attempts += other.attempts
        self.played += other.played
        self.successes += other.successes
        self.score_sum += other.score_sum
        self.orders += other.orders
        self.kept_seeds += other.kept_seeds

    def __str__(self) -> str:
        text = (f"expert: {self.successes}/{self.attempts} episodes successful "
                f"({100 * self.successes / max(1, self.attempts):.1f} %), mean {self.score} "
                f"{self.score_sum / max(1, self.attempts):.3f}")
        if any(self.orders):  # the multi-goal experts' (a LIBERO episode has no order)
            text += (f"; the {len(self.orders)} kept show {len({tuple(o) for o in self.orders})} distinct orders, "
                     f"order entropy {goal_order_entropy(self.orders):.2f} bits")
        return text


class AttemptStore:
    """Finished attempts of one recording, a file each (`<reset seed>.npz`, written whole or not at all), in a
    folder that also names the settings they were recorded with; a folder of other settings is refused."""

    SETTINGS_FILE = "settings.json"

    def __init__(self, folder: Path, settings: dict):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        marker = self.folder / self.SETTINGS_FILE
        settings = json.loads(json.dumps(settings, default=str))
        if marker.is_file():
            kept = json.loads(marker.read_text())
            if kept != settings:
                differ = ", ".join(f"{key}={kept.get(key)!r} (now {settings.get(key)!r})"
                                   for key in sorted(kept.keys() | settings.keys())
                                   if kept.get(key) != settings.get(key))
                raise FileExistsError(f"{self.folder} holds attempts of another recording ({differ}): remove it, or "
                                      f"record to another --root")
        else:
            marker.write_text(json.dumps(settings, indent=2))

    def path(self, reset_seed: int) -> Path:
        return self.folder / f"{reset_seed}.npz"

    def load(self, reset_seed: int) -> Attempt | None:
        path = self.path(reset_seed)
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as saved:
            meta = json.loads(str(saved["meta"]))
            frames = None
            if meta["kept_frames"]:
                columns = {key: saved[key] for key in saved.files if key != "meta"}
                length = meta["length"]
                frames = [{**{key: value[t] for key, value in columns.items()}, "task": meta["task"]}
                          for t in range(length)]
        return Attempt(success=meta["success"], score=meta["score"], frames=frames, order=meta["order"])

    def save(self, reset_seed: int, attempt: Attempt) -> None:
        meta = {"success": attempt.success, "score": attempt.score, "order": attempt.order,
                "kept_frames": attempt.frames is not None}
        columns: dict[str, np.ndarray] = {}
        if attempt.frames:
            meta |= {"length": len(attempt.frames), "task": attempt.frames[0]["task"]}
            columns = {key: np.stack([frame[key] for frame in attempt.frames])
                       for key in attempt.frames[0] if key != "task"}
        partial = self.folder / f".{reset_seed}.partial.npz"
        np.savez_compressed(partial, meta=np.array(json.dumps(meta)), **columns)
        partial.replace(self.path(reset_seed))

    def remove(self) -> None:
        """Once their dataset is written: a rerun of the recording reuses the dataset, not the attempts."""
        shutil.rmtree(self.folder, ignore_errors=True)


def attempts_folder(root: Path) -> Path:
    """Where the finished attempts of a recording to `root` are kept until its dataset is written."""
    root = Path(root)
    return root.parent / f"{root.name}.attempts"


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None


def die_with_parent() -> None:
    """Have the kernel kill this process when its parent dies (Linux; elsewhere a no-op): a recording that is
    killed (not interrupted, which closes its pool) leaves no worker behind playing attempts nobody collects."""
    if _prctl is not None and _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")


_worker_expert: EpisodeExpert | None = None


def _start_worker(make_expert: Callable[[], EpisodeExpert]) -> None:
    global _worker_expert
    die_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _worker_expert = make_expert()


def _run_attempt(reset_seed: int) -> Attempt:
    assert _worker_expert is not None
    return _worker_expert.attempt(reset_seed)


def expert_episodes(make_expert: Callable[[], EpisodeExpert], n_episodes: int, seed: int, store: AttemptStore,
                    report: ExpertReport, workers: int = 1, desc: str = "demos") -> Iterator[list[Frame]]:
    """The frames of the first `n_episodes` successful attempts from reset seeds TRAIN_SEED_OFFSET + seed, +1, ...
    (at most MAX_ATTEMPTS_PER_EPISODE x `n_episodes` attempts). Attempts already in `store` are reused; new ones are
    played by `workers` processes (1: this one) and saved as they finish, kept or not."""
    first, limit = TRAIN_SEED_OFFSET + seed, MAX_ATTEMPTS_PER_EPISODE * n_episodes
    reused = sum(store.path(first + i).is_file() for i in range(limit))
    if reused:
        logging.info("resuming: %d finished attempts kept in %s", reused, store.folder)
    progress = tqdm(total=n_episodes, desc=desc, unit="ep")
    kept = 0
    for reset_seed, attempt, played in _attempts_in_order(make_expert, first, limit, store, workers,
                                                          lambda: n_episodes - kept):
        keep = attempt.success and attempt.frames is not None
        report.add(attempt, keep, reset_seed, played)
        if keep:
            kept += 1
            progress.update(1)
            yield attempt.frames
        if kept == n_episodes:
            break
    progress.close()
    logging.info("%s", report)
    if kept < n_episodes:
        logging.warning("only %d of %d expert episodes succeeded in %d attempts", kept, n_episodes, report.attempts)


def _attempts_in_order(make_expert: Callable[[], EpisodeExpert], first: int, limit: int, store: AttemptStore,
                       workers: int, still_needed: Callable[[], int]) -> Iterator[tuple[int, Attempt, bool]]:
    """Attempts first, first + 1, ... in seed order, from the store or played (and stored), each with whether it
    was played; at most `workers` played at once, and never more in flight than are still needed."""
    if workers <= 1:
        expert = None
        try:
            for reset_seed in range(first, first + limit):
                attempt = store.load(reset_seed)
                played = attempt is None
                if played:
                    expert = expert or make_expert()
                    attempt = expert.attempt(reset_seed)
                    store.save(reset_seed, attempt)
                yield reset_seed, attempt, played
        finally:
            if expert is not None:
                expert.close()
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_start_worker, initargs=(make_expert,)) as pool:
        pending: dict[int, multiprocessing.pool.AsyncResult] = {}
        submitted = first
        for reset_seed in range(first, first + limit):
            while submitted < first + limit and len(pending) < workers and submitted - reset_seed < still_needed():
                if not store.path(submitted).is_file():
                    pending[submitted] = pool.apply_async(_run_attempt, (submitted,))
                submitted += 1
            played = reset_seed in pending
            if played:
                attempt = pending.pop(reset_seed).get()
                store.save(reset_seed, attempt)
            else:
                attempt = store.load(reset_seed)
                if attempt is None:  # not submitted: fewer were needed when its turn came to be submitted
                    played, attempt = True, pool.apply(_run_attempt, (reset_seed,))
                    store.save(reset_seed, attempt)
            yield reset_seed, attempt, played
