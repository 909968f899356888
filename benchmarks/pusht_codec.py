"""Does the video codec change what a camera policy sees? quest's image PushT checkpoint on raw renders vs frames
decoded from the dataset's video.

Camera datasets are stored as video (LeRobot's `lerobot/pusht` too), so a policy trains on decoded frames and is
evaluated on the env's raw renders. For each of the first demonstrations, the env is reset to that demonstration's
seed (its first frame, before any action) and the prior's distribution over the first skill code is compared on
the raw render and on the decoded frame 0, beside the same distance between decoded frames 0 and 1 (0.1 s of
motion: how much a small real change of the scene moves it). Also the pixel differences. Reads a kept
`benchmarks/pusht.py --settings image --peers quest --work-dir W` run; writes
benchmarks/results/pusht_codec.{md,json}.

    .venv/bin/python benchmarks/pusht_codec.py --work-dir W
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_quest.data.pusht import TRAIN_SEED_OFFSET
from lerobot_quest.envs.pusht import PUSHT_TASK, make_pusht_env

import harness
import pusht


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work-dir", type=Path, required=True, help="a kept pusht.py work dir with image_quest")
    parser.add_argument("--episodes", type=int, default=40, help="demonstrations whose first frame is compared")
    parser.add_argument("--results-dir", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--name", default="pusht_codec")
    args = parser.parse_args()
    checkpoint = pusht.run_dir(args.work_dir, "image", "quest") / "checkpoints" / "last" / "pretrained_model"
    if not checkpoint.is_dir():
        parser.error(f"--work-dir: no {checkpoint} (run benchmarks/pusht.py --settings image --peers quest first)")
    policy, preprocess, _ = harness.load_policy(checkpoint)
    recording = pusht.recording_dir(args.work_dir, "image")
    dataset = LeRobotDataset(f"local/{recording.name}", root=recording)
    env = make_pusht_env(obs_type="pixels_agent_pos")
    episodes = min(args.episodes, dataset.meta.total_episodes)

    @torch.no_grad()
    def first_code(image: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        batch = preprocess({"observation.image": image[None], "observation.state": state[None], "task": [PUSHT_TASK]})
        batch = {k: v.unsqueeze(1) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}  # a time axis
        hidden = policy.prior.hidden(policy._context(batch), torch.zeros(1, 0, dtype=torch.long))
        return policy.prior.head(hidden)[0, 0].float().softmax(-1)

    def tv(p: torch.Tensor, q: torch.Tensor) -> float:
        return 0.5 * (p - q).abs().sum().item()

    codec, motion, pixel_mean, pixel_p99 = [], [], [], []
    for episode in range(episodes):
        start = int(dataset.meta.episodes[episode]["dataset_from_index"])
        first, second = dataset[start], dataset[start + 1]
        obs, _ = env.reset(seed=TRAIN_SEED_OFFSET + pusht.SEED + episode)  # the expert solved every reset (pusht.py)
        raw = torch.from_numpy(np.asarray(obs["pixels"])).permute(2, 0, 1).float() / 255
        diff = (raw - first["observation.image"]).abs() * 255
        pixel_mean.append(diff.mean().item())
        pixel_p99.append(diff.flatten().quantile(0.99).item())
        decoded = first_code(first["observation.image"], first["observation.state"])
        codec.append(tv(first_code(raw, first["observation.state"]), decoded))
        motion.append(tv(decoded, first_code(second["observation.image"], second["observation.state"])))
    rows = [["raw render vs decoded frame 0", *harness.mean_sem(codec)],
            ["decoded frame 0 vs decoded frame 1 (0.1 s of motion)", *harness.mean_sem(motion)]]
    meta = harness.machine_info(checkpoint=str(checkpoint), episodes=episodes, video_backend=harness.video_backend())
    lines = ["# PushT: raw renders vs video-decoded frames, through quest's camera policy", "",
             harness.meta_line(meta), "",
             f"First frames of {episodes} demonstrations (decoding: {meta['video_backend']}): |raw - decoded| "
             f"{statistics.mean(pixel_mean):.2f} / 255 on average, 99th percentile {statistics.mean(pixel_p99):.1f}"
             " / 255 (mean over frames).", "",
             *harness.md_table(["prior's first-code distribution", "total-variation distance", "± s.e."], rows)]
    harness.write_results(args.results_dir, args.name, meta,
                          {"codec_tv": codec, "motion_tv": motion, "pixel_mean": pixel_mean, "pixel_p99": pixel_p99},
                          "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
