"""`vptwin report`: paper-style Markdown tables and PNG plots from a small metric DB."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import evaluator.eval as E
from evaluator.metrics import WeightsConfig
from evaluator.report import write_report
from recorder import EpisodeWriter
from replay.runner import ReplayConfig, replay_logs
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from tests.conftest import run_cli, write_episode

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _build_db(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    eps = [write_episode(tmp_path / f"{fam}{i}.mcap", n=12, seeds=3, family=fam, episode_id=f"{fam}{i}")
           for fam in ("grasp_cup", "open_close_drawer") for i in range(2)]
    replay_logs(ReplayConfig(logs=tuple(eps), predictor="copy-last", name="copy", out=tmp_path / "pred"),
                progress=False)
    for k in (1, 2, 3):  # sim-seed0 shown k rollouts, seed 0 always in the pool: a context-count ablation
        replay_logs(ReplayConfig(logs=tuple(eps), predictor="sim-seed0", name=f"sim-k{k}", model="sim", context_k=k,
                                 context_seeds=",".join(map(str, [0, 1, 2][:max(k, 1)])), out=tmp_path / "pred"),
                    progress=False)
    trials = tmp_path / "trials.mcap"
    with EpisodeWriter(trials, EpisodeMeta("trials", "grasp_cup")) as w:
        for i, (acc, ok) in enumerate([(True, True), (True, False), (False, False)]):
            w.add_message(topics.TRIAL_OUTCOME, i + 1, m.TrialOutcome(trial_id=str(i), planner="simpact",
                                                                       accepted=acc, executed_success=ok))
    db = tmp_path / "m.duckdb"
    E.evaluate([tmp_path / "pred", trials], E.EvalConfig(db=db, weights=WeightsConfig(), skip_unavailable=True,
                                                         size=0, progress=False))
    return db


def test_report_tables_and_plots(tmp_path: Path, monkeypatch) -> None:
    db = _build_db(tmp_path, monkeypatch)
    written = write_report(db, tmp_path / "report", baseline="copy", ours="sim")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| Model | n | MSE ↓ | LPIPS ↓ | FID ↓ | FVD ↓ | PSNR ↑ | SSIM ↑ | UIQI ↑ |" in text
    assert "| *no setting (2 families)* |" in text
    table1 = [line for line in text.splitlines() if line.startswith("| copy |") or line.startswith("| sim |")]
    assert len(table1) == 2
    assert table1[1].count("**") >= 2 or table1[0].count("**") >= 2  # the better mean is bold
    assert "Open and Close Drawer | 2 |" in text and " / " in text  # per-family Baseline / Ours cells
    assert "| Metric | k=1 | k=2 | k=3 |" in text
    assert "FID: missing pretrained weights" in text and "skipped / skipped" in text  # never as 0
    assert "| simpact | 1/3 | 0.50 | 1.00 | 0.67 |" in text
    pngs = [p for p in written if p.suffix == ".png"]
    assert {p.name for p in pngs} >= {"psnr_timeline.png", "psnr_vs_k.png", "strip_grasp_cup.png",
                                      "strip_open_close_drawer.png"}
    for png in pngs:
        data = png.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5_000


def test_report_numbers_follow_the_db(tmp_path: Path, monkeypatch) -> None:
    db = _build_db(tmp_path, monkeypatch)
    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    per_family = con.execute("""SELECT p.family, avg(e.psnr) FROM episode_metrics e JOIN predictions p
                                USING (pred_path, name) WHERE p.model = 'copy' AND e.horizon = 'full'
                                GROUP BY 1 ORDER BY 1""").fetchall()
    con.close()
    values = [v for _, v in per_family]
    write_report(db, tmp_path / "r", plots=False)
    row = next(line for line in (tmp_path / "r" / "report.md").read_text().splitlines() if line.startswith("| copy |"))
    expected = f"{np.mean(values):.2f} ± {np.std(values, ddof=1):.2f}"
    assert expected in row
    bad = run_cli("report", "--db", tmp_path / "missing.duckdb", "--out", tmp_path / "x")
    assert bad.returncode == 1 and "no such database" in bad.stderr and "Traceback" not in bad.stderr


def test_documented_queries_run(tmp_path: Path, monkeypatch) -> None:
    import re

    import duckdb

    db = _build_db(tmp_path, monkeypatch)
    doc = (Path(__file__).resolve().parents[1] / "docs" / "evaluation.md").read_text()
    queries = re.findall(r"```sql\n(.*?)```", doc, re.S)
    assert len(queries) == 3
    con = duckdb.connect(str(db), read_only=True)
    results = [con.execute(q).fetchall() for q in queries]
    con.close()
    assert all(results)
    assert {r[1] for r in results[0]} == {"copy", "sim"} and results[0][0][2] == 2
    assert {r[3] for r in results[2]} == {"skipped"}
