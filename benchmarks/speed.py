"""CPU speed benchmark: training-step time and `select_action` latency of quest, quest_vqbet, vqbet, diffusion.

Every policy runs at its default (paper) sizes (quest_cpu: QueST's CPU preset) on the same seeded synthetic
data: one base tensor per feature holds a few observation frames and a long action sequence per sample, and
each policy's batch takes the frames its config's `observation_delta_indices` / `action_delta_indices` ask
for. A training step is what `lerobot-train` does (forward, backward, gradient clipping, the policy's preset
optimizer step, `update()`), at batch 64; its time is the median over the timed steps after warm-up.
`select_action` runs in eval mode at batch 1 on single-step observations under `torch.inference_mode()` (as
`lerobot-eval` feeds them), right after `policy.reset()`; calls that find the action queue empty (the
replanning calls) are also reported apart.

    .venv/bin/python benchmarks/speed.py                  # quick mode (default)
    .venv/bin/python benchmarks/speed.py --full --policies quest vqbet
    .venv/bin/python benchmarks/speed.py --full --policies quest_vqbet vqbet --settings image

Writes benchmarks/results/speed.md, speed.json and, when matplotlib is installed, speed.png.
"""

from __future__ import annotations

import functools
import importlib.util
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
import harness
import torch
import yaml
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.vqbet.configuration_vqbet import VQBeTConfig
from lerobot.policies.vqbet.modeling_vqbet import VQBeTPolicy
from torch import Tensor

from lerobot_quest.extras import pyplot
from lerobot_quest.policies.quest.configuration_quest import QuestConfig
from lerobot_quest.policies.quest.modeling_quest import QuestPolicy
from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig
from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy
from lerobot_quest.tokenizers import FSQTokenizerConfig

SEED = 0
BATCH_SIZE = 64
# Frames generated per training sample: observations at deltas -(OBS_FRAMES - 1)..0, actions from the same
# first delta on. Enough for every policy's defaults (vqbet: 5 observations, diffusion: 64 actions from -1).
OBS_FRAMES = 8
ACTION_FRAMES = 72
FIRST_DELTA = -(OBS_FRAMES - 1)

ACTION = "action"
STATE = "observation.state"
ENV_STATE = "observation.environment_state"


@dataclass(frozen=True)
class Mode:
    # Untimed training steps before each stage's timing, timed steps per stage, timed select_action calls.
    warmup: int
    steps: int
    calls: int


MODES = {"quick": Mode(warmup=3, steps=5, calls=64), "full": Mode(warmup=10, steps=30, calls=256)}


@dataclass(frozen=True)
class Setting:
    """An input/output layout; `train=False` settings only time `select_action`."""

    name: str
    inputs: dict[str, PolicyFeature]
    action_dim: int
    train: bool = True


def _visual(size: int) -> PolicyFeature:
    return PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))


SETTINGS = {
    "state": Setting("state", {STATE: PolicyFeature(type=FeatureType.STATE, shape=(4,)),
                               ENV_STATE: PolicyFeature(type=FeatureType.ENV, shape=(39,))}, action_dim=4),
    "image": Setting("image", {"observation.image": _visual(96),
                               STATE: PolicyFeature(type=FeatureType.STATE, shape=(2,))}, action_dim=2),
    "2 cams 128": Setting("2 cams 128", {"observation.images.agentview": _visual(128),
                                         "observation.images.wrist": _visual(128),
                                         STATE: PolicyFeature(type=FeatureType.STATE, shape=(8,))},
                          action_dim=7, train=False),
}


# ---- policies --------------------------------------------------------------------------------------------


def _quest(setting: Setting) -> PreTrainedPolicy:
    return QuestPolicy(_with_features(QuestConfig(task_encoder="none", device="cpu"), setting), dataset_meta=None)


def _quest_block_causal(setting: Setting) -> PreTrainedPolicy:
    """quest whose decoded actions attend only to the codes of their own and earlier blocks: replanning after
    8 of 32 actions then samples 2 of the 8 codes."""
    config = QuestConfig(task_encoder="none", device="cpu",
                         tokenizer=FSQTokenizerConfig(decoder_cross_attention="block_causal"))
    return QuestPolicy(_with_features(config, setting), dataset_meta=None)


