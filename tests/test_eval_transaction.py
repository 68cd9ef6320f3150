"""`vptwin eval` writes one transaction per run and recomputes pooled rows whenever their members change."""

from __future__ import annotations

from pathlib import Path

import duckdb
import pytest

import evaluator.eval as E
from evaluator import schema as D
from evaluator import scoring
from evaluator.metrics import WeightsConfig
from replay.runner import ReplayConfig, replay_logs
from tests.conftest import write_episode
from vptwin_rt.errors import VPTwinError


@pytest.fixture
def weights(tmp_path: Path, monkeypatch) -> WeightsConfig:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    (tmp_path / "weights").mkdir()
    return WeightsConfig(weights_dir=tmp_path / "weights")


def _replay(tmp_path: Path, episode_id: str, **options) -> Path:
    ep = tmp_path / f"{episode_id}.mcap"
    if not ep.exists():
        write_episode(ep, n=10, episode_id=episode_id)
    config = ReplayConfig(logs=(ep,), predictor="copy-last", name="copy", out=tmp_path / "pred", overwrite=True,
                          **options)
    return replay_logs(config, progress=False)[0].out


def _dump(db: Path) -> dict[str, list[tuple]]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return {t: con.execute(f"SELECT * FROM {t} ORDER BY ALL").fetchall() for t in D.TABLES}
    finally:
        con.close()


def _evaluate(paths, tmp_path: Path, weights: WeightsConfig, **kw) -> E.EvalReport:
    return E.evaluate(paths, E.EvalConfig(db=tmp_path / "m.duckdb", weights=weights, skip_unavailable=True, size=0,
                                          progress=False, **kw))


def test_failure_while_pooling_leaves_the_database_as_it_was(tmp_path, weights, monkeypatch):
    a = _replay(tmp_path, "a")
    _evaluate([a], tmp_path, weights)
    before = _dump(tmp_path / "m.duckdb")
    b = _replay(tmp_path, "b")

    def broken(*args, **kwargs):
        raise VPTwinError("feature extraction failed")

    monkeypatch.setattr(scoring, "pooled_rows", broken)
    with pytest.raises(VPTwinError, match="feature extraction failed"):
        _evaluate([a, b], tmp_path, weights, force=True)  # rescoring a and scoring b, then pooling fails
    assert _dump(tmp_path / "m.duckdb") == before  # no per-stream rows of b, no eval_runs row, a untouched

    monkeypatch.undo()
    report = _evaluate([a, b], tmp_path, weights)  # the next run does the whole job, pooled group included
    assert len(report.scored) == 1 and report.pooled_groups == 1
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    assert con.execute("SELECT DISTINCT n_episodes FROM pooled_metrics").fetchall() == [(2,)]


def test_pooled_rows_follow_a_stream_that_changes_group(tmp_path, weights):
    a = _replay(tmp_path, "a")
    _evaluate([a], tmp_path, weights)
    a = _replay(tmp_path, "a", context_label="other")  # same log path, now in another pooled group
    _evaluate([a], tmp_path, weights)
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    labels = con.execute("SELECT DISTINCT context_label, n_episodes FROM pooled_metrics").fetchall()
    assert labels == [("other", 1)]  # the group it left has no stale rows


def test_stale_pooled_rows_are_recomputed(tmp_path, weights):
    """Pooled rows whose inputs no longer match their members (e.g. written by an older, two-transaction
    eval that failed in between) are recomputed by the next run even though no stream changed."""
    a, b = _replay(tmp_path, "a"), _replay(tmp_path, "b")
    _evaluate([a, b], tmp_path, weights)
    con = duckdb.connect(str(tmp_path / "m.duckdb"))
    con.execute("UPDATE pooled_metrics SET n_episodes = 1, inputs_sha256 = NULL")
    con.close()
    report = _evaluate([a, b], tmp_path, weights)
    assert not report.scored and report.pooled_groups == 1
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    assert con.execute("SELECT DISTINCT n_episodes FROM pooled_metrics").fetchall() == [(2,)]


def test_inserts_name_their_columns(tmp_path):
    con = duckdb.connect(str(tmp_path / "x.duckdb"))
    D.ensure_tables(con)
    D.insert(con, "critic_scores", tuple(reversed(D.CRITIC_COLUMNS)),
              [tuple(reversed(("p", "f", "s", 1, 1, 0, 0, 0, 1.0, 1.0, 1.0, 1.0, 1.0, 1)))])
    assert con.execute("SELECT planner, n_trials FROM critic_scores").fetchall() == [("p", 1)]
    with pytest.raises(ValueError):
        D.insert(con, "critic_scores", D.CRITIC_COLUMNS, [("p", "f")])
