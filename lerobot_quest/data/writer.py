"""Writing LeRobotDataset v3.0 safely: build in a temporary folder beside the target, move it in when complete."""

from __future__ import annotations

import glob
import json
import logging
import os
import shutil
import socket
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

Frame = dict[str, np.ndarray | str]


def episode_frames(columns: dict[str, np.ndarray], task: str) -> list[Frame]:
    """Split per-episode arrays of equal length (feature name -> (T, ...)) into frames for `add_frame`."""
    lengths = {key: len(value) for key, value in columns.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"episode columns differ in length: {lengths}")
    length = next(iter(lengths.values()))
    return [{**{key: value[t] for key, value in columns.items()}, "task": task} for t in range(length)]


STAGING_INFIX = ".tmp-"
OWNER_FILE = "owner.json"


def check_root(root: Path, overwrite: bool, sources: Iterable[Path] = ()) -> None:
    """Refuse a `--root` whose replacement would delete what this writer did not make: an existing dataset without
    `overwrite`, anything but a LeRobotDataset (or an empty folder) even with it, the working directory or one of
    its parents, and a folder holding one of the `sources` being converted. Called before writing and again
    right before the new dataset is moved into place."""
    root = Path(root)
    resolved = root.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise FileExistsError(f"dataset root {root} is the working directory or one of its parents; writing the "
                              f"dataset there would replace it: choose a new folder for --root")
    for source in sources:
        source = Path(source).resolve()
        if source == resolved or resolved in source.parents:
            raise FileExistsError(f"dataset root {root} contains the input {source}; writing the dataset there "
                                  f"would delete it: choose a --root outside the input")
    if not (root.exists() or root.is_symlink()):
        return
    if not overwrite:
        raise FileExistsError(f"dataset root {root} already exists; pass --overwrite=true to replace it")
    if root.is_symlink() or not root.is_dir():
        raise FileExistsError(f"dataset root {root} is {'a link' if root.is_symlink() else 'a file'}, not a "
                              f"dataset folder; --overwrite=true only replaces a LeRobotDataset: remove it yourself "
                              f"or choose another --root")
    if any(root.iterdir()) and not (root / "meta" / "info.json").is_file():
        raise FileExistsError(f"dataset root {root} is a folder that is not a LeRobotDataset (no meta/info.json); "
                              f"--overwrite=true only replaces a dataset, never other files: remove it yourself or "
                              f"choose another --root")


def clean_stale_staging(root: Path) -> None:
    """Remove the temporary folders (`.<root name>.tmp-*` beside `root`) that runs killed before they finished
    left behind. A folder whose process still runs on this machine is left alone. A killed run that had already
    moved the old dataset aside (`previous/`) but not yet moved the new one in gets the old one back at `root`."""
    root = Path(root)
    if not root.parent.is_dir():
        return
    log = logging.getLogger(__name__)
    for staging in sorted(root.parent.glob(f".{glob.escape(root.name)}{STAGING_INFIX}*")):
        if not staging.is_dir() or staging.is_symlink() or _owner_alive(staging):
            continue
        previous = staging / "previous"
        if previous.is_dir() and not (root.exists() or root.is_symlink()):
            previous.rename(root)
            log.warning("restored the dataset %s, which an interrupted run had moved aside to %s", root, previous)
        log.warning("removing %s, left behind by an interrupted run", staging)
        shutil.rmtree(staging, ignore_errors=True)


