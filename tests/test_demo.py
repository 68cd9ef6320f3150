"""The README's main job: `vptwin demo --quick` runs every step, as a user types it, and writes the report."""

from __future__ import annotations

import pytest

from tests.conftest import run_cli


@pytest.mark.slow
def test_quick_demo_end_to_end(tmp_path):
    out = tmp_path / "demo"
    result = run_cli("demo", "--quick", "--out", out, timeout=1800)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for step in ("$ vptwin record", "$ vptwin rollouts", "$ vptwin failures", "$ vptwin train --stage 2",
                 "$ vptwin replay", "$ vptwin plan", "$ vptwin eval", "$ vptwin report", "$ vptwin view"):
        assert step in result.stdout, step
    report = (out / "report" / "report.md").read_text()
    for model in ("vptwin", "iws", "copy-last", "sim-seed0"):
        assert model in report
    assert "Precision" in report or "precision" in report  # the critic table from the planning trials
    assert (out / "demo.rrd").stat().st_size > 0
    assert run_cli("log", "validate", out / "real").returncode == 0
