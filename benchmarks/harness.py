"""Shared parts of the quality benchmarks: train with the real `lerobot-train`, evaluate with LeRobot's own
evaluator (`eval_policy_all`, the function `lerobot-eval` calls, here without rendering videos), report.

Each benchmark script trains every peer on the same dataset with the same step budget and batch size, then
evaluates every checkpoint on the same seeded episodes.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import torch
import yaml

# die_with_parent: in a benchmark's pool workers and its lerobot-train children (preexec_fn), so that killing a
# benchmark leaves nothing behind holding the cores.
from lerobot_quest.data.expert import die_with_parent
from lerobot_quest.envs.common import success_per_task  # noqa: F401  (the benchmarks' per-task success rates)

RESULTS_DIR = Path(__file__).parent / "results"
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
# lerobot-train's periodic log line, e.g. "step:200 smpl:6K ep:30 epch:1.2 loss:0.123 grdn:1.5 lr:1.0e-04
# updt_s:0.150 data_s:0.060"
# LeRobot's diffusion at its default sizes is too slow to train and roll out on a CPU: quick modes use a smaller
# U-Net and 10 DDIM denoising steps.
DIFFUSION_CPU_ARGS = ("--policy.down_dims=[128,256,512]", "--policy.noise_scheduler_type=DDIM",
                      "--policy.num_inference_steps=10")
# Half as wide again for the medium MetaWorld mode, which trains ~4x longer (0.23 vs 0.75 s per update at batch 32).
DIFFUSION_TINY_ARGS = ("--policy.down_dims=[64,128,256]", *DIFFUSION_CPU_ARGS[1:])
_LOG_LINE = re.compile(r"step:(?P<step>\S+) .*?loss:(?P<loss>\S+) .*?updt_s:(?P<updt>\S+) data_s:(?P<data>\S+)")


# Variants of a peer for ablations (`--peers quest_sinusoidal`): name -> (peer, extra lerobot-train flags): one of
# our departures from the QueST authors put back, or a setting the few-shot gap may depend on.
VARIANTS = {
    # The paper's decoder: every decoded action cross-attends to all codes (quest_cpu.yaml: block-causal).
    "quest_full_decoder": ("quest", ("--policy.tokenizer.decoder_cross_attention=full",)),
    # The authors' prior positions: fixed sin/cos on <start> and the codes, none on the context (here: learned).
    "quest_sinusoidal": ("quest", ("--policy.prior_position_embedding=sinusoidal",)),
    # The authors' optimiser groups: no weight decay on biases, norms and embeddings (here: decay on all).
    "quest_authors_wd": ("quest", ("--policy.optimizer_decay_norms_and_biases=false",)),
    # Observation history (the authors' QueST sees one frame; VQ-BeT five): 2 and 5 frames per prediction.
    "quest_history2": ("quest", ("--policy.n_obs_steps=2",)),
    "quest_history5": ("quest", ("--policy.n_obs_steps=5",)),
    # The prior as deep as quest_vqbet's (6 layers; quest_cpu.yaml: 3): on 45 MetaWorld tasks quest_vqbet's multitask
    # success was 15 points higher at the same epochs.
    "quest_6layers": ("quest", ("--policy.n_layers=6",)),
    # VQ-BeT's offset head given to QueST (not in the paper): a continuous correction of the decoded chunk from the
    # prior's view of the observation, whose L1 also trains the prior; quest_vqbet's few-shot success rests on its
    # offset head adapting (no_offset_loss, docs/benchmarks/metaworld.md). At quest_vqbet's weight 100 and at 10.
    # quest_pusht.yaml has the head on, so on PushT quest_offset is the preset itself.
    "quest_offset": ("quest", ("--policy.offset_head=true",)),
    "quest_offset10": ("quest", ("--policy.offset_head=true", "--policy.offset_loss_weight=10")),
}


def base_peer(name: str) -> str:
    """The peer a variant is built on (a peer is its own base)."""
    return VARIANTS[name][0] if name in VARIANTS else name


def peer_args(name: str, tokenizer_steps: int, quest_preset: str = "quest_cpu.yaml",
              diffusion_args: tuple[str, ...] = ()) -> list[str]:
    """lerobot-train policy flags of one peer; the two-stage ones spend `tokenizer_steps` on the tokenizer."""
    if name in VARIANTS:
        base, flags = VARIANTS[name]
        return [*peer_args(base, tokenizer_steps, quest_preset, diffusion_args), *flags]
    if name == "quest":
        return [f"--policy=include {CONFIGS / 'policy' / quest_preset}", f"--policy.tokenizer_steps={tokenizer_steps}"]
    if name == "quest_vqbet":
        return ["--policy.type=quest_vqbet", f"--policy.tokenizer_steps={tokenizer_steps}"]
    if name == "vqbet":
        # No ImageNet weights offline: a ResNet-18 from scratch with GroupNorm (how lerobot/vqbet_pusht was trained).
        return ["--policy.type=vqbet", f"--policy.n_vqvae_training_steps={tokenizer_steps}",
                "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true"]
    if name == "diffusion":
        return ["--policy.type=diffusion", *diffusion_args]
    raise ValueError(f"unknown peer {name!r}")


# quest's few-shot fine-tuning, as the authors' LIBERO recipe (paper Table 7: loss scale 10): the decoder tuned with
# the L1 loss on decoded predicted codes (paper Eq. 7). The others fine-tune as LeRobot does.
QUEST_FINETUNE = ("--policy.decoder_l1_weight=10",)
NUMBER_TYPES = {"int": int, "float": float}  # the Mode fields (annotations as strings) a flag can override


def mode_parser(doc: str, modes: dict) -> argparse.ArgumentParser:
    """`--quick` (default) / `--<other mode>`, `--results-dir`, and `--<field>` for every number field of the modes."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    choice = parser.add_mutually_exclusive_group()
    for name in modes:
        choice.add_argument(f"--{name}", dest="mode", action="store_const", const=name,
                            help="the default" if name == "quick" else None)
    parser.set_defaults(mode="quick")
    for f in dataclasses.fields(next(iter(modes.values()))):
        if f.type in NUMBER_TYPES:
            parser.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=NUMBER_TYPES[f.type],
                                help="overrides the mode's value")
    parser.add_argument("--results-dir", type=Path, default=RESULTS_DIR, help="where to write the results")
    return parser


