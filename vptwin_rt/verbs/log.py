"""`vptwin log info|validate|recover`: look at, check and salvage single log files."""

from __future__ import annotations

import json
import sys

from recorder.recover import recover
from replay.info import format_info, log_info
from replay.validate import validate
from vptwin_rt.cli import verb
from vptwin_rt.config.log import LogInfoConfig, LogRecoverConfig, LogValidateConfig


@verb("log", "info", help="Print a human summary of a log: channels, counts, duration, metadata", config=LogInfoConfig)
def info(c: LogInfoConfig) -> int:
    summary = log_info(c.file)
    print(json.dumps(summary, indent=2) if c.json else format_info(summary))
    return 0


@verb("log", "validate", help="Check every message against its schema and the log invariants (exit 1 if any "
      "problem)", config=LogValidateConfig)
def validate_cmd(c: LogValidateConfig) -> int:
    paths = c.paths()
    all_problems = []
    for path in paths:
        problems = validate(path)
        all_problems.extend(problems)
        if not c.json:
            for problem in problems:
                print(problem)
    if c.json:
        print(json.dumps({"files": len(paths), "problems": [
            {"path": str(p.path), "topic": p.topic, "index": p.index, "message": p.message} for p in all_problems]},
            indent=2))
    bad = len({p.path for p in all_problems})
    print(f"{len(paths) - bad} of {len(paths)} file(s) valid, {len(all_problems)} problem(s)", file=sys.stderr)
    return 1 if all_problems else 0


@verb("log", "recover", help="Write a valid log with every complete chunk of a crashed recording",
      config=LogRecoverConfig)
def recover_cmd(c: LogRecoverConfig) -> int:
    report = recover(c.input, c.output, overwrite=c.overwrite)
    print(report.summary_line(c.input, c.output))
    return 0
