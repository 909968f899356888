"""Success rate per task of a `lerobot-eval` run on `--env.type=metaworld_state`, by task name (LeRobot's
eval_info.json numbers the tasks in the order of `--env.task`):

    python scripts/eval_summary.py outputs/eval/eval_info.json button-press-v3,reach-v3
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lerobot_quest.envs.common import episodes_per_task, success_per_task
from lerobot_quest.envs.metaworld import MetaWorldStateEnvConfig


def main(eval_info: Path, env_task: str) -> None:
    info = json.loads(Path(eval_info).read_text())
    tasks = MetaWorldStateEnvConfig(task=env_task).tasks  # the env's own parsing of --env.task
    episodes = episodes_per_task(info, tasks)
    print("\nQueST on MetaWorld (state), success rate per task:")
    for task, rate in success_per_task(info, tasks).items():
        print(f"  {task}: {rate:5.1f} % of {episodes[task]} episodes")
    print(f"  overall: {info['overall']['pc_success']:.1f} %")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(Path(sys.argv[1]), sys.argv[2])