def resolve_mode(args: argparse.Namespace, modes: dict, **overrides):
    """The chosen mode with the number flags (and `overrides`, where not None) that were given."""
    mode = modes[args.mode]
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(mode)
             if f.type in NUMBER_TYPES and getattr(args, f.name) is not None}
    return dataclasses.replace(mode, **given, **{k: v for k, v in overrides.items() if v is not None})


@dataclass
class TrainResult:
    checkpoint: Path
    wall_s: float  # every piece of the run together, when it was interrupted and resumed
    final_loss: float | None  # the last logged training loss (averaged over the last log window)
    update_s: float | None  # median logged time of one update (forward, backward, optimizer)
    data_s: float | None = None  # median logged time spent waiting for a batch
    resumed_from: tuple[int, ...] = ()  # the checkpoints' steps it was resumed from after an interruption


_PROGRESS_S = 30  # how often a run under way records its wall time, which an interruption would lose


def set_aside(output_dir: Path, *files: Path) -> None:
    """Move a run and its records into `<name>.replaced/`, in place of the one kept there."""
    aside = output_dir.parent / f"{output_dir.name}.replaced"
    if aside.exists():
        shutil.rmtree(aside)
    aside.mkdir()
    for path in (output_dir, *files):
        if path.exists():
            path.rename(aside / path.name)
    print(f"    the run of another command in {output_dir} is kept in {aside}", flush=True)


