"""Bench shards: metric tables round-trip through the committed CSV files exactly, the report assembled from
shards reads as the one from the database, damaged shards get one line, and code versions are told apart."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import duckdb

from evaluator import shards as SH
from evaluator.report import write_report
from tests.conftest import run_cli
from tests.test_report import _build_db
from vptwin_rt.cli import main


def _shard(tmp_path: Path, db: Path, name: str, families: list[str], **facts) -> Path:
    folder = tmp_path / name
    SH.export_tables(db, folder, root=tmp_path)
    SH.write_facts(folder, {"families": families, "scale": "micro", "command": "vptwin bench", "libraries": {},
                            "code_version": "0.1.0+src.aaaa", "sources": {"evaluator/scoring.py": "1"}, **facts})
    return folder


def _rows(db: Path, table: str) -> list[tuple]:
    con = duckdb.connect(str(db), read_only=True)
    columns, order = SH.TABLES[table]
    rows = con.execute(f"SELECT {', '.join(map(SH._quoted, columns))} FROM {table} "
                       f"ORDER BY {', '.join(map(SH._quoted, order))}").fetchall()
    con.close()
    return rows


def test_tables_round_trip_exactly_and_the_report_reads_the_same(tmp_path: Path, monkeypatch) -> None:
    db = _build_db(tmp_path, monkeypatch)
    folder = _shard(tmp_path, db, "s", ["grasp_cup", "open_close_drawer"])
    SH.assemble([SH.read_shard(folder)], tmp_path / "assembled.duckdb")
    for table in SH.TABLES:
        before, after = _rows(db, table), _rows(tmp_path / "assembled.duckdb", table)
        assert before, table
        columns = SH.TABLES[table][0]
        # paths under the bench folder come back relative to it; every other value, NULL and "" included, exact
        relative = [tuple(v.removeprefix(str(tmp_path) + "/") if c in SH.PATH_COLUMNS and isinstance(v, str) else v
                          for c, v in zip(columns, row)) for row in before]
        assert after == relative, table
    assert any(row[18] == "" for row in _rows(db, "predictions"))  # context_label "" survives (not NULL)
    write_report(db, tmp_path / "direct", plots=False)
    result = run_cli("report", "--shards", folder, "--out", tmp_path / "from-shards", "--no-plots")
    assert result.returncode == 0, result.stderr
    direct = (tmp_path / "direct" / "report.md").read_text().split("## Goals")[1]
    assembled = (tmp_path / "from-shards" / "report.md").read_text()
    assert assembled.split("## Goals")[1] == direct
    assert "## Shards and their code" in assembled and "`0.1.0+src.aaaa`" in assembled


def test_a_family_in_two_shards_and_damaged_shards_get_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    db = _build_db(tmp_path, monkeypatch)
    a = _shard(tmp_path, db, "a", ["grasp_cup"])
    b = _shard(tmp_path, db, "b", ["grasp_cup"])
    result = run_cli("report", "--shards", a, b, "--out", tmp_path / "r")
    assert result.returncode == 1 and "family grasp_cup is also in shard" in result.stderr
    cases = {}
    cases["no shard.json"] = tmp_path / "empty"
    cases["no shard.json"].mkdir()
    for case, damage in (("not a shard description", lambda f: (f / "shard.json").write_text("{")),
                         ("missing scale, command, code_version",
                          lambda f: (f / "shard.json").write_text('{"families": []}')),
                         ("shard lacks tables/critic_trials.csv", lambda f: (f / "tables/critic_trials.csv").unlink()),
                         ("columns", lambda f: (f / "tables/predictions.csv").write_text('"x"\n"1"\n')),
                         ("cannot load", lambda f: (f / "tables/episode_metrics.csv").open("a").write(
                             '"p","n","full","e","f","s","m","k",' + "1," * 10 + "1\n"))):  # text in context_k
        folder = tmp_path / case.replace(" ", "_").replace("/", "_")
        shutil.copytree(a, folder)
        damage(folder)
        cases[case] = folder
    for message, folder in cases.items():  # in process (the CLI's own error path; the first case above ran it
        # as a command): one line, exit 1
        assert main(["report", "--shards", str(folder), "--out", str(tmp_path / "out")]) == 1, message
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (message, err)
    assert not (tmp_path / "out" / "report.md").exists()
    assert main(["report", "--db", str(db), "--shards", str(a), "--out", str(tmp_path / "out")]) == 1
    assert "not both" in capsys.readouterr().err


def test_code_versions_are_told_apart_by_what_produces_or_scores(tmp_path: Path) -> None:
    def shard(name: str, version: str, sources: dict, libraries: dict | None = None,
              steps: tuple[str, ...] = ()) -> SH.Shard:
        return SH.Shard(tmp_path / name, {"families": [name], "code_version": version, "sources": sources,
                                          "libraries": libraries or {"numpy": "2.4.6"},
                                          "step_codes": list(steps or (version,)), "command": "vptwin bench"})

    base = {"evaluator/scoring.py": "1", "vptwin_rt/world/sim.py": "2"}
    shards = [shard("a", "v1", base), shard("b", "v1", base),
              shard("c", "v2", base),  # another tree hash, same producing files: differs elsewhere only
              shard("d", "v3", {**base, "evaluator/scoring.py": "9"}),
              shard("e", "v4", base, {"numpy": "2.5.0"}),
              shard("f", "v1", base, steps=("v0", "v1"))]
    lines = {line.split(" | ")[0].strip("| "): line for line in SH.code_lines(shards) if line.startswith("| ")}
    assert "4 code versions" in SH.code_lines(shards)[0]
    assert "differs elsewhere" in lines["c"] and "**" not in lines["c"]
    assert "differs in what produces or scores it" in lines["d"] and "`evaluator/scoring.py`" in lines["d"]
    assert "libraries differ" in lines["e"] and "numpy 2.4.6 vs 2.5.0" in lines["e"]
    assert "ran on 2 code versions" in lines["f"]
    assert "**" not in lines["a"] and "**" not in lines["b"]
    same = SH.code_lines(shards[:2])
    assert same[0].startswith("Every shard was packed on one code version")


def test_the_bench_packs_its_shard_with_recording_hashes(tmp_path: Path) -> None:
    """`vptwin shard` on a folder laid out like a bench run: tables, the recorded episodes' sha256 (not the
    banks'), the producing files' hashes, the numerics pin; a folder without the bench's facts gets one line."""
    from vptwin_rt.bench.protocol import Layout
    from vptwin_rt.files import file_sha256

    layout = Layout(tmp_path / "run")
    missing = run_cli("shard", layout.root)
    assert missing.returncode == 1 and "bench.json: no such file" in missing.stderr
    layout.real.mkdir(parents=True)
    (layout.real / "ep-0.mcap").write_bytes(b"episode")
    (layout.real / "ep-0.rollouts-measured-catalog.mcap").write_bytes(b"bank")
    layout.facts.write_text(json.dumps({"scale": "micro", "families": ["grasp_cup"], "command": "vptwin bench"}))
    layout.steps_file.write_text(json.dumps([{"number": 1, "id": "eval", "title": "t", "command": "c",
                                              "seconds": 1.0, "code": "v1"}]))
    con = duckdb.connect(str(layout.db))
    from evaluator.schema import ensure_tables

    ensure_tables(con)
    con.close()
    result = run_cli("shard", layout.root, "--out", tmp_path / "grasp_cup")
    assert result.returncode == 0, result.stderr
    facts = SH.read_shard(tmp_path / "grasp_cup").facts
    assert facts["recordings"] == {"ep-0.mcap": file_sha256(layout.real / "ep-0.mcap")}
    assert "evaluator/scoring.py" in facts["sources"] and "vptwin_rt/world/sim.py" in facts["sources"]
    assert "vptwin_rt/planner/prompts/judge.txt" in facts["sources"]  # read with importlib.resources
    for elsewhere in ("vptwin_rt/verbs/up.py", "vptwin_rt/view/rerun_view.py", "vptwin_rt/critic/run.py"):
        assert elsewhere not in facts["sources"]  # no bench step runs them
    assert facts["numerics"]["OPENBLAS_CORETYPE"] == "Haswell" and facts["step_codes"] == ["v1"]
