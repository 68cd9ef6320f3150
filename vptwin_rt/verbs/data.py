"""`vptwin index`, `vptwin sql`, `vptwin import aloha-hdf5 / lerobot`, `vptwin export lerobot`: catalogue logs,
query them, bring data in and take it out."""

from __future__ import annotations

import json
import sys

from evaluator.sql import FORMATS
from replay.log import expand_logs
from schemas.records import FAMILIES, SPLITS
from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError


def _index_args(p) -> None:
    p.add_argument("logs", nargs="+", help=".mcap logs, or directories searched recursively for *.mcap")
    p.add_argument("--db", required=True, help="DuckDB file to create or refresh")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


@verb(
    "index",
    help="Build or refresh the DuckDB index of logs from their MCAP summaries (exit 1 if a file was unreadable)",
    args=_index_args,
)
def index(args) -> int:
    from evaluator.index import index_logs

    report = index_logs(args.logs, args.db, progress=not args.json)
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        for _, reason in report.bad:
            print(reason, file=sys.stderr)
        for path, note in report.notes:
            print(f"{path}: {note}", file=sys.stderr)
        print(report.summary_line())
    return 1 if report.bad else 0


def _sql_args(p) -> None:
    p.add_argument("query", help='SQL to run (read-only), e.g. "SELECT family, count(*) FROM episodes GROUP BY 1"')
    p.add_argument("--db", required=True, help="DuckDB file (from `vptwin index`)")
    p.add_argument("--format", choices=FORMATS, default="table", help="output format (default: table)")
    p.add_argument("--allow-files", action="store_true",
                   help="let the query read and write files (COPY, ATTACH, read_csv...); off by default")


@verb("sql", help="Run a read-only SQL query on the index / metrics database and print the result", args=_sql_args)
def sql(args) -> int:
    from evaluator.sql import print_result, query_db

    print_result(query_db(args.db, args.query, allow_files=args.allow_files), args.format)
    return 0


def _aloha_args(p) -> None:
    p.add_argument("files", nargs="+", help="ALOHA/ACT episode .hdf5 files, or directories holding them")
    p.add_argument("--out", required=True, help="folder for the .mcap logs (one per episode, same stem)")
    p.add_argument("--family", required=True, choices=FAMILIES, help="task family recorded in the metadata")
    p.add_argument("--camera", help="camera under /observations/images (default: the first, alphabetically)")
    p.add_argument("--fps", type=float, help="target rate; frames are picked (default: keep the source rate)")
    p.add_argument("--source-fps", type=float, default=50.0, help="rate the file was recorded at (ALOHA: 50)")
    p.add_argument("--size", help="target frame size WxH or N for NxN, cv2 INTER_AREA (default: keep)")
    p.add_argument("--split", default="", choices=SPLITS, help="dataset split recorded in the metadata")
    p.add_argument("--overwrite", action="store_true", help="replace existing output logs")


@verb("import", "aloha-hdf5", help="Convert ALOHA/ACT HDF5 episodes into VPTwin episode logs", args=_aloha_args)
def import_aloha(args) -> int:
    from recorder.importers import import_aloha_hdf5, parse_size

    size = parse_size(args.size)
    files = expand_logs(args.files, pattern="*.hdf5")
    if not files:
        raise VPTwinError(f"no .hdf5 files in {' '.join(args.files)}")
    failed = 0
    for path in files:
        try:
            result = import_aloha_hdf5(
                path,
                args.out,
                args.family,
                camera=args.camera,
                fps=args.fps,
                size=size,
                split=args.split,
                source_fps=args.source_fps,
                overwrite=args.overwrite,
            )
        except VPTwinError as exc:
            failed += 1
            print(f"vptwin import aloha-hdf5: {exc}", file=sys.stderr)
            continue
        print(result.line())
    print(f"{len(files) - failed} of {len(files)} file(s) imported into {args.out}", file=sys.stderr)
    return 1 if failed else 0


def _lerobot_import_args(p) -> None:
    p.add_argument("dataset", help="a local LeRobot dataset folder (v2.0, v2.1 or v3.0; nothing is downloaded)")
    p.add_argument("--out", required=True, help="folder for the .mcap logs (one per episode)")
    p.add_argument("--family", required=True, choices=FAMILIES, help="task family recorded in the metadata")
    p.add_argument("--camera", help="video feature to import, e.g. observation.images.top or top "
                                    "(default: the first in info.json)")
    p.add_argument("--action-key", help="14-D feature to log as /robot/action (default: action)")
    p.add_argument("--state-key", help="14-D feature to log as /robot/joint_state (default: observation.state)")
    p.add_argument("--split", default="", choices=SPLITS, help="dataset split recorded in the metadata")
    p.add_argument("--overwrite", action="store_true", help="replace existing output logs")


@verb("import", "lerobot", help="Convert a local LeRobot dataset (v2.1 / v3.0) into VPTwin episode logs",
      args=_lerobot_import_args)
def import_lerobot(args) -> int:
    from recorder.importers.lerobot import import_lerobot

    results = import_lerobot(args.dataset, args.out, args.family, camera=args.camera, action_key=args.action_key,
                             state_key=args.state_key, split=args.split, overwrite=args.overwrite)
    for result in results:
        print(result.line())
    print(f"{len(results)} episode(s) imported into {args.out}", file=sys.stderr)
    return 0


def _lerobot_export_args(p) -> None:
    p.add_argument("logs", nargs="+", help="episode logs, with their rollout banks and prediction logs where "
                                           "wanted as extra cameras (files or directories)")
    p.add_argument("--out", required=True, help="dataset folder to create (absent or empty)")
    p.add_argument("--format", default="v3.0", choices=("v3.0", "v2.1"), help="LeRobot codebase version")
    p.add_argument("--overwrite", action="store_true", help="replace --out when it holds a previous export")


@verb("export", "lerobot", help="Write VPTwin episode logs as a LeRobot dataset (v3.0 or v2.1)",
      args=_lerobot_export_args)
def export_lerobot(args) -> int:
    from replay.exporters.lerobot import export_lerobot

    result = export_lerobot(args.logs, args.out, version=args.format, overwrite=args.overwrite)
    for note in result.skipped:
        print(note, file=sys.stderr)
    print(result.line())
    return 0
