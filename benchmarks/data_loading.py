"""Data loading against update time in `lerobot-train`, by how a converted LIBERO dataset stores its cameras.

LeRobot asks for an action chunk (QueST: 16-32 steps) with every sample. With the frames stored as PNG inside
the parquet rows, its query formats the whole row of every one of those steps, so each sample decodes both
cameras' PNGs once per step; stored as video, only the frames asked for are decoded (by torchcodec, which needs
the system's FFmpeg libraries, or PyAV). Each row loads the same converted files (recorded from LeRobot's
`libero` env: `lerobot_quest.envs.libero.record_release_file`, two 128x128 cameras) with a QueST preset's query
(one frame and its action chunk): the time one process takes per sample, then, training that preset at 2
workers, the medians of lerobot-train's logged `data_s` (waiting for a batch) and `updt_s`.

    .venv/bin/python benchmarks/data_loading.py     # quick: 2 tasks x 5 episodes x 100 steps, 20 / 60 updates
    .venv/bin/python benchmarks/data_loading.py --cpu-steps 200

Needs the [libero] extra and `lerobot-quest-libero-setup`. Writes benchmarks/results/data_loading.{md,json}.
"""

from __future__ import annotations

import random
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import draccus
import harness
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.utils.import_utils import get_safe_default_video_backend

import lerobot_quest  # noqa: F401  (registers the quest policy type the presets name)

SEED = 0
SUITE = "libero_spatial"
# The paper's LIBERO preset (slow updates on a CPU hide the loading) and the CPU preset (fast ones do not).
PRESETS = ("quest_libero.yaml", "quest_cpu.yaml")


@dataclass(frozen=True)
class Mode:
    tasks: int
    episodes: int  # per task
    episode_steps: int
    libero_steps: int  # updates of the quest_libero.yaml runs (several seconds each on a CPU)
    cpu_steps: int  # updates of the quest_cpu.yaml runs
    batch_size: int
    workers: int
    timed_samples: int  # samples loaded one by one in this process, per row


MODES = {"quick": Mode(tasks=2, episodes=5, episode_steps=100, libero_steps=20, cpu_steps=60, batch_size=32,
                       workers=2, timed_samples=96)}
# Run name -> (row name, dataset, video backend); dataset -> lerobot-quest-convert flags.
DATASETS = {"png": ["--video=false"], "video": []}
STORAGE = {
    "png": ("PNG in parquet rows", "png", None),
    "video_torchcodec": ("video, torchcodec", "video", "torchcodec"),
    "video_pyav": ("video, PyAV", "video", "pyav"),
}


def record(folder: Path, mode: Mode) -> Path:
    from lerobot_quest.envs.libero import record_release_file  # first: it names a missing libero extra

    from libero.libero import benchmark

    suite = benchmark.get_benchmark_dict()[SUITE]()
    for task_id in range(mode.tasks):
        path = folder / f"{suite.get_task(task_id).name}_demo.hdf5"
        if not path.is_file():  # a kept --work-dir reuses its recordings
            print(f"recording {path.name}", flush=True)
            record_release_file(path.with_suffix(".partial"), SUITE, task_id, mode.episodes, mode.episode_steps,
                                seed=SEED + task_id).rename(path)
    return folder


def convert(files: Path, root: Path, flags: list[str]) -> float:
    if root.exists():
        shutil.rmtree(root)
    start = time.perf_counter()
    subprocess.run([str(harness.BIN / "lerobot-quest-convert"), "libero", f"--input={files}", f"--root={root}",
                    f"--repo_id=local/{root.name}", *flags], check=True, env=harness.ENV, capture_output=True)
    return time.perf_counter() - start


def sample_ms(root: Path, backend: str | None, samples: int, policy: PreTrainedConfig) -> float:
    """Milliseconds per `dataset[i]` with the policy's query, over seeded random frames, after a warm-up pass over
    as many (the first reads of a freshly written dataset are several times slower)."""
    meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    dataset = LeRobotDataset(f"local/{root.name}", root=root, video_backend=backend,
                             delta_timestamps=resolve_delta_timestamps(policy, meta))
    warmup, indices = random.Random(SEED).sample(range(len(dataset)), samples), \
        random.Random(SEED + 1).sample(range(len(dataset)), samples)
    for index in warmup:
        dataset[index]
    start = time.perf_counter()
    for index in indices:
        dataset[index]
    return (time.perf_counter() - start) / samples * 1000


