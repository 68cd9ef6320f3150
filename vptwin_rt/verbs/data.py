"""`vptwin index`, `vptwin sql`, `vptwin import aloha-hdf5 / lerobot`, `vptwin export lerobot`: catalogue logs,
query them, bring data in and take it out."""

from __future__ import annotations

import json
import sys

from evaluator.sql import print_result, query_db
from vptwin_rt.cli import verb
from vptwin_rt.config.data import (
    ExportLerobotConfig,
    ImportAlohaHdf5Config,
    ImportLerobotConfig,
    IndexConfig,
    SqlConfig,
)
from vptwin_rt.errors import VPTwinError


@verb(
    "index",
    help="Build or refresh the DuckDB index of logs from their MCAP summaries (exit 1 if a file was unreadable)",
    config=IndexConfig,
)
def index(c: IndexConfig) -> int:
    from evaluator.index import index_logs  # lazy: duckdb

    report = index_logs(c.logs, c.db, progress=not c.json)
    if c.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        for _, reason in report.bad:
            print(reason, file=sys.stderr)
        for path, note in report.notes:
            print(f"{path}: {note}", file=sys.stderr)
        print(report.summary_line())
    return 1 if report.bad else 0


@verb("sql", help="Run a read-only SQL query on the index / metrics database and print the result", config=SqlConfig)
def sql(c: SqlConfig) -> int:
    print_result(query_db(c.db, c.query, allow_files=c.allow_files), c.format)
    return 0


@verb("import", "aloha-hdf5", help="Convert ALOHA/ACT HDF5 episodes into VPTwin episode logs",
      config=ImportAlohaHdf5Config)
def import_aloha(c: ImportAlohaHdf5Config) -> int:
    from recorder.importers import import_aloha_hdf5  # lazy: cv2, h5py

    files = c.paths()
    failed = 0
    for path in files:
        try:
            result = import_aloha_hdf5(
                path,
                c.out,
                c.family,
                camera=c.camera,
                fps=c.fps,
                size=c.frame_size(),
                split=c.split,
                source_fps=c.source_fps,
                overwrite=c.overwrite,
            )
        except VPTwinError as exc:
            failed += 1
            print(f"vptwin import aloha-hdf5: {exc}", file=sys.stderr)
            continue
        print(result.line())
    print(f"{len(files) - failed} of {len(files)} file(s) imported into {c.out}", file=sys.stderr)
    return 1 if failed else 0


@verb("import", "lerobot", help="Convert a local LeRobot dataset (v2.1 / v3.0) into VPTwin episode logs",
      config=ImportLerobotConfig)
def import_lerobot(c: ImportLerobotConfig) -> int:
    from recorder.importers.lerobot import import_lerobot  # lazy: av, cv2, h5py, pyarrow

    results = import_lerobot(c.dataset, c.out, c.family, camera=c.camera, action_key=c.action_key,
                             state_key=c.state_key, split=c.split, overwrite=c.overwrite)
    for result in results:
        print(result.line())
    print(f"{len(results)} episode(s) imported into {c.out}", file=sys.stderr)
    return 0


@verb("export", "lerobot", help="Write VPTwin episode logs as a LeRobot dataset (v3.0 or v2.1)",
      config=ExportLerobotConfig)
def export_lerobot(c: ExportLerobotConfig) -> int:
    from replay.exporters.lerobot import export_lerobot  # lazy: av, pyarrow

    result = export_lerobot(c.logs, c.out, version=c.format, overwrite=c.overwrite)
    for note in result.skipped:
        print(note, file=sys.stderr)
    print(result.line())
    return 0
