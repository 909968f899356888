"""The smallest smoke of each benchmark script, so the scripts keep working (their numbers are not tested)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_speed_benchmark_smoke(tmp_path):
    subprocess.run([sys.executable, str(BENCHMARKS / "speed.py"), "--policies", "quest", "--settings", "state",
                    "--warmup", "0", "--steps", "1", "--calls", "9", "--results-dir", str(tmp_path)],
                   check=True, capture_output=True, timeout=600)
    rows = json.loads((tmp_path / "speed.json").read_text())["rows"]
    assert len(rows) == 1 and (tmp_path / "speed.md").is_file()
