"""Bench shards: one bench run's metric tables as committed CSV files, and the report database assembled from
several of them.

A shard folder holds `shard.json` (what ran: families, scale, command, code version, the source files that
produce or score its results with their hashes, library versions, the numerics pin) and `tables/`, one CSV per
metric table `vptwin eval` writes (frame rows gzipped). Values round-trip exactly: floats are written as Python's
shortest exact repr, NULL as an empty field, an empty string as `""`, lists as JSON. `assemble` loads shards into
one DuckDB file that `vptwin report` reads like any other; `code_lines` says which shards ran on which code and
whether two versions differ in what produces or scores their results, or only elsewhere.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from evaluator import schema as S
from evaluator.critic import refresh_critic_scores
from evaluator.sql import connect
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_path, atomic_write_text

SHARD_FILE = "shard.json"
TABLES_DIR = "tables"
# The tables a shard carries (critic_scores is recomputed from the trials), their columns and row order.
TABLES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "predictions": (S.PREDICTION_COLUMNS, ("pred_path", "name")),
    "episode_metrics": (S.EPISODE_COLUMNS, ("pred_path", "name", "horizon")),
    "frame_metrics": (S.FRAME_COLUMNS, ("pred_path", "name", "frame_index")),
    "pooled_metrics": (S.POOLED_COLUMNS, (*S.GROUP_COLUMNS, "metric")),
    "critic_trials": (S.TRIAL_COLUMNS, ("trial_path", "trial_id")),
}
LIST_COLUMNS = {("pooled_metrics", "notes")}
PATH_COLUMNS = {"pred_path", "source_path", "rollouts_path", "trial_path"}
REQUIRED = ("families", "scale", "command", "code_version", "sources", "libraries")


def table_file(folder: Path, table: str) -> Path:
    return folder / TABLES_DIR / (f"{table}.csv.gz" if table == "frame_metrics" else f"{table}.csv")


def export_tables(db: Path, folder: Path, root: Path | None = None) -> dict[str, int]:
    """Write the metric tables of `db` under `folder/tables/` (each file whole or not at all); rows per table.
    Paths under `root` (the bench's folder) are written relative to it, so a shard names no machine's folders."""
    con = connect(db, read_only=True)
    prefix = str(Path(root).resolve()) + os.sep if root is not None else None
    counts = {}
    try:
        for table, (columns, order) in TABLES.items():
            rows = con.execute(f"SELECT {', '.join(_quoted(c) for c in columns)} FROM {table} "
                               f"ORDER BY {', '.join(_quoted(c) for c in order)}").fetchall()
            text = io.StringIO()
            text.write(",".join(_field(c) for c in columns) + "\n")
            for row in rows:
                values = []
                for c, v in zip(columns, row):
                    if (table, c) in LIST_COLUMNS and v is not None:
                        v = json.dumps(v)
                    elif c in PATH_COLUMNS and prefix and isinstance(v, str) and v.startswith(prefix):
                        v = v[len(prefix):]
                    values.append(_field(v))
                text.write(",".join(values) + "\n")
            path = table_file(folder, table)
            path.parent.mkdir(parents=True, exist_ok=True)
            data = text.getvalue().encode()
            with atomic_path(path) as tmp:
                # mtime 0: the same rows give the same bytes, so an unchanged shard shows no diff
                tmp.write_bytes(gzip.compress(data, mtime=0) if path.suffix == ".gz" else data)
            counts[table] = len(rows)
    finally:
        con.close()
    return counts


def _quoted(column: str) -> str:
    return f'"{column}"'


def _field(value) -> str:
    """One CSV field: NULL empty, text always quoted (so "" is the empty string), floats as their exact repr."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    return '"' + str(value).replace('"', '""') + '"'


@dataclass(frozen=True)
class Shard:
    path: Path
    facts: dict

    @property
    def name(self) -> str:
        return self.path.name


def read_shard(path: str | os.PathLike) -> Shard:
    """A shard folder, checked: its shard.json and every table file."""
    folder = Path(path)
    facts_file = folder / SHARD_FILE
    if not facts_file.is_file():
        raise VPTwinError(f"{folder}: not a bench shard (no {SHARD_FILE}; `vptwin shard` writes one)")
    try:
        facts = json.loads(facts_file.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise VPTwinError(f"{facts_file}: not a shard description: {exc}") from None
    missing = [k for k in REQUIRED if not isinstance(facts, dict) or k not in facts]
    if missing:
        raise VPTwinError(f"{facts_file}: not a shard description (missing {', '.join(missing)})")
    for table in TABLES:
        if not table_file(folder, table).is_file():
            raise VPTwinError(f"{folder}: shard lacks {table_file(folder, table).relative_to(folder)}")
    return Shard(folder, facts)


def assemble(shards: list[Shard], db: Path) -> None:
    """Load `shards` into a new DuckDB file `db` (the critic scores recomputed from the trials)."""
    if db.exists():
        raise VPTwinError(f"{db}: exists; assemble writes a new database")
    seen: dict[str, str] = {}
    for shard in shards:
        for family in shard.facts["families"]:
            if family in seen:
                raise VPTwinError(f"{shard.path}: family {family} is also in shard {seen[family]}")
            seen[family] = str(shard.path)
    con = connect(db, read_only=False)
    try:
        S.ensure_tables(con)
        types = {t: dict(con.execute(f"SELECT column_name, data_type FROM information_schema.columns "
                                     f"WHERE table_name = '{t}'").fetchall()) for t in TABLES}
        for shard in shards:
            for table, (columns, _) in TABLES.items():
                path = table_file(shard.path, table)
                _check_header(path, columns)
                given = {c: "VARCHAR" if (table, c) in LIST_COLUMNS else types[table][c] for c in columns}
                spec = "{" + ", ".join(f"'{c}': '{t}'" for c, t in given.items()) + "}"
                values = [f"from_json({_quoted(c)}, '[\"VARCHAR\"]')" if (table, c) in LIST_COLUMNS else _quoted(c)
                          for c in columns]
                try:
                    con.execute(f"INSERT INTO {table} ({', '.join(map(_quoted, columns))}) SELECT {', '.join(values)} "
                                f"FROM read_csv(?, header = true, auto_detect = false, allow_quoted_nulls = false, "
                                f"columns = {spec})", [str(path)])
                except Exception as exc:  # duckdb's conversion and constraint errors: one line naming the file
                    raise VPTwinError(f"{path}: cannot load: {str(exc).splitlines()[0]}") from None
        refresh_critic_scores(con)
    except BaseException:
        con.close()
        db.unlink(missing_ok=True)
        raise
    con.close()


def _check_header(path: Path, columns: tuple[str, ...]) -> None:
    try:
        with (gzip.open(path, "rt") if path.suffix == ".gz" else path.open()) as f:
            header = next(csv.reader(f), [])
    except (OSError, EOFError, UnicodeDecodeError, csv.Error) as exc:
        raise VPTwinError(f"{path}: cannot read: {exc}") from None
    if tuple(header) != columns:
        raise VPTwinError(f"{path}: columns {', '.join(header) or 'none'}; expected {', '.join(columns)}")


def code_lines(shards: list[Shard]) -> list[str]:
    """Markdown: each shard's code version, and for a shard whose version differs from the most common one,
    whether it differs in the files that produce or score results (the union of both shards' sets) or only
    elsewhere, and in which library versions."""
    versions = Counter(s.facts["code_version"] for s in shards)
    reference_version = versions.most_common(1)[0][0]
    reference = next(s for s in shards if s.facts["code_version"] == reference_version)
    lines = ["| Shard | Families | Code version | Steps ran on | Against the most common version |",
             "|---|---|---|---|---|"]
    for shard in shards:
        f = shard.facts
        steps = sorted(set(f.get("step_codes") or [])) or ["?"]
        if f["code_version"] == reference_version:
            verdict = "—" if len(versions) == 1 else "the most common version"
        else:
            verdict = _difference(reference.facts, f)
        if len(steps) > 1:
            verdict += f"; **its steps ran on {len(steps)} code versions**"
        elif steps != [f["code_version"]]:
            verdict += "; **its steps ran on another version than the one it was packed with**"
        lines.append(f"| {shard.name} | {', '.join(f['families'])} | `{f['code_version']}` | "
                     f"{', '.join(f'`{v}`' for v in steps)} | {verdict} |")
    summary = (f"Every shard was packed on one code version, `{reference_version}`." if len(versions) == 1
               else f"The shards ran on {len(versions)} code versions; the most common is `{reference_version}` "
                    f"({versions[reference_version]} of {len(shards)}).")
    return [summary, ""] + lines


def _difference(a: dict, b: dict) -> str:
    sources_a, sources_b = a["sources"], b["sources"]
    files = sorted(f for f in set(sources_a) | set(sources_b) if sources_a.get(f) != sources_b.get(f))
    libraries = sorted(k for k in set(a["libraries"]) | set(b["libraries"])
                       if a["libraries"].get(k) != b["libraries"].get(k))
    parts = []
    if files:
        shown = ", ".join(f"`{f}`" for f in files[:4]) + (f" and {len(files) - 4} more" if len(files) > 4 else "")
        parts.append(f"**differs in what produces or scores it**: {shown}")
    if libraries:
        parts.append("**libraries differ**: " + ", ".join(
            f"{k} {a['libraries'].get(k, 'absent')} vs {b['libraries'].get(k, 'absent')}" for k in libraries))
    return "; ".join(parts) or "another version, but the same files produce and score it (it differs elsewhere)"


def write_facts(folder: Path, facts: dict) -> None:
    atomic_write_text(folder / SHARD_FILE, json.dumps(facts, indent=1, sort_keys=True) + "\n")