def _quest_cpu(setting: Setting, offset_head: bool = False) -> PreTrainedPolicy:
    """quest with the CPU preset `configs/policy/quest_cpu.yaml` (not paper sizes), or that preset with the offset
    head (whose replanning samples every code of the chunk, not only those of the executed actions)."""
    raw = yaml.safe_load((harness.CONFIGS / "policy" / "quest_cpu.yaml").read_text())
    config = draccus.decode(PreTrainedConfig, {**raw, "offset_head": offset_head})
    config.task_encoder = "none"
    return QuestPolicy(_with_features(config, setting), dataset_meta=None)


def _quest_vqbet(setting: Setting) -> PreTrainedPolicy:
    return QuestVQBeTPolicy(_with_features(QuestVQBeTConfig(device="cpu"), setting), dataset_meta=None)


def _vqbet(setting: Setting) -> PreTrainedPolicy:
    config = VQBeTConfig(pretrained_backbone_weights=None, use_group_norm=True, device="cpu")
    return VQBeTPolicy(_with_features(config, setting))


def _diffusion(setting: Setting) -> PreTrainedPolicy:
    config = DiffusionConfig(pretrained_backbone_weights=None, use_group_norm=True, device="cpu")
    return DiffusionPolicy(_with_features(config, setting))


def _with_features(config: PreTrainedConfig, setting: Setting) -> PreTrainedConfig:
    config.input_features = dict(setting.inputs)
    config.output_features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(setting.action_dim,))}
    return config


def _quest_stage2(policy: QuestPolicy) -> None:
    policy.training_step.fill_(policy.config.tokenizer_steps)


def _vqbet_stage2(policy: VQBeTPolicy) -> None:
    """Freeze the residual VQ as `VQBeTHead.discretize` does once its training steps are done."""
    vqvae = policy.vqbet.action_head.vqvae_model
    vqvae.discretized.fill_(True)
    vqvae.vq_layer.freeze_codebook.fill_(True)
    vqvae.eval()
    for param in vqvae.vq_layer.parameters():
        param.requires_grad = False


def _vqbet_unsupported(setting: Setting) -> str | None:
    cameras = sum(f.type is FeatureType.VISUAL for f in setting.inputs.values())
    if cameras != 1 or STATE not in setting.inputs:
        return "n/a: vqbet needs exactly one camera + observation.state"
    return None


def _diffusion_unsupported(setting: Setting) -> str | None:
    if importlib.util.find_spec("diffusers") is None:
        return "skipped: diffusers is not installed (pip install 'lerobot[diffusion]')"
    return None


@dataclass(frozen=True)
class PolicySpec:
    """How to build, stage and query one policy type."""

    make: Callable[[Setting], PreTrainedPolicy]
    # Switches a fresh policy to its second training stage; None for single-stage policies.
    enter_stage2: Callable[[PreTrainedPolicy], None] | None
    settings: tuple[str, ...]
    unsupported: Callable[[Setting], str | None] = lambda setting: None


POLICIES = {
    "quest": PolicySpec(_quest, _quest_stage2, ("state", "image", "2 cams 128")),
    "quest_block_causal": PolicySpec(_quest_block_causal, _quest_stage2, ("state", "image", "2 cams 128")),
    "quest_cpu": PolicySpec(_quest_cpu, _quest_stage2, ("state", "image", "2 cams 128")),
    "quest_cpu_offset": PolicySpec(functools.partial(_quest_cpu, offset_head=True), _quest_stage2,
                                   ("state", "image", "2 cams 128")),
    "quest_vqbet": PolicySpec(_quest_vqbet, _quest_stage2, ("state", "image", "2 cams 128")),
    "vqbet": PolicySpec(_vqbet, _vqbet_stage2, ("state", "image"), _vqbet_unsupported),
    "diffusion": PolicySpec(_diffusion, None, ("state", "image"), _diffusion_unsupported),
}


# ---- synthetic data --------------------------------------------------------------------------------------


def _random_frames(shape: tuple[int, ...], feature: PolicyFeature, generator: torch.Generator) -> Tensor:
    """Images uniform in [0, 1]; state and actions uniform in [-1, 1] (already min-max normalised)."""
    values = torch.rand(*shape, *feature.shape, generator=generator)
    return values if feature.type is FeatureType.VISUAL else values * 2 - 1


def base_frames(setting: Setting) -> dict[str, Tensor]:
    """Seeded frames (BATCH_SIZE, n_frames, ...) per feature, shared by every policy in the setting."""
    generator = torch.Generator().manual_seed(SEED)
    frames = {key: _random_frames((BATCH_SIZE, OBS_FRAMES), feature, generator)
              for key, feature in setting.inputs.items()}
    action = PolicyFeature(type=FeatureType.ACTION, shape=(setting.action_dim,))
    frames[ACTION] = _random_frames((BATCH_SIZE, ACTION_FRAMES), action, generator)
    return frames


