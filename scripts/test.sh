#!/usr/bin/env bash
# Set up .venv with the test extras and run the test suite (real lerobot-train / lerobot-eval on MetaWorld).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh test
# One worker per core; a test file stays on one worker, so its module fixtures (a recorded dataset, a trained run)
# are built once. Most tests wait on a LeRobot CLI subprocess, so two files at a time keep both cores busy.
python -m pytest tests -n auto --dist loadfile --durations=15 "$@"