def train(policy_args: list[str], dataset: Path, output_dir: Path, steps: int, batch_size: int, seed: int,
          log_freq: int = 50, save_freq: int | None = None, num_workers: int = 0,
          resume_every: int | None = None) -> TrainResult:
    """One `lerobot-train` run (checkpoints every `save_freq` steps, default: the last only); its full log is
    kept beside `output_dir` as `<name>.train.log`. In a kept `--work-dir`, a finished run of the same command
    is reused, and an interrupted one (a benchmark longer than a session) resumes from its last checkpoint with
    `lerobot-train --resume=true`, whose data order and RNG state make it the run an uninterrupted one would
    have been. A run of another command (an edited preset, another budget under the same name) is started
    again, and the finished or interrupted one it replaces is moved to `<name>.replaced/` (the previous one there
    removed) rather than deleted: hours of training are not lost to a changed flag. `resume_every` saves more
    often, only to resume from: it is not part of the command a run is known by, so a finished run saved at
    `save_freq` alone is reused by a call that adds it (a curve evaluates the `save_freq` checkpoints only)."""
    checkpoint = output_dir / "checkpoints" / "last" / "pretrained_model"
    log_path = output_dir.parent / f"{output_dir.name}.train.log"
    record = output_dir.parent / f"{output_dir.name}.result.json"
    under_way = output_dir.parent / f"{output_dir.name}.under_way.json"  # its command, wall time, resumes
    cmd = [str(BIN / "lerobot-train"), *policy_args, f"--dataset.repo_id=local/{dataset.name}",
           f"--dataset.root={dataset}", f"--output_dir={output_dir}", f"--steps={steps}",
           f"--batch_size={batch_size}", f"--save_freq={save_freq or steps}", f"--log_freq={log_freq}",
           f"--num_workers={num_workers}",
           f"--seed={seed}", "--wandb.enable=false", "--policy.device=cpu", "--policy.push_to_hub=false"]
    if resume_every and save_freq and save_freq % resume_every:
        raise ValueError(f"resume_every={resume_every} must divide save_freq={save_freq}: lerobot-train saves at "
                         "one frequency, and the checkpoints every save_freq steps must be among them")
    executed = [f"--save_freq={resume_every}" if arg.startswith("--save_freq=") and resume_every else arg
                for arg in cmd]
    inputs = input_digests(policy_args)
    with claimed(output_dir):
        if record.is_file() and checkpoint.is_dir():
            saved = json.loads(record.read_text())
            if saved["command"] == cmd and saved.get("inputs", inputs) == inputs:  # older records: no digests
                print(f"    reusing the finished run {output_dir}", flush=True)
                return TrainResult(checkpoint, saved["wall_s"], saved["final_loss"], saved["update_s"],
                                   saved.get("data_s"), tuple(saved.get("resumed_from", ())))
        progress = json.loads(under_way.read_text()) if under_way.is_file() else {}
        train_config = checkpoint / "train_config.json"
        if progress.get("command") == cmd and progress.get("inputs") == inputs and train_config.is_file():
            step = int(checkpoint.parent.resolve().name)
            progress["resumed_from"].append(step)
            print(f"    resuming the interrupted run {output_dir} from step {step}", flush=True)
            run, mode = [str(BIN / "lerobot-train"), "--resume=true", f"--config_path={train_config}",
                         f"--output_dir={output_dir}"], "a"
        else:
            if (output_dir / "checkpoints").is_dir():  # another command's run
                set_aside(output_dir, record, under_way, log_path)
            elif output_dir.exists():  # stopped before its first checkpoint
                shutil.rmtree(output_dir)
            progress = {"command": cmd, "inputs": inputs, "wall_s": 0.0, "resumed_from": []}
            run, mode = executed, "w"
        before, start = progress["wall_s"], time.perf_counter()
        with open(log_path, mode) as log:
            proc = subprocess.Popen(run, stdout=log, stderr=subprocess.STDOUT, env=ENV, preexec_fn=die_with_parent)
            while True:
                write_whole(under_way, json.dumps({**progress, "wall_s": before + time.perf_counter() - start}))
                try:
                    proc.wait(timeout=_PROGRESS_S)
                    break
                except subprocess.TimeoutExpired:
                    continue
        wall = before + time.perf_counter() - start
        text = log_path.read_text()
        if proc.returncode != 0 or not checkpoint.is_dir():
            raise RuntimeError(f"lerobot-train failed ({proc.returncode}); see {log_path}:\n{text[-3000:]}")
        matches = list(_LOG_LINE.finditer(text))
        updates, waits = [float(m["updt"]) for m in matches], [float(m["data"]) for m in matches]
        result = TrainResult(checkpoint, wall, float(matches[-1]["loss"]) if matches else None,
                             statistics.median(updates) if updates else None,
                             statistics.median(waits) if waits else None, tuple(progress["resumed_from"]))
        record.write_text(json.dumps({"command": cmd, "inputs": inputs, "wall_s": result.wall_s,
                                      "final_loss": result.final_loss, "update_s": result.update_s,
                                      "data_s": result.data_s, "resumed_from": list(result.resumed_from)}, indent=2))
        under_way.unlink()
        return result


