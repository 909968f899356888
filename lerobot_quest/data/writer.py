"""Writing LeRobotDataset v3.0 safely: build in a temporary folder beside the target, move it in when complete."""

from __future__ import annotations

import shutil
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


@contextmanager
def atomic_dataset_dir(root: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary path; on success it replaces `root`, on any error nothing is left behind."""
    root = Path(root)
    if root.exists() and not overwrite:
        raise FileExistsError(f"dataset root {root} already exists; pass --overwrite=true to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.tmp-", dir=root.parent))
    target = staging / "dataset"  # LeRobotDataset.create wants a path that does not exist yet
    try:
        yield target
        # Swap by renames: the old dataset is only deleted (with the staging folder) once the new one is in place.
        previous = staging / "previous"
        if root.exists():
            root.rename(previous)
        try:
            target.rename(root)
        except BaseException:
            if previous.exists():
                previous.rename(root)
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def env_frame(obs: dict[str, np.ndarray], action: np.ndarray, task: str) -> Frame:
    """A dataset frame from an observation of our state envs (`agent_pos`, `environment_state`, optional
    `pixels`, named as the env configs' features_map names them) and the action taken from it."""
    frame: Frame = {"observation.state": obs["agent_pos"].astype(np.float32),
                    "observation.environment_state": obs["environment_state"].astype(np.float32),
                    "action": action, "task": task}
    if "pixels" in obs:
        frame["observation.image"] = obs["pixels"]
    return frame


def write_dataset(root: Path, repo_id: str, fps: int, features: dict, episodes: Iterable[list[Frame]],
                  overwrite: bool = False, robot_type: str | None = None) -> LeRobotDataset:
    """Write episodes (lists of frames with a 'task' string) and return the finished dataset, loaded from disk."""
    with atomic_dataset_dir(root, overwrite) as staging:
        dataset = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features, root=staging,
                                        robot_type=robot_type, use_videos=False, image_writer_threads=0)
        n_episodes = 0
        try:
            for episode in episodes:
                for frame in episode:
                    dataset.add_frame(frame)
                dataset.save_episode()
                n_episodes += 1
        finally:
            # Also on error: LeRobot's writers flush buffered metadata when closed (or garbage-collected), which
            # must happen before the staging folder is removed, not into a re-created one after it.
            dataset.finalize()
        if n_episodes == 0:
            raise RuntimeError(f"no episodes were recorded for {repo_id}; nothing written to {root}")
    return LeRobotDataset(repo_id, root=root)
