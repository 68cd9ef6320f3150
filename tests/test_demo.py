"""The README's main job: `vptwin demo --quick` (the bench's micro scale, plus planning trials and a Rerun
recording) runs every step, as a user types it, and writes the report; a second run redoes nothing."""

from __future__ import annotations

import pytest

from tests.conftest import run_cli


@pytest.mark.slow
def test_quick_demo_end_to_end(tmp_path):
    out = tmp_path / "demo"
    result = run_cli("demo", "--quick", "--out", out, timeout=1800)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for step in ("$ vptwin record", "$ vptwin rollouts", "$ vptwin failures", "$ vptwin train", "--stage 2",
                 "$ vptwin replay", "$ vptwin plan", "$ vptwin eval", "$ vptwin report", "$ vptwin view"):
        assert step in result.stdout, step
    report = (out / "report" / "report.md").read_text()
    for model in ("vptwin", "iws", "copy-last", "sim-seed0"):
        assert f"| {model} |" in report, model
    assert "Precision" in report  # the critic table from the planning trials
    assert "## Bench steps" in report and "## Goals" in report
    # every step, an empty one included, is stamped with the code that ran it and the report names it
    assert "unrecorded" not in report.split("## Bench steps")[1]
    assert (out / "bench.rrd").stat().st_size > 0
    # the training steps ran side by side (--jobs 2 by default), each logging its progress bar
    logs = {p.name: p.read_text() for p in (out / ".bench" / "logs").glob("train__*.log")}
    assert logs and all("stage " in text and "100%" in text for text in logs.values()), logs
    # and so did the planners, each writing its trial summary to its own log
    plans = {p.name: p.read_text() for p in (out / ".bench" / "logs").glob("plan__*.log")}
    assert len(plans) == 3 and all(f"{name.removesuffix('.log').split('__')[-1]} on " in text
                                   for name, text in plans.items()), plans
    assert run_cli("log", "validate", out / "real").returncode == 0
    again = run_cli("demo", "--quick", "--out", out, timeout=900)
    assert again.returncode == 0 and "(0 of" not in again.stdout
    assert again.stdout.count("   cached") + again.stdout.count("no episodes for this step") == \
        again.stdout.count("\n== [")
