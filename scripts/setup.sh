#!/usr/bin/env bash
# Create or refresh the project's virtual environment at .venv (idempotent; fast when nothing changed).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
stamp=.venv/.vptwin-setup
want="$(cat pyproject.toml constraints.txt | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    .venv/bin/pip install -q --upgrade pip
    # torch and torchvision first, pinned: pip takes the wheels already on this machine's disk.
    .venv/bin/pip install -q torch==2.14.1 torchvision==0.29.1
    # Everything else at the versions in constraints.txt (what the committed results were computed with); the
    # piper and realsense extras too, so the Piper driver's emulator tests and the RealSense software-device tests
    # run here and in CI rather than skip
    .venv/bin/pip install -q -c constraints.txt -e ".[dev,ray,piper,realsense]"
    # pyrealsense2 links libusb, a system library this script does not install (apt install libusb-1.0-0)
    if ! ldconfig -p 2>/dev/null | grep 'libusb-1\.0\.so\.0' >/dev/null; then
        echo "setup: libusb-1.0.so.0 is missing (apt install libusb-1.0-0): the RealSense tests will skip" >&2
    fi
    echo "$want" > "$stamp"
fi
