"""Diffusion Policy's PushT replay buffer (`pusht_cchi_v7_replay.zarr`, zarr v2) -> LeRobot's `pusht` env features.

The store holds `data/{img (N, 96, 96, 3), state (N, 5) = [agent x, y, block x, y, block angle], action (N, 2),
keypoint, n_contacts}` and `meta/episode_ends` (E,) (exclusive end index of each episode). LeRobot's `pusht` env
observes either `observation.image` + `observation.state` (`--env.obs_type=pixels_agent_pos`) or
`observation.environment_state` + `observation.state` (`environment_state_agent_pos`); `--obs_type` picks the
same pair, since a policy trained on both could not be evaluated on either. `observation.environment_state` is
gym-pusht's 16-d T keypoints, recomputed from the block pose with gym-pusht's own T geometry (the zarr's
`keypoint` array is Diffusion Policy's different 9-point set).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.convert.inputs import (ConvertConfig, ConvertInputError, check_finite, check_length,
                                               check_shape, read_array)
from lerobot_quest.data.pusht import Tee
from lerobot_quest.data.writer import Frame, episode_frames, write_dataset
from lerobot_quest.envs.common import check_obs_type
from lerobot_quest.envs.pusht import PUSHT_FPS, PUSHT_OBS_TYPES, PUSHT_TASK, pusht_features
from lerobot_quest.extras import require


@dataclass
class PushTConvertConfig(ConvertConfig):
    # The `pusht_cchi_v7_replay.zarr` folder.
    input: Path = Path("data/pusht/pusht_cchi_v7_replay.zarr")
    # Which of LeRobot's pusht observation pairs to write (the `--env.obs_type` to evaluate with).
    obs_type: str = "pixels_agent_pos"
    # Task string of every episode (the source has none).
    task: str = PUSHT_TASK


def tee_keypoints(block_pose: np.ndarray) -> np.ndarray:
    """(N, 3) block poses [x, y, angle] -> (N, 16) keypoints exactly as gym-pusht's `get_keypoints` returns them."""
    return Tee.from_gym_pusht().keypoints_at(block_pose)


def _open_store(path: Path):
    zarr = require("zarr", "convert", "lerobot-quest-convert pusht-zarr")
    if not path.is_dir():
        raise ConvertInputError(f"PushT zarr store not found (expected a folder): {path}")
    try:
        return zarr.open_group(str(path), mode="r")
    except Exception as error:  # zarr raises several types for a folder that is not a store
        raise ConvertInputError(f"{path}: cannot open as a zarr group ({error})") from error


def _array(store, key: str, source: Path):
    group, name = key.split("/")
    try:
        array = store[group][name] if group in store and name in store[group] else None
    except Exception as error:  # unreadable .zarray / .zgroup metadata
        raise ConvertInputError(f"{source}: cannot open zarr array {key!r} ({type(error).__name__}: {error})") \
            from error
    if array is None:
        raise ConvertInputError(f"{source}: missing zarr array {key!r}")
    return array


def scan_pusht(cfg: PushTConvertConfig) -> tuple[dict, np.ndarray]:
    """Check keys, shapes and episode boundaries; returns the arrays to read and the episode ends."""
    check_obs_type(cfg.obs_type, PUSHT_OBS_TYPES, "--obs_type")
    source = Path(cfg.input)
    store = _open_store(source)
    arrays = {"state": _array(store, "data/state", source), "action": _array(store, "data/action", source)}
    check_shape(arrays["state"], (None, 5), "data/state", source)
    check_shape(arrays["action"], (None, 2), "data/action", source)
    if cfg.obs_type == "pixels_agent_pos":
        arrays["img"] = _array(store, "data/img", source)
        check_shape(arrays["img"], (None, None, None, 3), "data/img", source)
    steps = arrays["action"].shape[0]
    for key, array in arrays.items():
        check_length(array, steps, f"data/{key}", source, "data/action")
    ends = read_array(_array(store, "meta/episode_ends", source), "meta/episode_ends", source).astype(np.int64)
    ends = ends.reshape(-1)
    if ends.size == 0 or (np.diff(ends, prepend=0) <= 0).any():
        raise ConvertInputError(f"{source}: 'meta/episode_ends' must be a non-empty increasing list of positive "
                                f"indices, got {ends[:10].tolist()}{'...' if ends.size > 10 else ''}")
    if ends[-1] != steps:
        raise ConvertInputError(f"{source}: 'meta/episode_ends' ends at step {ends[-1]} but 'data/action' has "
                                f"{steps} steps (truncated or mislabelled store)")
    return arrays, ends


def _uint8_images(images: np.ndarray, source: Path) -> np.ndarray:
    if images.dtype == np.uint8:
        return images
    if not np.isfinite(images).all() or images.min() < 0 or images.max() > 255:
        raise ConvertInputError(f"{source}: 'data/img' values must lie in [0, 255]")
    return np.round(images).astype(np.uint8)


def pusht_episodes(arrays: dict, ends: np.ndarray, cfg: PushTConvertConfig) -> Iterator[list[Frame]]:
    source = Path(cfg.input)
    for start, end in tqdm(zip(np.concatenate([[0], ends[:-1]]), ends), total=len(ends), desc="pusht episodes",
                           unit="ep"):
        state = read_array(arrays["state"], "data/state", source, slice(start, end)).astype(np.float64)
        action = read_array(arrays["action"], "data/action", source, slice(start, end)).astype(np.float32)
        check_finite(state, "data/state", source)
        check_finite(action, "data/action", source)
        columns = {"observation.state": state[:, :2].astype(np.float32), "action": action}
        if cfg.obs_type == "pixels_agent_pos":
            images = read_array(arrays["img"], "data/img", source, slice(start, end))
            columns["observation.image"] = _uint8_images(images, source)
        else:
            columns["observation.environment_state"] = tee_keypoints(state[:, 2:5]).astype(np.float32)
        yield episode_frames(columns, cfg.task)


def convert_pusht(cfg: PushTConvertConfig):
    arrays, ends = scan_pusht(cfg)
    image_shape = tuple(arrays["img"].shape[1:]) if "img" in arrays else (96, 96, 3)  # unused without images
    features = pusht_features(cfg.obs_type, image_shape)
    return write_dataset(cfg.root, cfg.repo_id, fps=PUSHT_FPS, features=features,
                         episodes=pusht_episodes(arrays, ends, cfg), overwrite=cfg.overwrite, video=cfg.video,
                         sources=[cfg.input], robot_type="2d pointer")
