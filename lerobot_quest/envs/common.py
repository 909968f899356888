"""What every env of this package builds the same way: observation types, LeRobot's feature map, the policy and
dataset features of the observations, vector envs, and the optional gymnasium-robotics import."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE

# "state": proprioception and the environment state only; "pixels_state": also a camera image (`observation.image`).
# An env may offer more (MetaWorld: `METAWORLD_OBS_TYPES`); every obs type whose name starts with "pixels" has the
# camera.
OBS_TYPES = ("state", "pixels_state")
# How LeRobot maps these envs' observation keys to policy features (`EnvConfig.features_map`).
FEATURES_MAP = {"action": ACTION, "agent_pos": OBS_STATE, "environment_state": OBS_ENV_STATE, "pixels": OBS_IMAGE}


# The env's answer to each recorded step (`next.reward`, `next.done`, `next.success`), as lerobot/pusht stores it.
REWARD_FEATURES = {
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
}


def check_obs_type(obs_type: str, allowed: tuple[str, ...] = OBS_TYPES, flag: str = "env.obs_type") -> str:
    """`obs_type` if the env offers it; otherwise an error naming `flag` (the env config's field, or the
    generator's `--obs_type`) and the choices."""
    if obs_type not in allowed:
        raise ValueError(f"{flag} must be one of {allowed}, got {obs_type!r}")
    return obs_type


def has_camera(obs_type: str) -> bool:
    """Whether observations of this (checked) obs type include the camera image."""
    return obs_type.startswith("pixels")


def clipped_action(env_type: str, action, limit: float, dtype=np.float64) -> np.ndarray:
    """The action as an array clipped to [-limit, limit]; NaN or inf is refused, naming the env and the first bad
    dimension: clipping keeps NaN, and MuJoCo would silently reset the unstable simulation, so a policy emitting
    NaN would score like an idle one instead of stopping lerobot-eval."""
    action = np.asarray(action, dtype=dtype)
    bad = np.flatnonzero(~np.isfinite(action))
    if bad.size:
        raise ValueError(f"env.type={env_type}: the action holds NaN or inf (first at action[{int(bad[0])}] = "
                         f"{action.reshape(-1)[bad[0]]}); the policy's output is broken")
    return np.clip(action, -limit, limit)


def image_feature(height: int, width: int) -> dict:
    """The LeRobotDataset feature of an RGB camera (`observation.image`, `observation.images.*`)."""
    return {"dtype": "image", "shape": (height, width, 3), "names": ["height", "width", "channel"]}


def env_policy_features(action_dim: int, state_dim: int, env_state_dim: int, obs_type: str, image_size: int,
                        obs_types: tuple[str, ...] = OBS_TYPES) -> dict[str, PolicyFeature]:
    """`EnvConfig.features`: action, agent_pos, environment_state (if `env_state_dim`) and the camera (for the
    obs types that have one); `obs_types`: the ones the env offers."""
    features = {
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(state_dim,)),
    }
    if env_state_dim:
        features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(env_state_dim,))
    if has_camera(check_obs_type(obs_type, obs_types)):
        features["pixels"] = PolicyFeature(type=FeatureType.VISUAL, shape=(image_size, image_size, 3))
    return features


def make_vector_env(factory: Callable[[], gym.Env], n_envs: int, use_async_envs: bool) -> gym.vector.VectorEnv:
    """`n_envs` copies of an env, as LeRobot's own EnvConfig.create_envs builds them (same-step autoreset)."""
    vector_cls = gym.vector.AsyncVectorEnv if use_async_envs and n_envs > 1 else gym.vector.SyncVectorEnv
    return vector_cls([factory for _ in range(n_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def success_per_task(info: dict, task_names: Sequence[str] | Mapping[int, str]) -> dict[str, float]:
    """Success rate (%) per task from lerobot-eval's `eval_info.json` (`eval_policy_all`'s "per_task"), named:
    LeRobot reports a task by its index in the env config's task list (`task_names`), the order the envs'
    `create_envs` builds them in; LIBERO by its suite's task id (`task_names`: id -> name)."""
    rates = {}
    for entry in info["per_task"]:
        successes = entry["metrics"]["successes"]
        rates[task_names[entry["task_id"]]] = 100.0 * sum(successes) / len(successes)
    return rates


def episodes_per_task(info: dict, task_names: Sequence[str] | Mapping[int, str]) -> dict[str, int]:
    """How many episodes of each task that `eval_info.json` holds, named as `success_per_task` names them."""
    return {task_names[entry["task_id"]]: len(entry["metrics"]["successes"]) for entry in info["per_task"]}