def training_batch(frames: dict[str, Tensor], config: PreTrainedConfig) -> dict[str, Tensor]:
    """The frames at the config's delta indices, with all-False `<key>_is_pad` masks for each time axis."""
    batch = {}
    for key, values in frames.items():
        deltas = config.action_delta_indices if key == ACTION else config.observation_delta_indices
        if deltas is None:
            batch[key] = values[:, -FIRST_DELTA]
            continue
        batch[key] = values[:, torch.tensor(deltas) - FIRST_DELTA]
        batch[f"{key}_is_pad"] = torch.zeros(BATCH_SIZE, len(deltas), dtype=torch.bool)
    return batch


def rollout_observations(setting: Setting, calls: int) -> list[dict[str, Tensor]]:
    """Seeded single-step observations at batch 1, without time axis, one per `select_action` call."""
    generator = torch.Generator().manual_seed(SEED + 1)
    return [{key: _random_frames((1,), feature, generator) for key, feature in setting.inputs.items()}
            for _ in range(calls)]


# ---- timing ----------------------------------------------------------------------------------------------


def time_training(policy: PreTrainedPolicy, optimizer: torch.optim.Optimizer, grad_clip_norm: float,
                  batch: dict[str, Tensor], warmup: int, steps: int) -> float:
    """Median wall time (ms) of one `lerobot-train` update step over `steps` steps after `warmup`."""
    times = []
    for step in range(warmup + steps):
        start = time.perf_counter()
        policy.train()
        loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), grad_clip_norm if grad_clip_norm > 0 else float("inf"))
        optimizer.step()
        optimizer.zero_grad()
        if hasattr(policy, "update"):
            policy.update()
        loss.item()
        if step >= warmup:
            times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


# ---- benchmark -------------------------------------------------------------------------------------------


@dataclass
class Row:
    """One policy on one setting; None where a measurement does not apply."""

    policy: str
    setting: str
    params_m: float | None = None
    stage1_ms: float | None = None
    stage2_ms: float | None = None
    latency: harness.Latency | None = None
    notes: list[str] = field(default_factory=list)


def benchmark(name: str, spec: PolicySpec, setting: Setting, frames: dict[str, Tensor] | None,
              warmup: int, steps: int, calls: int) -> Row:
    """Build one policy on one setting and time its training stages and `select_action`."""
    row = Row(name, setting.name)
    reason = spec.unsupported(setting)
    if reason is not None:
        row.notes.append(reason)
        return row
    torch.manual_seed(SEED)
    policy = spec.make(setting)
    row.params_m = sum(p.numel() for p in policy.parameters()) / 1e6
    if frames is not None:
        batch = training_batch(frames, policy.config)
        preset = policy.config.get_optimizer_preset()
        optimizer = preset.build(policy.get_optim_params())
        stage_ms = time_training(policy, optimizer, preset.grad_clip_norm, batch, warmup, steps)
        if spec.enter_stage2 is None:
            row.stage2_ms = stage_ms
            row.notes.append("single stage (reported as stage 2)")
        else:
            row.stage1_ms = stage_ms
            spec.enter_stage2(policy)
            row.stage2_ms = time_training(policy, optimizer, preset.grad_clip_norm, batch, warmup, steps)
    else:
        row.notes.append("select_action only")
        if spec.enter_stage2 is not None:
            spec.enter_stage2(policy)  # a deployed policy has its tokenizer trained
    torch.manual_seed(SEED)
    row.latency = harness.time_select_action(policy, rollout_observations(setting, calls))
    return row


# ---- reporting -------------------------------------------------------------------------------------------


def _fmt(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.2f}" if value < 10 else f"{value:.1f}"