def input_digests(policy_args: list[str]) -> dict[str, str]:
    """Digests of the files a command reads by name: the settings of the presets it includes (`--policy=include
    <yaml>`, parsed: a comment edited is the same run) and the weights it starts from (`--policy.path=<dir>`). The
    same command over a preset with other settings or a retrained checkpoint is another run, not one to reuse or
    resume."""
    presets = [arg.split(" ", 1)[1] for arg in policy_args if arg.startswith("--policy=include ")]
    weights = [str(Path(arg.split("=", 1)[1]) / "model.safetensors") for arg in policy_args
               if arg.startswith("--policy.path=")]
    contents = {path: json.dumps(yaml.safe_load(Path(path).read_text()), sort_keys=True).encode() for path in presets}
    contents.update({path: Path(path).read_bytes() for path in weights})
    return {path: hashlib.sha1(content).hexdigest()[:12] for path, content in contents.items()}


def record(settings: dict, root: Path, workers: int = 1) -> tuple[Path, str | None]:
    """Scripted demonstrations (`lerobot-quest-generate` with `settings`, GenerateConfig's fields) at `root`, and
    what the expert achieved where it reports it (PushT, Kitchen, Ant); the same recording in a kept `--work-dir` is
    reused. A kept recording of other settings is refused, not recorded over: the runs beside it were trained on
    it, and a later call would reuse them as if trained on the new one. A setting one side leaves out is
    GenerateConfig's default (markers written before a field existed name only what they set). `workers`: the
    planning experts' processes (how it is recorded, not what)."""
    from lerobot_quest.data.expert import ExpertReport
    from lerobot_quest.data.generate import GenerateConfig, generate

    defaults = {f.name: f.default for f in dataclasses.fields(GenerateConfig) if f.default is not dataclasses.MISSING}
    marker = root.parent / f"{root.name}.recorded.json"
    with claimed(root):
        if root.is_dir() and marker.is_file():
            saved = json.loads(marker.read_text())
            kept, asked = {**defaults, **saved["settings"]}, {**defaults, **settings}
            if kept == asked:
                return root, saved.get("expert")
            differ = ", ".join(f"{key}={kept.get(key)!r} (asked: {asked.get(key)!r})"
                               for key in sorted(asked.keys() | kept.keys()) if kept.get(key) != asked.get(key))
            raise SystemExit(f"{root} was recorded with {differ}, and what {root.parent} keeps was made from it: "
                             f"give another --work-dir (or remove {root} to record again)")
        report, start = ExpertReport(), time.perf_counter()
        generate(GenerateConfig(**settings, root=root, repo_id=f"local/{root.name}", overwrite=True,
                                workers=workers), report)
        minutes = (time.perf_counter() - start) / 60
        took = (f"recorded in {minutes:.1f} min" if report.played == report.attempts else
                f"{report.played} of its attempts played in {minutes:.1f} min, the others kept from earlier calls")
        expert = f"{report}, {took}" if report.attempts else None
        marker.write_text(json.dumps({"settings": settings, "expert": expert}))
        return root, expert


