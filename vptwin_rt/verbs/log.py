"""`vptwin log info|validate|recover`: look at, check and salvage single log files."""

from __future__ import annotations

import json
import sys

from recorder.recover import recover
from replay.info import format_info, log_info
from replay.log import expand_logs
from replay.validate import validate
from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError


def _info_args(p) -> None:
    p.add_argument("file", help="an .mcap log")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")


@verb("log", "info", help="Print a human summary of a log: channels, counts, duration, metadata", args=_info_args)
def info(args) -> int:
    summary = log_info(args.file)
    print(json.dumps(summary, indent=2) if args.json else format_info(summary))
    return 0


def _validate_args(p) -> None:
    p.add_argument("files", nargs="+", help=".mcap logs or directories holding them")
    p.add_argument("--json", action="store_true", help="print problems as JSON")


@verb("log", "validate", help="Check every message against its schema and the log invariants (exit 1 if any "
      "problem)", args=_validate_args)
def validate_cmd(args) -> int:
    paths = expand_logs(args.files)
    if not paths:
        raise VPTwinError(f"no .mcap files in {' '.join(args.files)}")
    all_problems = []
    for path in paths:
        problems = validate(path)
        all_problems.extend(problems)
        if not args.json:
            for problem in problems:
                print(problem)
    if args.json:
        print(json.dumps({"files": len(paths), "problems": [
            {"path": str(p.path), "topic": p.topic, "index": p.index, "message": p.message} for p in all_problems]},
            indent=2))
    bad = len({p.path for p in all_problems})
    print(f"{len(paths) - bad} of {len(paths)} file(s) valid, {len(all_problems)} problem(s)", file=sys.stderr)
    return 1 if all_problems else 0


def _recover_args(p) -> None:
    p.add_argument("input", help="an unfinished or damaged .mcap (e.g. a .mcap.partial left by a crash)")
    p.add_argument("output", help="where to write the recovered log")
    p.add_argument("--overwrite", action="store_true")


@verb("log", "recover", help="Write a valid log with every complete chunk of a crashed recording", args=_recover_args)
def recover_cmd(args) -> int:
    report = recover(args.input, args.output, overwrite=args.overwrite)
    print(report.summary_line(args.input, args.output))
    return 0
