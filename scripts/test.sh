#!/usr/bin/env bash
# Set up .venv with the test extras and run the test suite (real lerobot-train / lerobot-eval on MetaWorld).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh test
python -m pytest tests "$@"
