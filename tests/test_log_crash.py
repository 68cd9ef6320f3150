"""Crash safety with real child processes: SIGKILL then recover; SIGTERM finishes the file cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from replay import open_log
from replay.validate import validate
from tests.conftest import REPO, run_cli, synthetic_frame


def _start_child(tmp_path: Path) -> tuple[subprocess.Popen, Path, Path]:
    out, ready = tmp_path / "rec.mcap", tmp_path / "ready"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, str(REPO / "tests" / "writer_child.py"), str(out), str(ready)],
                             env=env, cwd=REPO)
    deadline = time.monotonic() + 120
    while not ready.exists():
        if child.poll() is not None or time.monotonic() > deadline:
            child.kill()
            pytest.fail(f"writer child did not start (exit {child.returncode})")
        time.sleep(0.05)
    return child, out, Path(str(out) + ".partial")


def test_sigkill_mid_write_then_recover(tmp_path):
    child, final, partial = _start_child(tmp_path)
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=30)
    assert not final.exists() and partial.exists()
    assert validate(partial)[0].message.startswith("truncated or unfinished MCAP")

    recovered = tmp_path / "recovered.mcap"
    result = run_cli("log", "recover", partial, recovered)
    assert result.returncode == 0, result.stderr
    kept = int(result.stdout.split("kept ")[1].split(" ")[0])
    assert kept >= 2 * 200 - 60  # at most the open chunk (and an incomplete last step) is lost
    assert validate(recovered) == []
    log = open_log(recovered)
    t, frames = log.frames()
    _, actions = log.actions()
    assert len(frames) == len(actions) == kept // 2
    for i in (0, len(frames) // 2, len(frames) - 1):  # content intact, in order
        assert np.array_equal(frames[i], synthetic_frame(i, 64)) and actions[i][0] == i
    assert "recovered" in log.meta.provenance


def test_sigterm_finishes_file(tmp_path):
    child, final, partial = _start_child(tmp_path)
    child.send_signal(signal.SIGTERM)
    child.wait(timeout=60)
    assert final.exists() and not partial.exists()
    assert validate(final) == []
    log = open_log(final)
    assert log.meta.provenance["interrupted"] == "SIGINT/SIGTERM"
    assert len(log.frames()[0]) >= 200
