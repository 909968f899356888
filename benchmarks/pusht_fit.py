"""Fit against generalisation, open loop: a kept PushT run's training losses on its own demonstrations and on new
ones of the same expert.

From the camera, quest covers half of what it covers from the state closed loop, with the same training losses at
the same epochs (docs/benchmarks/pusht_image.md). Had it learned its training frames rather than the task, its losses on
demonstrations it has never seen would lie far above those on its own; if they are as low, what fails is closed loop
(errors that compound from states the demonstrations never reach), not what it predicts from a demonstration's
frames. For checkpoints (`--epochs`; the last by default) of `benchmarks/pusht.py --settings SETTING --peers PEER
--work-dir W`: the policy's own losses in eval mode (no augmentation, no dropout; the same preprocessing as
lerobot-train) on every frame of its first `--episodes` training demonstrations and of `--episodes` new ones (reset
seeds after the training ones' in the generator's range, recorded into W once with the training recording's
settings), per episode, and the gap between the two. Writes benchmarks/results/<name>.{md,json}.

    .venv/bin/python benchmarks/pusht_fit.py --work-dir W --setting image --epochs 10 20 35
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from torch.utils.data import DataLoader, Subset

import harness
import pusht

# The generator's seed for the new demonstrations: its reset seeds start at TRAIN_SEED_OFFSET + this, far past
# those of the training demonstrations (TRAIN_SEED_OFFSET + 0, 1, ...: a few hundred attempts at most).
HELDOUT_SEED = 10_000


def episode_losses(policy, preprocess, dataset: LeRobotDataset, episodes: int, batch_size: int
                   ) -> dict[str, list[float]]:
    """Each metric the policy's forward reports, averaged over the frames of each of the first `episodes`."""
    per_episode: dict[str, list[float]] = defaultdict(list)
    for episode in range(episodes):
        row = dataset.meta.episodes[episode]
        frames = range(int(row["dataset_from_index"]), int(row["dataset_to_index"]))
        sums: dict[str, float] = defaultdict(float)
        for batch in DataLoader(Subset(dataset, frames), batch_size=batch_size):
            n = len(batch["index"])
            _, metrics = policy.forward(preprocess(batch))
            for key, value in metrics.items():
                if key != "stage":
                    sums[key] += value * n
        for key, value in sums.items():
            per_episode[key].append(value / len(frames))
    return per_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work-dir", type=Path, required=True, help="a kept benchmarks/pusht.py work dir")
    parser.add_argument("--setting", choices=list(pusht.SETTINGS), default="image")
    parser.add_argument("--peer", default="quest", help="a two-stage peer of that setting (its losses are ours)")
    parser.add_argument("--epochs", nargs="+", type=float,
                        help="the run's checkpoints after these epochs (default: its last), to see the gap grow")
    parser.add_argument("--episodes", type=int, default=20, help="training and new demonstrations compared")
    parser.add_argument("--batch-size", type=int, default=64, help="the run's (sets its steps per epoch)")
    parser.add_argument("--results-dir", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--name", help="default: pusht_fit_<setting>_<peer>")
    args = parser.parse_args()
    run = pusht.run_dir(args.work_dir, args.setting, args.peer)
    trained_on = pusht.recording_dir(args.work_dir, args.setting)
    if not (run / "checkpoints" / "last").is_dir() or not trained_on.is_dir():
        parser.error(f"--work-dir: no {run.name} run with its {trained_on.name} recording in {args.work_dir} (run "
                     f"benchmarks/pusht.py --settings {args.setting} --peers {args.peer} --work-dir {args.work_dir})")
    saved = harness.checkpoints(run)
    spe = harness.steps_per_epoch(trained_on, args.batch_size)
    steps = [round(e * spe) for e in args.epochs] if args.epochs else [max(saved)]
    if missing := [s for s in steps if s not in saved]:
        parser.error(f"--epochs: no checkpoint at step(s) {missing} ({spe} steps an epoch); saved: {sorted(saved)}")
    if args.episodes > (kept := harness.dataset_info(trained_on)["total_episodes"]):
        parser.error(f"--episodes {args.episodes}: the run trained on {kept} demonstrations")
    config = PreTrainedConfig.from_pretrained(saved[steps[0]])
    if config.type not in ("quest", "quest_vqbet"):
        parser.error(f"--peer {args.peer}: a {config.type} run; this reads quest's and quest_vqbet's losses")
    setting = pusht.SETTINGS[args.setting]
    recording = json.loads((trained_on.parent / f"{trained_on.name}.recorded.json").read_text())["settings"]
    new, _ = harness.record({**recording, "episodes_per_task": args.episodes, "seed": HELDOUT_SEED},
                            args.work_dir / f"{trained_on.name}_new")
    datasets = {}
    for name, root in (("training demonstrations", trained_on), ("new demonstrations", new)):
        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
        datasets[name] = LeRobotDataset(f"local/{root.name}", root=root,
                                        delta_timestamps=resolve_delta_timestamps(config, meta))
    results, per_episode, rows = {}, {}, []
    for step in steps:
        epochs = round(step / spe, 2)
        policy, preprocess, _ = harness.load_policy(saved[step])
        for name, dataset in datasets.items():
            torch.manual_seed(0)  # the decoded losses sample codes from the prior
            with torch.no_grad():
                per_episode[f"{epochs} {name}"] = episode_losses(policy, preprocess, dataset, args.episodes,
                                                                 args.batch_size)
            results[f"{epochs} {name}"] = {k: harness.mean_sem(v) for k, v in per_episode[f"{epochs} {name}"].items()}
            print(f"... after {epochs} epochs, {name}: {results[f'{epochs} {name}']}", flush=True)
        own, other = results[f"{epochs} training demonstrations"], results[f"{epochs} new demonstrations"]
        rows += [[epochs, key, *(None if v is None else f"{v:.4f}"  # a single episode has no standard error
                                 for v in (*own[key], *other[key], other[key][0] - own[key][0]))] for key in own]
    meta = harness.machine_info(run=str(run), setting=args.setting, peer=args.peer, steps=steps,
                                episodes=args.episodes, heldout_seed=HELDOUT_SEED,
                                video_backend=harness.video_backend())
    name = args.name or f"pusht_fit_{args.setting}_{args.peer}"
    lines = [f"# PushT, {setting.title}: {args.peer}'s training losses on its own and on new demonstrations", "",
             harness.meta_line(meta), "",
             f"Checkpoints of `{run}` in eval mode; every frame of its first {args.episodes} training demonstrations "
             f"and of {args.episodes} new ones of the same expert (generator seed {HELDOUT_SEED}); ± is the standard "
             "error over the episodes.", "",
             *harness.md_table(["epochs", "metric", "training demos", "± s.e.", "new demos", "± s.e.",
                                "new - training"], rows)]
    harness.write_results(args.results_dir, name, meta, {"results": results, "per_episode": per_episode},
                          "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
