"""`vptwin sql` reads the database and nothing else unless `--allow-files` is given."""

from __future__ import annotations

import duckdb
import pytest

from tests import fuzzing


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "metrics.duckdb"
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE episodes (path VARCHAR, family VARCHAR)")
    con.execute("INSERT INTO episodes (path, family) VALUES ('a.mcap', 'grasp_cup')")
    con.close()
    return path


def _sql(query: str, db, *extra: str) -> tuple[int | None, str]:
    rc, what, err = fuzzing.run_verb(["sql", query, "--db", str(db), *extra], 60)
    assert what == "", err
    return rc, err


def test_plain_queries_still_work(db):
    assert _sql("SELECT family, count(*) FROM episodes GROUP BY ALL", db)[0] == 0
    assert _sql("SELECT '{\"a\": 1}'::JSON ->> 'a'", db)[0] == 0  # the JSON type needs no extension download


@pytest.mark.parametrize("query", [
    "SELECT * FROM read_csv('/etc/passwd')",
    "SELECT * FROM read_text('/etc/hostname')",
    "SELECT * FROM glob('/etc/*')",
    "COPY episodes TO '{out}'",
    "COPY (SELECT 1) TO '{out}' (FORMAT parquet)",
    "ATTACH '{other}' AS other",
    "EXPORT DATABASE '{out}.dir'",
    "SET enable_external_access = true",
    "LOAD httpfs",
])
def test_file_system_refused_in_one_line(db, tmp_path, query):
    out, other = tmp_path / "leak.csv", tmp_path / "other.duckdb"
    rc, err = _sql(query.format(out=out, other=other), db)
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vptwin sql: "), err
    assert not out.exists() and not other.exists() and not (tmp_path / "leak.csv.dir").exists()


def test_allow_files_opens_the_file_system(db, tmp_path):
    csv = tmp_path / "x.csv"
    csv.write_text("a,b\n1,2\n")
    rc, err = _sql(f"SELECT * FROM read_csv('{csv}')", db)
    assert rc == 1 and "--allow-files" in err
    assert _sql(f"SELECT * FROM read_csv('{csv}')", db, "--allow-files")[0] == 0