def cached_json(path: Path, compute: Callable[[], dict]) -> dict:
    """`compute()`, kept as JSON at `path` (an evaluation beside its checkpoint): a kept `--work-dir` reuses it.
    The file is written whole or not at all, so an interrupted run never leaves a half-written result."""
    with claimed(path):
        if path.is_file():
            return json.loads(path.read_text())
        result = compute()
        write_whole(path, json.dumps(result, indent=2))
        return result


def write_whole(path: Path, text: str) -> None:
    """Write `path` so that it holds all of `text` or what it held before, whenever the process is killed."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(text)
    partial.replace(path)


@contextlib.contextmanager
def claimed(path: Path) -> Iterator[None]:
    """Hold `path` (a run, a recording, an evaluation) for this process: another benchmark process on the same
    `--work-dir` waits here until it is finished, then reuses it, instead of removing a run still being written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f".{path.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"    waiting for another process to finish {path}", flush=True)
            fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def digest(settings: dict) -> str:
    """A short name for a set of settings (the cache files of evaluations with many tasks)."""
    return hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]


def video_backend() -> str:
    """The decoder LeRobot picks for video datasets here (torchcodec needs the system's FFmpeg libraries)."""
    from lerobot.utils.import_utils import get_safe_default_video_backend

    return get_safe_default_video_backend()


def checkpoints(output_dir: Path) -> dict[int, Path]:
    """The saved checkpoints of a lerobot-train run, by step."""
    return {int(d.name): d / "pretrained_model" for d in sorted((output_dir / "checkpoints").iterdir())
            if d.name.isdigit()}


def save_freq(save_every: int, curve_every: int, steps_per_epoch: int) -> int | None:
    """lerobot-train's `--save_freq` for a benchmark mode's epochs: every `save_every` (0: every `curve_every`; both
    0: None, the last step only)."""
    return (save_every or curve_every) * steps_per_epoch or None


def curve_checkpoints(output_dir: Path, curve_steps: int, total: int | None = None) -> dict[int, Path]:
    """The checkpoints a success curve evaluates, by step: every `curve_steps`-th (0: none) and the last. A run saved
    more often (a benchmark's `--save-every`, so that a slow run stopped mid-way loses less) keeps the others only to
    resume from. With the run's `total` steps, a run under way (or cut short) gives the checkpoints saved so far: up
    to the one lerobot-train's `last` names (a later one may be half-written), the last only once it is `total`'s."""
    saved = checkpoints(output_dir)
    final = max(saved) if total is None else total
    if total is not None:
        done = int((output_dir / "checkpoints" / "last").resolve().name)
        saved = {step: path for step, path in saved.items() if step <= done}
    return {step: path for step, path in saved.items() if step == final or curve_steps and step % curve_steps == 0}


def dataset_info(root: Path) -> dict:
    """A LeRobotDataset's `meta/info.json` (its frame and episode counts), without loading the dataset."""
    return json.loads((root / "meta" / "info.json").read_text())


def dataset_frames(root: Path) -> int:
    return dataset_info(root)["total_frames"]


def steps_per_epoch(root: Path, batch_size: int) -> int:
    """Optimizer steps in which lerobot-train shows every frame of the dataset once on average."""
    return -(-dataset_frames(root) // batch_size)


def override_fields(policy_cfg, overrides: dict) -> None:
    """Set config fields as `--policy.<field>=...` would; a field the config has not is an error, not a new
    attribute that nothing reads."""
    fields = {f.name for f in dataclasses.fields(policy_cfg)}
    for field_name, value in overrides.items():
        if field_name not in fields:
            raise ValueError(f"{type(policy_cfg).__name__} has no field {field_name!r} (policy override)")
        setattr(policy_cfg, field_name, value)


def load_policy(checkpoint: Path):
    """A saved policy on the CPU in eval mode with its saved pre- and postprocessors, for scripts that call it on
    frames of their own."""
    import lerobot_policy_quest  # noqa: F401  (registers our policies, as LeRobot's plugin scan does)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.device = "cpu"
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config).eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config, pretrained_path=str(checkpoint), preprocessor_overrides={"device_processor": {"device": "cpu"}})
    return policy, preprocessor, postprocessor


