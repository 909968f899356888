"""The quickstart, measured: runs `scripts/quickstart.sh` as a user does (its defaults, torch's own thread count) and
writes `results/quickstart.{json,md}`: the success rate per task of its `lerobot-eval`, each stage's wall time (the
lines the script prints) and the peak resident memory of its processes.

    .venv/bin/python benchmarks/quickstart.py --work-dir W    # ~15 min on 2 idle cores, the venv set up

Time it on an otherwise idle machine: the wall times are the point (the issue's target: >= 75 % overall within
15 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import time
from pathlib import Path

import harness

from lerobot_quest.envs.common import episodes_per_task, success_per_task
from lerobot_quest.envs.metaworld import MetaWorldStateEnvConfig

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "quickstart.sh"
STAGE_LINE = re.compile(r"^quickstart: (?P<stage>\w+) took (?P<seconds>\d+) s$")
DEFAULT_LINE = re.compile(r"^(?P<name>[A-Z_]+)=\$\{(?P=name):-(?P<value>[^}]*)\}$", re.MULTILINE)
TARGET = {"success_pc": 75.0, "wall_min": 15.0}


def script_defaults(text: str) -> dict[str, str]:
    """The settings the script uses when the environment sets none (`TASKS=${TASKS:-...}` lines)."""
    return {m["name"]: m["value"] for m in DEFAULT_LINE.finditer(text)}


def stage_times(output: str) -> dict[str, int]:
    """Each stage's wall time in seconds, from the lines the script prints as a stage ends."""
    return {m["stage"]: int(m["seconds"]) for m in map(STAGE_LINE.match, output.splitlines()) if m}


def run_quickstart(out: Path) -> tuple[str, float, float]:
    """The script's output, its wall time (s) and the largest resident memory of any of its processes (GB)."""
    env = {key: value for key, value in os.environ.items() if key != "OMP_NUM_THREADS"}  # as a user runs it
    env["OUT"] = str(out)
    start = time.perf_counter()
    proc = subprocess.Popen(["bash", str(SCRIPT)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    lines = []
    for line in proc.stdout:
        print(line, end="", flush=True)
        lines.append(line)
    if proc.wait() != 0:
        raise SystemExit(f"{SCRIPT} failed (exit {proc.returncode}); its output is above")
    wall = time.perf_counter() - start
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # Linux: KiB, the largest single descendant
    return "".join(lines), wall, peak_kib * 1024 / 1e9


def markdown(meta: dict, result: dict) -> str:
    stages = result["stage_s"]
    lines = ["# Quickstart (MetaWorld, state inputs, QueST CPU preset)", "", harness.meta_line(meta), "",
             f"`scripts/quickstart.sh` with its defaults ({meta['settings']['EPISODES']} scripted-expert "
             f"demonstrations a task, {result['frames']:,} frames; {meta['settings']['TOKENIZER_STEPS']} tokenizer + "
             f"{int(meta['settings']['STEPS']) - int(meta['settings']['TOKENIZER_STEPS'])} prior steps at batch 32; "
             f"`lerobot-eval` on {meta['settings']['EVAL_EPISODES']} episodes a task), run by "
             "`benchmarks/quickstart.py`, the venv already set up.", ""]
    rows = [[f"success, {task}", f"{rate:.1f} % ({round(rate * n / 100)}/{n})"]
            for (task, rate), n in zip(result["success_pc"].items(), result["episodes"].values())]
    rows += [["success, overall", f"**{result['overall_pc']:.1f} %**"],
             ["wall time", f"{result['wall_s'] / 60:.1f} min (" + ", ".join(f"{k} {v / 60:.1f} min"
                                                                        for k, v in stages.items()) + ")"],
             ["peak resident memory of any process", f"{result['peak_rss_gb']:.2f} GB"],
             ["training throughput", f"{result['train_steps_per_s']:.1f} steps/s"]]
    met = result["overall_pc"] >= TARGET["success_pc"] and result["wall_s"] / 60 <= TARGET["wall_min"]
    return "\n".join([*lines, *harness.md_table(["measure", "value"], rows), "",
                      f"Target: >= {TARGET['success_pc']:.0f} % overall within {TARGET['wall_min']:.0f} minutes on "
                      f"{meta['nproc']} cores: {'met' if met else '**not met**'}.", ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work-dir", type=Path, required=True, help="the script's OUT: its data, run and evaluation")
    parser.add_argument("--results-dir", type=Path, default=harness.RESULTS_DIR)
    args = parser.parse_args()
    settings = {k: v for k, v in script_defaults(SCRIPT.read_text()).items() if k != "OUT"}  # OUT: --work-dir
    output, wall, peak_gb = run_quickstart(args.work_dir)
    info = json.loads((args.work_dir / "eval" / "eval_info.json").read_text())
    tasks = MetaWorldStateEnvConfig(task=settings["TASKS"]).tasks  # eval_info.json numbers them in this order
    stages = stage_times(output)
    result = {"success_pc": success_per_task(info, tasks),
              "episodes": episodes_per_task(info, tasks),
              "overall_pc": info["overall"]["pc_success"], "wall_s": wall, "stage_s": stages,
              "peak_rss_gb": peak_gb, "frames": harness.dataset_frames(args.work_dir / "data"),
              "train_steps_per_s": int(settings["STEPS"]) / stages["train"]}
    # torch_threads: the script's processes run with OMP_NUM_THREADS unset, as a user's do.
    meta = harness.machine_info(script="scripts/quickstart.sh", settings=settings, torch_threads="default")
    harness.write_results(args.results_dir, "quickstart", meta, {"result": result}, markdown(meta, result))


if __name__ == "__main__":
    main()
