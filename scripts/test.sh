#!/usr/bin/env bash
# Set up (if needed) and run the whole test suite, slow end-to-end tests included. With --fast first: the fast
# lane for developing, every test but those marked slow (the end-to-end runs: the bench, the demo, trials through
# the runtime nodes, the critic verb chain, the heavy verbs on damaged logs); CI runs everything.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
fast=()
if [ "${1:-}" = "--fast" ]; then
    shift
    fast=(-m "not slow")
fi
set +e
.venv/bin/python -m pytest "${fast[@]}" "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then  # pytest: no tests collected
    echo "no tests were collected"
    exit 1
fi
exit "$rc"