def markdown(meta: dict[str, object], rows: list[Row]) -> str:
    header = [
        "# Speed benchmark (CPU)",
        "",
        harness.meta_line(meta),
        "",
        f"Mode `{meta['mode']}`, seed {meta['seed']}, default (paper) sizes; vqbet and diffusion use a ResNet-18 "
        "from scratch with GroupNorm. Training step = forward + backward + grad clip + the policy's preset "
        "optimizer step (quest, quest_vqbet: AdamW; vqbet and diffusion: Adam) at batch "
        f"{meta['batch_size']}, median of {meta['train_timed_steps']} steps after "
        f"{meta['train_warmup_steps']} warm-up. Stage 1 trains the action tokenizer (quest: FSQ autoencoder, "
        "quest_vqbet and vqbet: residual VQ-VAE), stage 2 the policy (quest: GPT prior, quest_vqbet and vqbet: GPT + "
        "heads; quest_vqbet replans every step and so every call is a replanning call). quest_block_causal: quest "
        "with `--policy.tokenizer.decoder_cross_attention=block_causal`, whose replanning samples only the 2 codes "
        "the 8 executed actions depend on (quest: all 8). quest_cpu: the CPU preset `configs/policy/quest_cpu.yaml` "
        "(3x128 prior, 64-wide block-causal FSQ, chunk 16: replanning samples the 2 codes of the 4 executed actions), "
        "not paper sizes; quest_cpu_offset: the same with `--policy.offset_head=true` (all 8 codes each replan). "
        "select_action: "
        f"batch 1, {meta['select_action_calls']} calls after `reset()`; replanning calls are those that find "
        "the action queue empty.",
        "",
    ]
    columns = ["policy", "setting", "params (M)", "stage-1 step (ms)", "stage-2 step (ms)",
               "select_action mean (ms)", "p95 (ms)", "replan mean (ms)", "non-replan mean (ms)", "replans",
               "notes"]
    cells = []
    for row in rows:
        lat = row.latency
        cells.append([row.policy, row.setting, _fmt(row.params_m), _fmt(row.stage1_ms), _fmt(row.stage2_ms),
                      _fmt(lat and lat.mean_ms), _fmt(lat and lat.p95_ms), _fmt(lat and lat.replan_mean_ms),
                      _fmt(lat and lat.queued_mean_ms), f"{lat.replans}/{lat.calls}" if lat else "–",
                      "; ".join(row.notes)])
    return "\n".join(header + harness.md_table(columns, cells)) + "\n"


def plot(rows: list[Row], path: Path) -> None:
    """Bar charts of training-step times and select_action latencies (log scale)."""
    plt = pyplot("the benchmark's plots")

    fig, (train_ax, select_ax) = plt.subplots(1, 2, figsize=(13, 4.5))
    trained = [r for r in rows if r.stage2_ms is not None]
    _bars(train_ax, [f"{r.policy}\n{r.setting}" for r in trained],
          {"stage 1": [r.stage1_ms for r in trained], "stage 2": [r.stage2_ms for r in trained]})
    train_ax.set_title(f"training step, batch {BATCH_SIZE}")
    timed = [r for r in rows if r.latency is not None]
    _bars(select_ax, [f"{r.policy}\n{r.setting}" for r in timed],
          {"mean": [r.latency.mean_ms for r in timed], "replan": [r.latency.replan_mean_ms for r in timed],
           "non-replan": [r.latency.queued_mean_ms for r in timed]})
    select_ax.set_title("select_action, batch 1")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _bars(ax, labels: list[str], series: dict[str, list[float | None]]) -> None:
    width = 0.8 / len(series)
    for i, (name, values) in enumerate(series.items()):
        positions = [x + (i - (len(series) - 1) / 2) * width for x in range(len(labels))]
        ax.bar(positions, [float("nan") if v is None else v for v in values], width, label=name)
    ax.set_xticks(range(len(labels)), labels, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("ms")
    ax.legend()


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--policies", nargs="+", choices=list(POLICIES), default=list(POLICIES))
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    parser.add_argument("--threads", type=int, help="torch.set_num_threads (default: torch's own choice)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    mode = harness.resolve_mode(args, MODES)
    meta = harness.machine_info(mode=args.mode, seed=SEED, batch_size=BATCH_SIZE, train_warmup_steps=mode.warmup,
                                train_timed_steps=mode.steps, select_action_calls=mode.calls)
    print(" · ".join(f"{k}={v}" for k, v in meta.items()), flush=True)

    rows = []
    for setting_name in args.settings:
        setting = SETTINGS[setting_name]
        frames = base_frames(setting) if setting.train else None
        for name in args.policies:
            spec = POLICIES[name]
            if setting_name not in spec.settings:
                continue
            print(f"... {name} / {setting_name}", flush=True)
            rows.append(benchmark(name, spec, setting, frames, mode.warmup, mode.steps, mode.calls))

    out = args.results_dir
    harness.write_results(out, "speed", meta, {"rows": [asdict(row) for row in rows]}, markdown(meta, rows))
    if importlib.util.find_spec("matplotlib") is None:
        print(f"note: matplotlib is not installed, skipping {out}/speed.png")
    else:
        plot(rows, out / "speed.png")
    print(f"wrote {out}/speed.md and speed.json")


if __name__ == "__main__":
    main()
