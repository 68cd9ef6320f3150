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
    assert "| Model | n | MSE ↓ | LPIPS ↓ | FID ↓ | FVD ↓ | PSNR ↑ | PSNR(MSE) ↑ | SSIM ↑ | UIQI ↑ | capped |" in text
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


def test_psnr_from_episode_mse_and_capped_frames_beside_the_per_frame_mean(tmp_path: Path) -> None:
    """A near-static episode (three identical frames, PSNR at the 100 dB cap, beside one poor frame) lifts the
    per-frame mean far above its pixel error: the main tables give PSNR from the episode's mean MSE and the
    capped-frame count next to it (computed here from the frame MSEs with numpy)."""
    import duckdb

    from evaluator import paper_tables as T
    from evaluator import schema as S
    from evaluator.metrics.pixel import psnr_from_mse

    frames = {"static": np.array([0.0, 0.0, 0.0, 0.01]), "moving": np.array([0.002, 0.004, 0.003, 0.005])}
    con = duckdb.connect(str(tmp_path / "m.duckdb"))
    S.ensure_tables(con)
    for model in ("copy", "sim"):
        for episode, mses in frames.items():
            mses = mses if model == "copy" else mses + 0.001
            pred = f"{model}-{episode}.mcap"
            row = dict.fromkeys(S.PREDICTION_COLUMNS) | {
                "pred_path": pred, "name": model, "model": model, "episode_id": episode, "family": "grasp_cup",
                "setting": "measured-catalog", "split": "test", "outcome": "success", "start_mode": "first",
                "context_k": 0, "context_label": "", "eval_seed": 0}
            S.insert(con, "predictions", S.PREDICTION_COLUMNS, [tuple(row[c] for c in S.PREDICTION_COLUMNS)])
            psnr = psnr_from_mse(mses)
            S.insert(con, "episode_metrics", S.EPISODE_COLUMNS, [(
                pred, model, "full", episode, "grasp_cup", "measured-catalog", model, 0, "first", 0, "", len(mses),
                0, float(mses.mean()), float(psnr.mean()), 0.9, 0.5, None, int((mses == 0).sum()))])
    scores = T.family_scores(con, T.MAIN)
    table = "\n".join(T.per_family_table(scores, ["copy", "sim"]))
    con.close()
    assert "PSNR(MSE) ↑" in table and "| capped |" in table.splitlines()[0] + " |"
    for model, shift in (("copy", 0.0), ("sim", 0.001)):
        per_frame = np.mean([psnr_from_mse(v + shift).mean() for v in frames.values()])
        from_mse = np.mean([10 * np.log10(1 / (v + shift).mean()) for v in frames.values()])
        cell = scores.scores["measured-catalog"][model]["grasp_cup"]
        assert abs(cell["psnr"].mean - per_frame) < 1e-9 and abs(cell["psnr_mse"].mean - from_mse) < 1e-9
        if model == "copy":
            assert from_mse < per_frame - 10  # the cap inflates the per-frame mean by tens of dB here
    assert table.splitlines()[-1].endswith("| 3 / 0 |")  # three identical frames for copy, none for sim