def _owner_alive(staging: Path) -> bool:
    try:
        owner = json.loads((staging / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return False  # no owner: written by a run that died before it got that far, or by an older version
    if owner.get("host") != socket.gethostname():
        return True  # another machine's run (shared file system): not ours to judge
    try:
        os.kill(int(owner["pid"]), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, KeyError, TypeError, ValueError):
        return True
    return True


@contextmanager
def atomic_dataset_dir(root: Path, overwrite: bool = False, sources: Iterable[Path] = ()) -> Iterator[Path]:
    """Yield a fresh temporary path; on success it replaces `root`, on any error nothing is left behind.

    `root` is checked (`check_root`) before and again at the swap, so a dataset that another run put there in
    the meantime is never replaced without `overwrite`; the swap itself only ever replaces a LeRobotDataset.
    """
    root = Path(root)
    sources = tuple(sources)
    clean_stale_staging(root)  # first: it may put back a dataset an interrupted run had moved aside
    check_root(root, overwrite, sources)
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}{STAGING_INFIX}", dir=root.parent))
    (staging / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}))
    target = staging / "dataset"  # LeRobotDataset.create wants a path that does not exist yet
    try:
        yield target
        check_root(root, overwrite, sources)
        # Swap by renames: the old dataset is only deleted (with the staging folder) once the new one is in place.
        previous = staging / "previous"
        if root.exists():
            root.rename(previous)
        try:
            # Fails (instead of replacing) if a non-empty folder appeared at root since the check.
            target.rename(root)
        except BaseException as error:
            if previous.exists() and not root.exists():
                previous.rename(root)
            if isinstance(error, OSError) and root.exists():
                raise FileExistsError(f"dataset root {root} appeared while this dataset was being written (another "
                                      f"run?); it is kept as it is and nothing was written") from error
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def env_frame(obs: dict[str, np.ndarray], action: np.ndarray, task: str) -> Frame:
    """A dataset frame from an observation of our state envs (`agent_pos`, optional `environment_state` and
    `pixels`, named as the env configs' features_map names them) and the action taken from it."""
    frame: Frame = {"observation.state": obs["agent_pos"].astype(np.float32)}
    if "environment_state" in obs:
        frame["observation.environment_state"] = obs["environment_state"].astype(np.float32)
    frame.update(action=action, task=task)
    if "pixels" in obs:
        frame["observation.image"] = obs["pixels"]
    return frame


@contextmanager
def scheduling_policy_kept() -> Iterator[None]:
    """Put the calling thread's CPU scheduling policy back as it was. LeRobot encodes the videos with libsvtav1,
    which, run as root, moves the encoding thread to SCHED_FIFO (measured 2026-12-21): the recording's busy loops,
    and every process it starts afterwards (a test's or a benchmark's lerobot-train), would then run real-time and
    starve the rest of the machine, down to OpenMP workers spinning for a core that never frees."""
    if not hasattr(os, "sched_getscheduler"):  # not Linux
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if os.sched_getscheduler(0) != policy:
            os.sched_setscheduler(0, policy, param)


def write_dataset(root: Path, repo_id: str, fps: int, features: dict, episodes: Iterable[list[Frame]],
                  overwrite: bool = False, robot_type: str | None = None, video: bool = True,
                  sources: Iterable[Path] = ()) -> LeRobotDataset:
    """Write episodes (lists of frames with a 'task' string) and return the finished dataset, loaded from disk.
    `video`: the "image" features are stored as video, which training decodes frame by frame, instead of as PNG
    in the parquet rows, which LeRobot decodes whole for every row an action chunk touches. `sources`: the files
    or folders the episodes are read from, which `root` must not contain."""
    if video:
        features = {key: {**spec, "dtype": "video"} if spec["dtype"] == "image" else spec
                    for key, spec in features.items()}
    with atomic_dataset_dir(root, overwrite, sources) as staging:
        dataset = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features, root=staging,
                                        robot_type=robot_type, use_videos=video, image_writer_threads=0)
        n_episodes = 0
        try:
            for episode in episodes:
                for frame in episode:
                    dataset.add_frame(frame)
                with scheduling_policy_kept():
                    dataset.save_episode()
                n_episodes += 1
        finally:
            # Also on error: LeRobot's writers flush buffered metadata when closed (or garbage-collected), which
            # must happen before the staging folder is removed, not into a re-created one after it.
            with scheduling_policy_kept():
                dataset.finalize()
        if n_episodes == 0:
            raise RuntimeError(f"no episodes were recorded for {repo_id}; nothing written to {root}")
    return LeRobotDataset(repo_id, root=root)