def evaluate(policy_dir: Path, env_cfg, n_episodes: int, batch_size: int, seed: int,
             episode_data: bool = False, policy_overrides: dict | None = None) -> dict:
    """LeRobot's evaluation of a saved policy (as `lerobot-eval`, minus its 10 rendered videos).

    `policy_overrides` sets config fields as `lerobot-eval --policy.<field>=...` would (inference settings such
    as `n_action_steps`). Returns `eval_policy_all`'s metrics; with `episode_data` (single-task envs only)
    `eval_policy`'s, whose "episodes" entry holds every step's observations.
    """
    import lerobot_policy_quest  # noqa: F401  (registers our policies and envs, as LeRobot's plugin scan does)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.envs.utils import close_envs
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy, eval_policy_all
    from lerobot.utils.random_utils import set_seed

    set_seed(seed)
    policy_cfg = PreTrainedConfig.from_pretrained(policy_dir)
    policy_cfg.pretrained_path = policy_dir
    policy_cfg.device = "cpu"
    override_fields(policy_cfg, policy_overrides or {})
    envs = make_env(env_cfg, n_envs=batch_size, use_async_envs=False)
    policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy_cfg=policy_cfg, pretrained_path=policy_dir,
        preprocessor_overrides={"device_processor": {"device": "cpu"}})
    env_preprocessor, env_postprocessor = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
    processors = dict(env_preprocessor=env_preprocessor, env_postprocessor=env_postprocessor,
                      preprocessor=preprocessor, postprocessor=postprocessor)
    try:
        with torch.no_grad():
            if not episode_data:
                return eval_policy_all(envs=envs, policy=policy, n_episodes=n_episodes, start_seed=seed,
                                       **processors)
            (vec_env,) = [env for group in envs.values() for env in group.values()]
            return eval_policy(vec_env, policy, n_episodes=n_episodes, return_episode_data=True, start_seed=seed,
                               **processors)
    finally:
        close_envs(envs)


# select_action calls before the reset that starts the timing: one replanning call and one queued call.
SELECT_WARMUP_CALLS = 2


@dataclass
class Latency:
    """`select_action` timings; `queued_mean_ms` is the mean of the calls that only pop the action queue."""

    mean_ms: float
    p95_ms: float
    replan_mean_ms: float
    queued_mean_ms: float | None
    replans: int
    calls: int


def action_queue(policy) -> deque:
    """The queue `select_action` pops actions from: ours keep `_action_queue`, LeRobot's `_queues["action"]`."""
    return policy._action_queue if hasattr(policy, "_action_queue") else policy._queues["action"]


def time_select_action(policy, observations: list[dict[str, torch.Tensor]]) -> Latency:
    """Per-call `select_action` latency after `reset()`, split by whether the call replanned; under
    `torch.inference_mode()`, as lerobot-eval's rollout calls it."""
    policy.eval()
    policy.reset()
    with torch.inference_mode():
        for obs in observations[:SELECT_WARMUP_CALLS]:
            policy.select_action(dict(obs))
    policy.reset()
    all_ms, replan_ms, queued_ms = [], [], []
    for obs in observations:
        replanning = len(action_queue(policy)) == 0
        start = time.perf_counter()
        with torch.inference_mode():
            policy.select_action(dict(obs))
        elapsed = 1000 * (time.perf_counter() - start)
        all_ms.append(elapsed)
        (replan_ms if replanning else queued_ms).append(elapsed)
    p95 = statistics.quantiles(all_ms, n=20, method="inclusive")[-1] if len(all_ms) > 1 else all_ms[0]
    return Latency(statistics.mean(all_ms), p95, statistics.mean(replan_ms),
                   statistics.mean(queued_ms) if queued_ms else None, len(replan_ms), len(all_ms))


