#!/usr/bin/env bash
# Set up .venv with the test extras and run the test suite (real lerobot-train / lerobot-eval on MetaWorld).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh test
# One worker per core; a test file stays on one worker, so its module fixtures (a recorded dataset, a trained run)
# are built once. Most tests wait on a LeRobot CLI subprocess, so two files at a time keep both cores busy.
# Torch in each worker and subprocess then gets one thread, not one per core: two workers' threads on 2 cores
# oversubscribe them (3 CLI test files: 166 s with torch's default of 2 threads, 133 s with 1).
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
python -m pytest tests -n auto --dist loadfile --durations=15 "$@"
