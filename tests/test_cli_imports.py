"""The CLI starts without the heavy libraries: each loads inside the verbs that use it (issue: a `vptwin log
info` should not pay for torch, zenoh, OpenCV, HDF5, Rerun, DuckDB, MuJoCo, PyAV or pyarrow)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import write_episode

HEAVY = ("torch", "zenoh", "cv2", "h5py", "rerun", "duckdb", "mujoco", "pinocchio", "pxr", "ray", "av", "pyarrow")
PROBE = """
import json, sys
from vptwin_rt.cli import main
heavy = json.loads(sys.argv[1])
try:
    code = main(sys.argv[2:])
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "loaded": [m for m in heavy if m in sys.modules]}))
"""


def _loaded(*argv: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(HEAVY), *argv], capture_output=True, text=True,
                         timeout=120, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["code"] in (0, None), out
    return result["loaded"]


def test_help_and_log_info_load_no_heavy_library(tmp_path):
    log = write_episode(tmp_path / "ep.mcap", n=3, seeds=0)
    assert _loaded("--help") == []
    assert _loaded("log", "info", str(log)) == []
