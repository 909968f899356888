#!/usr/bin/env bash
# Create .venv with Python 3.12 (selected by .python-version) and install this package with the given extras.
#   source scripts/setup.sh metaworld,test
set -euo pipefail
extras=${1:-metaworld}
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# FFmpeg's libraries let torchcodec decode the datasets' videos; without them every LeRobot command prints
# torchcodec's load errors and falls back to the slower PyAV (same frames). Installed where we may (root + apt).
if ! ldconfig -p 2> /dev/null | grep libavcodec > /dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
    (apt-get update -qq && apt-get install -y -qq ffmpeg > /dev/null) || echo "setup: ffmpeg not installed: PyAV decodes videos"
  else
    echo "setup: no FFmpeg libraries: install ffmpeg (e.g. sudo apt-get install ffmpeg) for torchcodec, else PyAV decodes videos"
  fi
fi
if [ ! -x .venv/bin/python ]; then
  python3 -c 'import sys; assert sys.version_info[:2] >= (3, 12), f"need Python 3.12, found {sys.version}"'
  python3 -m venv .venv
fi
# Without .venv/bin on PATH: [libero] builds egl_probe with `cmake` from PATH, and the venv's cmake wheel cannot
# run inside pip's isolated build ("No module named 'cmake'"), so the system's cmake must be the one found.
pip_path=$(printf '%s' "$PATH" | tr ':' '\n' | grep -vxF "$PWD/.venv/bin" | paste -sd: -)
PATH="$pip_path" .venv/bin/pip install --quiet --upgrade pip
PATH="$pip_path" .venv/bin/pip install --quiet -e ".[${extras}]"
export PATH="$PWD/.venv/bin:$PATH"
export HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1} MUJOCO_GL=${MUJOCO_GL:-egl}
