"""The evaluation database's layout: the tables `vptwin eval` writes (their columns are defined once, in
`schemas.tables`; docs/evaluation.md), the column lists the writers' inserts name, and the one insert."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from schemas.tables import (
    CRITIC_SCORES,
    CRITIC_TRIALS,
    EPISODE_METRICS,
    EVAL_RUNS,
    EVAL_TABLES,
    FRAME_METRICS,
    GROUP_COLUMNS,
    POOLED_METRICS,
    PREDICTIONS,
    Table,
)

TABLES = tuple(t.name for t in EVAL_TABLES)
# Each table's columns, in the order its rows hold them (inserts name them; see `insert`).
PREDICTION_COLUMNS = PREDICTIONS.names
FRAME_COLUMNS = FRAME_METRICS.names
EPISODE_COLUMNS = EPISODE_METRICS.names
POOLED_COLUMNS = POOLED_METRICS.names
TRIAL_COLUMNS = CRITIC_TRIALS.names
CRITIC_COLUMNS = CRITIC_SCORES.names
RUN_COLUMNS = EVAL_RUNS.names

GROUP_WHERE = " AND ".join(c + " = ?" for c in GROUP_COLUMNS)  # one pooled group's rows


def ensure_tables(con) -> None:
    """Create the tables, and add the columns a database written before them lacks."""
    for table in EVAL_TABLES:
        con.execute(table.ddl())


def group_key(row: Mapping[str, Any]) -> tuple:
    return tuple(row[c] for c in GROUP_COLUMNS)


def insert(con, table: str, columns: tuple[str, ...], rows: list[tuple]) -> None:
    """Append rows whose values are in the order of `columns` (named, never the table's column order)."""
    if not rows:
        return
    if any(len(r) != len(columns) for r in rows):
        raise ValueError(f"{table}: rows do not match the {len(columns)} columns {columns}")
    appender = con.appender(table, columns=list(columns))  # ~100x faster than executemany for per-frame rows
    appender.append_rows([tuple(r) for r in rows])
    appender.flush()


def insert_rows(con, table: Table, rows: Iterable[Mapping[str, Any]]) -> None:
    """Append rows given as {column: value} (every column of `table`, none else)."""
    insert(con, table.name, table.names, [table.row(r) for r in rows])
