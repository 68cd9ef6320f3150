"""The DuckDB file every evaluator table lives in: open it, run a query, print the result.

One process writes a DuckDB file at a time (a second one, even read-only, gets a lock error), so writers
(`vptwin index`, metric runs) open it briefly and readers (`vptwin sql`) open it `read_only`.
`vptwin sql` also runs without file-system access (DuckDB `enable_external_access = false`, the
configuration locked, no extension loading): a query can read the database and nothing else — no COPY, ATTACH,
EXPORT or read_csv('/etc/passwd') — unless the user passes `--allow-files`.
Results are printed without pandas: DuckDB rows are plain Python tuples.
"""

from __future__ import annotations

import csv
import datetime as dt
import decimal
import json
import math
import os
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from vptwin_rt.errors import VPTwinError

if TYPE_CHECKING:  # duckdb loads with the first connection (the CLI starts without it)
    import duckdb

FORMATS: tuple[str, ...] = ("table", "csv", "json")
MAX_CELL = 60  # characters shown per cell in the aligned table (csv/json are never cut)


@dataclass
class QueryResult:
    columns: list[str]
    rows: list[tuple[Any, ...]]
    types: list[str] = field(default_factory=list)  # DuckDB type names, e.g. VARCHAR, BIGINT, JSON


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


# A query given on the command line may touch this database only (see the module doc).
NO_FILES_CONFIG: dict[str, Any] = {
    "enable_external_access": False,
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "lock_configuration": True,  # so `SET enable_external_access = true` is refused too
}


def connect(db: str | os.PathLike, *, read_only: bool = True,
            config: dict[str, Any] | None = None) -> duckdb.DuckDBPyConnection:
    """Open the DuckDB file; read-only needs it to exist, read-write creates it (and its folder)."""
    path = Path(db)
    if read_only and not path.is_file():
        raise VPTwinError(f"{path}: no such database (create it with `vptwin index LOGS --db {path}` or `vptwin eval`)")
    if not read_only:
        path.parent.mkdir(parents=True, exist_ok=True)
    import duckdb

    try:
        return duckdb.connect(str(path), read_only=read_only, config=config or {})
    except duckdb.IOException as exc:
        message = _first_line(exc)
        if "lock" in message.lower():
            raise VPTwinError(
                f"{path}: database is in use by another process (DuckDB allows one writer, "
                f"and no reader while it writes): {message}"
            ) from None
        raise VPTwinError(f"{path}: cannot open database: {message}") from None
    except duckdb.Error as exc:
        raise VPTwinError(f"{path}: cannot open database: {_first_line(exc)}") from None


def run_query(con: duckdb.DuckDBPyConnection, query: str, params: list[Any] | None = None) -> QueryResult:
    """Run `query` and fetch everything; a DuckDB error becomes one VPTwinError line."""
    import duckdb

    try:
        cursor = con.execute(query, params or [])
        if cursor.description is None:  # a statement with no result set
            return QueryResult([], [])
        columns = [d[0] for d in cursor.description]
        types = [str(d[1]) for d in cursor.description]
        return QueryResult(columns, cursor.fetchall(), types)
    except duckdb.Error as exc:
        raise VPTwinError(f"SQL error: {_first_line(exc)}") from None


def _plain(value: Any) -> Any:
    """A JSON-ready form of a DuckDB value."""
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else str(value)
    if isinstance(value, decimal.Decimal):
        return float(value)
    if isinstance(value, (dt.datetime, dt.date, dt.time)):
        return value.isoformat()
    if isinstance(value, dt.timedelta):
        return value.total_seconds()
    if isinstance(value, uuid.UUID):
        return str(value)
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value).hex()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _cell(value: Any) -> str:
    if value is None:
        return "NULL"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(_plain(value), sort_keys=True)
    text = str(value).replace("\n", "\\n")
    return text if len(text) <= MAX_CELL else text[: MAX_CELL - 1] + "…"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, decimal.Decimal)) and not isinstance(value, bool)


def format_table(result: QueryResult) -> str:
    """Aligned columns (numbers right, text left), a rule under the header and a row count."""
    if not result.columns:
        return ""
    cells = [[_cell(v) for v in row] for row in result.rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(result.columns)]
    numeric = [
        bool(result.rows) and all(_is_number(r[i]) or r[i] is None for r in result.rows)
        for i in range(len(result.columns))
    ]
    lines = [
        "  ".join(c.rjust(w) if n else c.ljust(w) for c, w, n in zip(result.columns, widths, numeric)),
        "  ".join("-" * w for w in widths),
    ]
    for row in cells:
        lines.append("  ".join(c.rjust(w) if n else c.ljust(w) for c, w, n in zip(row, widths, numeric)))
    count = len(result.rows)
    lines.append(f"({count} row{'s' if count != 1 else ''})")
    return "\n".join(line.rstrip() for line in lines) + "\n"


def format_csv(result: QueryResult, out: TextIO) -> None:
    if not result.columns:
        return
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(result.columns)
    for row in result.rows:
        writer.writerow(
            [
                ""
                if v is None
                else json.dumps(_plain(v), sort_keys=True)
                if isinstance(v, (dict, list, tuple))
                else _plain(v)
                for v in row
            ]
        )


def format_json(result: QueryResult) -> str:
    """A JSON array of row objects (column name -> value); JSON-typed columns are embedded, not quoted."""
    is_json = [t == "JSON" for t in result.types] or [False] * len(result.columns)
    records = [
        {c: json.loads(v) if j and isinstance(v, str) else _plain(v) for c, v, j in zip(result.columns, row, is_json)}
        for row in result.rows
    ]
    return json.dumps(records, indent=2, ensure_ascii=False) + "\n"


def print_result(result: QueryResult, fmt: str = "table", out: TextIO | None = None) -> None:
    out = out or sys.stdout
    if fmt == "table":
        out.write(format_table(result))
    elif fmt == "csv":
        format_csv(result, out)
    elif fmt == "json":
        out.write(format_json(result))
    else:
        raise VPTwinError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


def query_db(db: str | os.PathLike, query: str, *, allow_files: bool = False) -> QueryResult:
    """Run one query on a read-only connection (what `vptwin sql` does); without `allow_files` the query
    cannot read or write any file but the database."""
    con = connect(db, read_only=True, config=None if allow_files else NO_FILES_CONFIG)
    try:
        return run_query(con, query)
    except VPTwinError as exc:
        if not allow_files and "disabled" in str(exc) and ("file" in str(exc) or "extension" in str(exc)):
            raise VPTwinError(f"{exc} (queries run without file access; pass --allow-files to allow it)") from exc
        raise
    finally:
        con.close()
