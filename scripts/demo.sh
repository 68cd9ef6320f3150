#!/usr/bin/env bash
# Set up (if needed) and run the end-to-end demo on the embedded defaults; results land in demo_out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
exec .venv/bin/vptwin demo --out "${1:-demo_out}"
