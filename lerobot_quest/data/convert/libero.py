"""LIBERO benchmark HDF5 (one file per task, `data/demo_<i>/...`) -> the features LeRobot's `libero` env produces.

The files are what LIBERO's `scripts/create_dataset.py` writes: per demo `actions` (T, 7) and `obs/` with
`agentview_rgb`, `eye_in_hand_rgb` (T, H, W, 3) uint8 in robosuite's image convention (OpenGL: upside down),
`ee_pos` (T, 3), `ee_ori` (T, 3, axis-angle), `gripper_states` (T, 2), ...; the `data` group's `problem_info`
attribute is JSON with the BDDL's `language_instruction`, which is not the string LeRobot's env reports for the
task (`task.language` of LIBERO's registry, made from the task's name): the dataset's task strings are the
registry's, found by the task name (`bddl_file_name`'s stem, else the file name without `_demo.hdf5`). After
LeRobot's `LiberoProcessorStep` the env gives `observation.images.image` / `image2` rotated by 180 degrees and
`observation.state` = [eef pos (3), eef axis-angle (3), gripper qpos (2)] (8); this converter writes exactly
that, at the 20 Hz control rate.
Images keep the files' resolution (128x128 in the released data): evaluate with
`--env.observation_height=128 --env.observation_width=128`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_quest.data.convert.inputs import (ConvertConfig, ConvertInputError, check_finite, check_length,
                                               check_shape, hdf5_item, open_hdf5, read_array)
from lerobot_quest.data.writer import Frame, episode_frames, write_dataset
from lerobot_quest.envs.common import image_feature
from lerobot_quest.envs.libero import LIBERO_SUITES, task_languages

LIBERO_FPS = 20
ACTION_DIM = 7
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
               "gripper_qpos_left", "gripper_qpos_right"]
# HDF5 obs key -> dataset feature, and the parts of observation.state in order with their widths.
CAMERAS = {"agentview_rgb": "observation.images.image", "eye_in_hand_rgb": "observation.images.image2"}
STATE_PARTS = {"ee_pos": 3, "ee_ori": 3, "gripper_states": 2}


@dataclass
class LiberoConvertConfig(ConvertConfig):
    # A LIBERO task file (`<task>_demo.hdf5`) or a folder: every `*.hdf5` in it becomes part of one dataset.
    input: Path = Path("data/libero_90")
    # Where the task strings come from: "registry" (the string `--env.type=libero` reports, so `lerobot-eval` finds
    # the task) or "file" (the file's own BDDL instruction: for tasks outside LIBERO's suites, which that env cannot
    # evaluate).
    task_strings: str = "registry"


@dataclass
class _Demo:
    source: Path
    key: str
    task: str


def libero_features(image_shape: tuple[int, int, int]) -> dict:
    features = {feature: image_feature(*image_shape[:2]) for feature in CAMERAS.values()}
    features["observation.state"] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}
    features["action"] = {"dtype": "float32", "shape": (ACTION_DIM,),
                          "names": ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]}
    return features


def _input_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.hdf5"))
        if not files:
            raise ConvertInputError(f"no *.hdf5 files in {path}")
        return files
    return [path]


TASK_STRING_SOURCES = ("registry", "file")


def _file_instruction(data, source: Path) -> str:
    if "problem_info" not in data.attrs:
        raise ConvertInputError(f"{source}: missing attribute 'data.attrs[problem_info]'")
    try:
        instruction = json.loads(data.attrs["problem_info"])["language_instruction"]
    except (json.JSONDecodeError, TypeError, KeyError) as error:
        raise ConvertInputError(f"{source}: 'data.attrs[problem_info]' is not JSON with a 'language_instruction' "
                                f"({error!r})") from error
    if isinstance(instruction, list):  # some LIBERO files store it as a list of words
        instruction = " ".join(instruction)
    return str(instruction).strip()


def task_name(data, source: Path) -> str:
    """The task's name in LIBERO's registry: the BDDL file's stem the file was made from, else the file's name as
    released (`<task>_demo.hdf5`)."""
    bddl = data.attrs.get("bddl_file_name")
    if bddl is not None:
        return Path(bddl.decode() if isinstance(bddl, bytes) else str(bddl)).stem
    return source.stem.removesuffix("_demo")


def _task_string(data, source: Path, languages: dict[str, str] | None) -> str:
    if languages is None:
        return _file_instruction(data, source)
    name = task_name(data, source)
    if name not in languages:
        raise ConvertInputError(f"{source}: task {name!r} is not in LIBERO's suites {list(LIBERO_SUITES)}, so "
                                f"--env.type=libero cannot evaluate it; pass --task_strings=file to keep the file's "
                                f"own instruction")
    return languages[name]


def _image_flip(data) -> tuple[slice, ...]:
    """Index that turns the stored frames into the env's processed orientation (a 180-degree rotation of OpenGL)."""
    convention = data.attrs.get("macros_image_convention", "opengl")
    convention = convention.decode() if isinstance(convention, bytes) else str(convention)
    # opencv frames are already flipped vertically, so only the horizontal flip remains.
    return (slice(None), slice(None), slice(None, None, -1)) if convention == "opencv" else \
        (slice(None), slice(None, None, -1), slice(None, None, -1))


