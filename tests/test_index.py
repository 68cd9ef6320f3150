"""`vptwin index` / `vptwin sql`: tables match the logs, refresh is idempotent and incremental, bad files
are reported without stopping the rest, and the CLI behaves as a user expects."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from evaluator.index import index_logs
from evaluator.sql import QueryResult, connect, format_csv, format_json, format_table, query_db, run_query
from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta, SeedParams
from vptwin_rt.errors import VPTwinError

VPTWIN = str(Path(sys.executable).with_name("vptwin"))
FPS = 15.0


def t_of(i: int) -> int:
    return round(i * 1e9 / FPS)


def make_log(
    path: Path,
    episode_id: str,
    n: int = 6,
    *,
    seeds: tuple[int, ...] = (),
    prediction: str = "",
    outcome: str = "",
    failure_mode: str = "",
    size: int = 16,
    overwrite: bool = False,
) -> Path:
    rng = np.random.default_rng(zlib.crc32(episode_id.encode()))
    meta = EpisodeMeta(
        episode_id=episode_id,
        family="wipe_table",
        split="train",
        outcome=outcome,
        failure_mode=failure_mode,
        provenance={"maker": "test"},
    )
    with EpisodeWriter(path, meta, overwrite=overwrite) as w:
        for i in range(n):
            w.add_frame(t_of(i), rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
            w.add_action(t_of(i), rng.normal(size=14))
            for k in seeds:
                w.add_seed_frame(
                    k,
                    t_of(i),
                    rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                    params=SeedParams(seed=k) if i == 0 else None,
                )
            if prediction:
                info = m.PredictionInfo(name=prediction, model_id="tiny") if i == 0 else None
                w.add_prediction_frame(prediction, t_of(i), rng.integers(0, 256, (size, size, 3), np.uint8), info)
    return path


def make_foreign(path: Path) -> Path:
    """A valid MCAP from someone else's recorder: no vptwin.episode metadata."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone-else")
        sid = w.register_schema(name="raw", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/their/topic", message_encoding="json", schema_id=sid)
        for i in range(5):
            w.add_message(cid, log_time=100 + i, publish_time=100 + i, data=b"{}")
        w.finish()
    return path


def rows(db: Path, query: str) -> list[tuple]:
    return query_db(db, query).rows


@pytest.fixture
def logs(tmp_path: Path) -> Path:
    root = tmp_path / "logs"
    make_log(root / "real.mcap", "ep_real", n=6)
    make_log(root / "sub" / "rollouts.mcap", "ep_roll", n=5, seeds=(0, 1, 2))
    make_log(root / "sub" / "failure.mcap", "ep_fail", n=4, seeds=(0, 1), outcome="failure", failure_mode="slip")
    make_log(root / "pred.mcap", "ep_pred", n=3, prediction="tiny-a")
    return root


def test_tables_match_the_logs(logs: Path, tmp_path: Path) -> None:
    db = tmp_path / "idx.duckdb"
    report = index_logs([logs], db, progress=False)
    assert len(report.added) == 4 and not report.bad
    kinds = dict(rows(db, "SELECT episode_id, kind FROM episodes"))
    assert kinds == {"ep_real": "episode", "ep_roll": "rollouts", "ep_fail": "failure", "ep_pred": "predictions"}
    roll = rows(
        db,
        "SELECT n_frames, n_seeds, seed_ids, width, height, fps, duration_s, family, split, "
        "provenance->>'maker' FROM episodes WHERE episode_id = 'ep_roll'",
    )[0]
    assert roll[:6] == (5, 3, [0, 1, 2], 16, 16, 15.0)
    assert roll[6] == pytest.approx(5 / FPS) and roll[7:] == ("wipe_table", "train", "test")

    # channel counts and time ranges against an independent full read of every message
    for path in sorted(logs.rglob("*.mcap")):
        seen: dict[str, list[int]] = {}
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                seen.setdefault(channel.topic, []).append(message.log_time)
        indexed = {
            r[0]: r[1:]
            for r in rows(
                db, f"SELECT topic, message_count, first_ns, last_ns FROM channels WHERE path = '{path.resolve()}'"
            )
        }
        assert indexed == {t: (len(v), min(v), max(v)) for t, v in seen.items()}
        total = rows(
            db, f"SELECT message_count, start_ns, end_ns, is_vptwin FROM files WHERE path = '{path.resolve()}'"
        )[0]
        all_times = [t for v in seen.values() for t in v]
        assert total == (len(all_times), min(all_times), max(all_times), True)

    kinds_of = dict(rows(db, "SELECT topic, registry_kind FROM channels WHERE path LIKE '%pred.mcap'"))
    assert kinds_of == {
        topics.CAMERA.name: "camera",
        topics.ACTION.name: "action",
        topics.EPISODE_META.name: "episode_meta",
        topics.prediction_camera("tiny-a").name: "prediction_camera",
        topics.prediction_info("tiny-a").name: "prediction_info",
    }
    seeds = rows(
        db, "SELECT seed, registry_kind, count(*) FROM channels WHERE seed IS NOT NULL GROUP BY ALL ORDER BY ALL"
    )
    assert seeds == [
        (0, "seed_camera", 2),
        (0, "seed_rollout", 2),
        (1, "seed_camera", 2),
        (1, "seed_rollout", 2),
        (2, "seed_camera", 1),
        (2, "seed_rollout", 1),
    ]


def _snapshot(db: Path) -> dict[str, list[tuple]]:
    return {t: sorted(rows(db, f"SELECT * FROM {t}"), key=repr) for t in ("files", "episodes", "channels")}


def test_second_run_changes_nothing(logs: Path, tmp_path: Path) -> None:
    db = tmp_path / "idx.duckdb"
    index_logs([logs], db, progress=False)
    before = _snapshot(db)
    report = index_logs([logs], db, progress=False)
    assert report.counts() == {"added": 0, "updated": 0, "unchanged": 4, "removed": 0, "bad": 0}
    assert _snapshot(db) == before  # indexed_at included: nothing was rewritten


def test_refresh_is_incremental(logs: Path, tmp_path: Path) -> None:
    db = tmp_path / "idx.duckdb"
    index_logs([logs], db, progress=False)
    stamp = dict(rows(db, "SELECT path, indexed_at FROM files"))

    touched = (logs / "real.mcap").resolve()
    os.utime(touched, ns=(touched.stat().st_atime_ns, touched.stat().st_mtime_ns + 10**9))
    report = index_logs([logs], db, progress=False)
    assert report.updated == [str(touched)] and len(report.unchanged) == 3
    after = dict(rows(db, "SELECT path, indexed_at FROM files"))
    assert [p for p in after if after[p] != stamp[p]] == [str(touched)]

    make_log(logs / "real.mcap", "ep_real", n=9, overwrite=True)  # rewritten with more frames
    report = index_logs([logs], db, progress=False)
    assert report.updated == [str(touched)]
    assert rows(db, "SELECT n_frames FROM episodes WHERE episode_id = 'ep_real'") == [(9,)]

    gone = (logs / "sub" / "rollouts.mcap").resolve()
    gone.unlink()
    report = index_logs([logs], db, progress=False)
    assert report.removed == [str(gone)] and not report.added and not report.updated
    for table in ("files", "episodes", "channels"):
        assert rows(db, f"SELECT count(*) FROM {table} WHERE path = '{gone}'") == [(0,)]

    new = make_log(logs / "sub" / "new.mcap", "ep_new", n=2).resolve()
    report = index_logs([logs], db, progress=False)
    assert report.added == [str(new)] and len(report.unchanged) == 3
    assert rows(db, "SELECT count(*) FROM episodes") == [(4,)]


def test_removal_only_under_given_roots(logs: Path, tmp_path: Path) -> None:
    db = tmp_path / "idx.duckdb"
    other = make_log(tmp_path / "elsewhere" / "x.mcap", "ep_x")
    index_logs([logs, other.parent], db, progress=False)
    report = index_logs([logs], db, progress=False)  # x.mcap not under these roots: kept
    assert not report.removed
    assert rows(db, "SELECT count(*) FROM episodes WHERE episode_id = 'ep_x'") == [(1,)]


def _bad_files(root: Path, good: Path) -> dict[str, Path]:
    (root / "random.mcap").write_bytes(np.random.default_rng(1).bytes(5000))
    data = good.read_bytes()
    (root / "truncated.mcap").write_bytes(data[: len(data) // 2])
    (root / "empty.mcap").write_bytes(b"")
    return {"random": root / "random.mcap", "truncated": root / "truncated.mcap", "empty": root / "empty.mcap"}


def test_bad_files_are_reported_and_skipped(logs: Path, tmp_path: Path) -> None:
    db = tmp_path / "idx.duckdb"
    bad = _bad_files(logs, logs / "real.mcap")
    foreign = make_foreign(logs / "foreign.mcap").resolve()
    report = index_logs([logs], db, progress=False)
    assert sorted(p for p, _ in report.bad) == sorted(str(p.resolve()) for p in bad.values())
    for path, reason in report.bad:
        assert path in reason and "\n" not in reason
    assert len(report.added) == 5  # 4 VPTwin logs + the foreign one
    assert rows(db, f"SELECT is_vptwin, library, message_count FROM files WHERE path = '{foreign}'") == [
        (False, "someone-else", 5)
    ]
    assert rows(db, f"SELECT count(*) FROM episodes WHERE path = '{foreign}'") == [(0,)]
    assert rows(
        db, f"SELECT registry_kind, message_count, first_ns, last_ns FROM channels WHERE path = '{foreign}'"
    ) == [("foreign", 5, 100, 104)]
    assert [p for p, _ in report.notes] == [str(foreign)]


def test_a_file_that_turns_bad_loses_its_rows(logs: Path, tmp_path: Path) -> None:
    db = tmp_path / "idx.duckdb"
    index_logs([logs], db, progress=False)
    victim = (logs / "pred.mcap").resolve()
    data = victim.read_bytes()
    victim.write_bytes(data[:-100])
    report = index_logs([logs], db, progress=False)
    assert [p for p, _ in report.bad] == [str(victim)]
    assert rows(db, f"SELECT count(*) FROM channels WHERE path = '{victim}'") == [(0,)]


def test_table_csv_json_formats() -> None:
    result = QueryResult(
        ["name", "n", "x", "tags"],
        [("a", 1, 2.5, [1, 2]), ("bbbb", 100, None, [])],
        ["VARCHAR", "BIGINT", "DOUBLE", "INTEGER[]"],
    )
    lines = format_table(result).splitlines()
    assert lines[0].split() == ["name", "n", "x", "tags"]
    assert lines[2] == "a       1   2.5  [1, 2]" and lines[3] == "bbbb  100  NULL  []"
    assert lines[-1] == "(2 rows)"
    out = io.StringIO()
    format_csv(result, out)
    assert list(csv.reader(io.StringIO(out.getvalue()))) == [
        ["name", "n", "x", "tags"],
        ["a", "1", "2.5", "[1, 2]"],
        ["bbbb", "100", "", "[]"],
    ]
    assert json.loads(format_json(result)) == [
        {"name": "a", "n": 1, "x": 2.5, "tags": [1, 2]},
        {"name": "bbbb", "n": 100, "x": None, "tags": []},
    ]


def test_sql_api_errors(tmp_path: Path) -> None:
    with pytest.raises(VPTwinError, match="no such database"):
        connect(tmp_path / "missing.duckdb")
    con = connect(tmp_path / "metrics.duckdb", read_only=False)  # issue 6 adds its tables this way
    run_query(con, "CREATE TABLE metrics(model VARCHAR, psnr DOUBLE)")
    run_query(con, "INSERT INTO metrics VALUES ('a', 30.5), ('b', 28.25)")
    with pytest.raises(VPTwinError, match="SQL error: .*nope"):
        run_query(con, "SELECT nope FROM metrics")
    con.close()
    assert query_db(tmp_path / "metrics.duckdb", "SELECT model, psnr FROM metrics ORDER BY psnr").rows == [
        ("b", 28.25),
        ("a", 30.5),
    ]
    with pytest.raises(VPTwinError, match="SQL error"):  # read-only: writes are refused
        query_db(tmp_path / "metrics.duckdb", "DELETE FROM metrics")


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([VPTWIN, *args], capture_output=True, text=True, timeout=120)


def test_cli_index_and_sql(logs: Path, tmp_path: Path) -> None:
    db = str(tmp_path / "idx.duckdb")
    bad = _bad_files(logs, logs / "real.mcap")
    first = run_cli("index", str(logs), "--db", db)
    assert first.returncode == 1, first.stderr  # bad files present: exit 1 after indexing the good ones
    assert "Traceback" not in first.stderr
    for path in bad.values():
        assert sum(str(path.resolve()) in line for line in first.stderr.splitlines()) == 1
    assert "4 added, 0 updated, 0 unchanged, 0 removed, 3 bad" in first.stdout

    for path in bad.values():
        path.unlink()
    second = run_cli("index", str(logs), "--db", db, "--json")
    assert second.returncode == 0, second.stderr
    assert json.loads(second.stdout)["counts"] == {"added": 0, "updated": 0, "unchanged": 4, "removed": 0, "bad": 0}

    query = "SELECT episode_id, n_frames FROM episodes ORDER BY episode_id"
    table = run_cli("sql", query, "--db", db)
    assert table.returncode == 0, table.stderr
    assert table.stdout.splitlines()[2:] == [
        "ep_fail            4",
        "ep_pred            3",
        "ep_real            6",
        "ep_roll            5",
        "(4 rows)",
    ]
    as_csv = run_cli("sql", query, "--db", db, "--format", "csv")
    assert as_csv.stdout.splitlines() == ["episode_id,n_frames", "ep_fail,4", "ep_pred,3", "ep_real,6", "ep_roll,5"]
    as_json = run_cli("sql", query, "--db", db, "--format", "json")
    assert json.loads(as_json.stdout)[0] == {"episode_id": "ep_fail", "n_frames": 4}

    broken = run_cli("sql", "SELEKT 1", "--db", db)
    assert broken.returncode == 1 and broken.stderr.count("\n") == 1 and "SQL error" in broken.stderr
    missing = run_cli("sql", "SELECT 1", "--db", str(tmp_path / "nope.duckdb"))
    assert missing.returncode == 1 and "no such database" in missing.stderr and "Traceback" not in missing.stderr
