"""`vptwin replay`, `vptwin eval`, `vptwin report`: predictors over logs, metrics into DuckDB, paper-style reports."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from vptwin_rt.cli import verb
from vptwin_rt.config.evaluate import EvalConfig, ReplayConfig, ReportConfig


@verb("replay", help="Run a predictor over episode logs; write each episode's predictions as a new log",
      config=ReplayConfig)
def replay(c: ReplayConfig) -> int:
    from replay.runner import replay_logs  # lazy: torch

    results = replay_logs(c, progress=not c.json)
    for r in results:
        if c.json:
            print(json.dumps(r.to_json()))
        elif r.status == "written":
            print(f"{r.out}: {r.n_frames} frames ({r.n_frames / max(r.seconds, 1e-9):.0f} frames/s)")
        else:
            print(f"{r.out or r.source}: {r.status} - {r.reason}")
    return 0


@verb("eval", help="Score predictions (pixel, LPIPS, FID, FVD) and planner critics into DuckDB tables",
      config=EvalConfig)
def eval_(c: EvalConfig) -> int:
    from evaluator import eval as scoring  # lazy: torch, duckdb
    from evaluator.metrics import WeightsConfig  # lazy: torch

    run = scoring.EvalConfig(
        db=Path(c.db), weights=WeightsConfig(weights_dir=Path(c.weights_dir) if c.weights_dir else None),
        skip_unavailable=c.skip_unavailable, fid_fvd=not c.no_fid_fvd, size=c.size, force=c.force,
        cache_dir=Path(c.cache) if c.cache else None, progress=not c.json, ray=c.ray, device=c.device,
    )
    report = scoring.evaluate(c.logs, run)
    print(json.dumps(report.to_json(), indent=2) if c.json else report.summary_line())
    return 0


@verb("report", help="Write Markdown tables laid out like the paper's and PNG plots from the metric tables",
      config=ReportConfig)
def report(c: ReportConfig) -> int:
    from evaluator.report import write_report  # lazy: duckdb
    from evaluator.shards import assemble, read_shard  # lazy: duckdb

    options = {"baseline": c.baseline, "ours": c.ours, "plots": not c.no_plots}
    if c.shards:
        shards = [read_shard(p) for p in c.shards]
        with tempfile.TemporaryDirectory(prefix="vptwin-shards-") as tmp:
            db = Path(tmp) / "shards.duckdb"
            assemble(shards, db)
            written = write_report(db, Path(c.out), shards=shards, **options)
    else:
        written = write_report(Path(c.db), Path(c.out), steps=Path(c.steps) if c.steps else None, **options)
    for path in written:
        print(path)
    return 0