def _demo_keys(data, source: Path) -> list[str]:
    keys = [key for key in data.keys() if re.fullmatch(r"demo_\d+", key)]
    if not keys:
        raise ConvertInputError(f"{source}: no 'data/demo_<i>' groups")
    return sorted(keys, key=lambda key: int(key.split("_")[1]))


def scan_libero(files: list[Path], languages: dict[str, str] | None) -> tuple[list[_Demo], tuple[int, int, int]]:
    """Check every demo's keys, shapes and lengths before anything is written; `languages`: task name -> task
    string (None: the files' own instructions)."""
    demos, image_shape = [], None
    for source in files:
        with open_hdf5(source, "LIBERO demonstration file") as handle:
            data = hdf5_item(handle, "data", source, kind="group")
            task = _task_string(data, source, languages)
            for key in _demo_keys(data, source):
                demo = data[key]
                actions = hdf5_item(demo, "actions", source)
                check_shape(actions, (None, ACTION_DIM), f"data/{key}/actions", source)
                obs = hdf5_item(demo, "obs", source, kind="group")
                for camera in CAMERAS:
                    frames = hdf5_item(obs, camera, source)
                    name = f"data/{key}/obs/{camera}"
                    check_shape(frames, (None, None, None, 3), name, source)
                    check_length(frames, actions.shape[0], name, source, f"data/{key}/actions")
                    if frames.dtype != np.uint8:
                        raise ConvertInputError(f"{source}: {name!r} has dtype {frames.dtype}, expected uint8")
                    image_shape = image_shape or tuple(frames.shape[1:])
                    if tuple(frames.shape[1:]) != image_shape:
                        raise ConvertInputError(f"{source}: {name!r} frames are {tuple(frames.shape[1:])}, but "
                                                f"earlier demos have {image_shape}; one dataset has one image size")
                for part, width in STATE_PARTS.items():
                    name = f"data/{key}/obs/{part}"
                    values = hdf5_item(obs, part, source)
                    check_shape(values, (None, width), name, source)
                    check_length(values, actions.shape[0], name, source, f"data/{key}/actions")
                if actions.shape[0] == 0:
                    raise ConvertInputError(f"{source}: 'data/{key}/actions' is empty")
                demos.append(_Demo(source, key, task))
    return demos, image_shape


def libero_episodes(demos: list[_Demo]) -> Iterator[list[Frame]]:
    progress = tqdm(total=len(demos), desc="libero demos", unit="demo")
    for source in dict.fromkeys(demo.source for demo in demos):
        with open_hdf5(source, "LIBERO demonstration file") as handle:
            flip = _image_flip(handle["data"])
            for demo in (d for d in demos if d.source == source):
                group, prefix = handle["data"][demo.key], f"data/{demo.key}"
                actions = read_array(group["actions"], f"{prefix}/actions", source).astype(np.float32)
                state = np.concatenate([read_array(group["obs"][part], f"{prefix}/obs/{part}", source)
                                        for part in STATE_PARTS], axis=1).astype(np.float32)
                check_finite(actions, f"{prefix}/actions", source)
                check_finite(state, f"{prefix}/obs/{{{','.join(STATE_PARTS)}}}", source)
                images = {feature: np.ascontiguousarray(read_array(group["obs"][camera], f"{prefix}/obs/{camera}",
                                                                   source)[flip])
                          for camera, feature in CAMERAS.items()}
                yield episode_frames({**images, "observation.state": state, "action": actions}, demo.task)
                progress.update(1)
    progress.close()


def convert_libero(cfg: LiberoConvertConfig):
    if cfg.task_strings not in TASK_STRING_SOURCES:
        raise ConvertInputError(f"--task_strings must be one of {TASK_STRING_SOURCES}, got {cfg.task_strings!r}")
    languages = task_languages() if cfg.task_strings == "registry" else None
    demos, image_shape = scan_libero(_input_files(Path(cfg.input)), languages)
    return write_dataset(cfg.root, cfg.repo_id, fps=LIBERO_FPS, features=libero_features(image_shape),
                         episodes=libero_episodes(demos), overwrite=cfg.overwrite, video=cfg.video,
                         sources=[cfg.input], robot_type="panda")