def code_version() -> str | None:
    """The checkout the benchmark runs from (`git describe --always --dirty`), None outside a git checkout: two runs
    of one command on other code need not agree bit for bit (float rounding over thousands of steps)."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).parent, check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def machine_info(**settings) -> dict[str, object]:
    return {
        "date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "code": code_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "nproc": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "lerobot": importlib.metadata.version("lerobot"),
        **settings,
    }


def mode_from_meta(mode_class: type, meta: dict):
    """The mode a results file was measured in: its meta's values of the mode's fields (defaults where it is older
    than a field)."""
    return mode_class(**{f.name: meta[f.name] for f in dataclasses.fields(mode_class) if f.name in meta})


def meta_reader(mode_class: type, **older: object) -> Callable[[dict, str], object]:
    """`value(meta, key)`: a results file's field, or its default where the file is older than the field (the mode's
    defaults, and `older`: fields outside the mode with the value that files before them used)."""
    defaults = {f.name: f.default for f in dataclasses.fields(mode_class) if f.default is not dataclasses.MISSING}
    defaults |= older

    def value(meta: dict, key: str):
        return meta.get(key, defaults.get(key))

    return value


def comparable_results(paths: list[Path], script: str, comparable: tuple[str, ...],
                       value: Callable[[dict, str], object]) -> list[dict]:
    """The results files of earlier calls of `script`, for `--combine`: refused, naming the file and the fields,
    unless every one agrees with the first on each `comparable` meta field (`value(meta, key)` reads a field,
    with its default where a file is older than it)."""
    loaded = []
    for path in paths:
        try:
            loaded.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as error:
            raise SystemExit(f"--combine: cannot read {path} as a {script} results file: {error}") from None
    first = loaded[0]["meta"]
    for path, payload in zip(paths, loaded):
        differ = [f"{key} {value(payload['meta'], key)!r} (not {value(first, key)!r})" for key in comparable
                  if value(payload["meta"], key) != value(first, key)]
        if differ:
            raise SystemExit(f"--combine: {path} was measured differently from {paths[0]}: {'; '.join(differ)}")
    return loaded


def combined_meta(paths: list[Path], loaded: list[dict], **fields: object) -> dict:
    """The meta of a `--combine` table: the first file's machine, the code version where every file shares one,
    `fields`, and `combined_from` naming the files."""
    codes = {payload["meta"].get("code") for payload in loaded}
    return {**loaded[0]["meta"], "code": codes.pop() if len(codes) == 1 else None, **fields,
            "combined_from": [str(p) for p in paths]}


def write_results(results_dir: Path, name: str, meta: dict, data: dict, markdown: str) -> None:
    """`<name>.json` (everything measured) and `<name>.md` (the tables) under `results_dir`."""
    results_dir.mkdir(parents=True, exist_ok=True)
    payload = {"meta": meta, **{k: asdict(v) if hasattr(v, "__dataclass_fields__") else v for k, v in data.items()}}
    (results_dir / f"{name}.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    (results_dir / f"{name}.md").write_text(markdown)
    print(markdown, flush=True)


def mean_sem(values: list[float]) -> tuple[float, float | None]:
    """The mean and its standard error (None from a single value)."""
    return statistics.mean(values), statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else None


def md_table(columns: list[str], rows: list[list[object]]) -> list[str]:
    def cell(value: object) -> str:
        if value is None:
            return "–"
        if isinstance(value, float):
            return f"{value:.1f}" if abs(value) >= 1 or value == 0 else f"{value:.3g}"
        return str(value)

    return ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|",
            *("| " + " | ".join(cell(v) for v in row) + " |" for row in rows)]


def meta_line(meta: dict) -> str:
    return (f"{meta['date_utc']} · {meta['platform']} · processor `{meta['processor']}` · nproc {meta['nproc']} · "
            f"torch {meta['torch']} ({meta['torch_threads']} threads) · lerobot {meta['lerobot']}"
            + (f" · code `{meta['code']}`" if meta.get("code") else ""))