def folder_mb(root: Path) -> float:
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 2**20


def main() -> None:
    parser = harness.mode_parser(__doc__, MODES)
    parser.add_argument("--work-dir", type=Path, default=None, help="keep recordings and runs here")
    parser.add_argument("--files", type=Path, default=None,
                        help="a folder of LIBERO task files to convert instead of recording them")
    parser.add_argument("--presets", nargs="+", choices=PRESETS, default=list(PRESETS))
    args = parser.parse_args()
    mode = harness.resolve_mode(args, MODES)
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="data_loading_"))
    files = args.files or record(work / "files", mode)
    convert_s = {dataset: convert(files, work / f"libero_{dataset}", flags) for dataset, flags in DATASETS.items()}
    dataset_mb = {dataset: folder_mb(work / f"libero_{dataset}") for dataset in DATASETS}
    rows, data, unavailable = [], {}, []
    for preset in args.presets:
        steps = mode.libero_steps if preset == "quest_libero.yaml" else mode.cpu_steps
        preset_path = harness.CONFIGS / "policy" / preset
        query = draccus.parse(PreTrainedConfig, config_path=preset_path, args=[])
        policy = [f"--policy=include {preset_path}", f"--policy.tokenizer_steps={steps // 2}"]
        for slug, (name, dataset, backend) in STORAGE.items():
            root = work / f"libero_{dataset}"
            if backend == "torchcodec" and get_safe_default_video_backend() != "torchcodec":
                unavailable.append(name)
                continue
            load_ms = sample_ms(root, backend, mode.timed_samples, query)
            print(f"{preset}, {name}: {load_ms:.1f} ms per sample; training", flush=True)
            flags = [f"--dataset.video_backend={backend}"] if backend else []
            result = harness.train([*policy, *flags], root, work / f"run_{Path(preset).stem}_{slug}", steps,
                                   mode.batch_size, SEED, log_freq=min(5, steps), num_workers=mode.workers)
            data[f"{preset}, {name}"] = {"sample_ms": load_ms, "convert_s": convert_s[dataset],
                                         "dataset_mb": dataset_mb[dataset], "data_s": result.data_s,
                                         "update_s": result.update_s, "wall_s": result.wall_s}
            rows.append([preset, name, load_ms, load_ms * mode.batch_size / 1000, result.data_s, result.update_s,
                         dataset_mb[dataset], convert_s[dataset]])
    meta = harness.machine_info(mode=args.mode, **vars(mode), files=str(files), frames=harness.dataset_frames(root))
    skipped = f" Not run: {', '.join(sorted(set(unavailable)))} (torchcodec cannot load: install FFmpeg)." \
        if unavailable else ""
    source = f"--files {files}" if args.files else \
        f"{mode.tasks} tasks x {mode.episodes} episodes x {mode.episode_steps} steps recorded"
    markdown = "\n".join([
        "# Data loading: converted LIBERO (two 128x128 cameras), QueST", "",
        harness.meta_line(meta), "",
        f"{meta['frames']} frames ({source}). ms/sample: one process, {mode.timed_samples} random frames with the "
        f"preset's query (1 frame + its action chunk: 32 steps for quest_libero, 16 for quest_cpu); batch s = "
        f"{mode.batch_size} of them. data_s / updt_s: medians of lerobot-train's log (every 5 updates: "
        f"{mode.libero_steps} with quest_libero, {mode.cpu_steps} with quest_cpu; batch {mode.batch_size}, "
        f"{mode.workers} workers).{skipped}", "",
        *harness.md_table(["preset", "storage", "ms/sample", "batch s (1 process)", "data_s", "updt_s",
                           "dataset MB", "convert s"], rows), ""])
    harness.write_results(args.results_dir, "data_loading", meta, data, markdown)


if __name__ == "__main__":
    main()
