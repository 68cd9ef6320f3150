"""Damaged-log fuzzing at scale: every verb that reads logs, fed damaged copies of a recorded episode.

The same mutations and harness as tests/test_fuzz_logs.py (tests/fuzzing.py), more of them: bit flips, zeroed
ranges, splices, truncation, a scrambled header and damaged payloads behind intact framing. Prints the runs,
the findings (tracebacks, hangs, exit codes other than 0/1) and each verb's exit 0 / exit 1 counts; the first
findings are printed in full. Exit status 1 if anything was found.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_fuzz.py [--mutations 1000] [--heavy 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from tests import fuzzing  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mutations", type=int, default=1000, help="mutations through log info/validate/recover, "
                        "index")
    parser.add_argument("--heavy", type=int, default=200, help="mutations through replay, view, eval, train, "
                        "rollouts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=int, default=120, help="seconds one run may take before it counts as a hang")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        sources = fuzzing.make_sources(work / "src")
        t0 = time.perf_counter()
        cheap = fuzzing.fuzz(sources, work / "cheap", fuzzing.CHEAP_VERBS, args.mutations, args.seed, args.limit)
        heavy = fuzzing.fuzz(sources, work / "heavy", fuzzing.HEAVY_VERBS, args.heavy, args.seed + 1, args.limit)
        seconds = time.perf_counter() - t0
    findings = cheap.findings + heavy.findings
    print(f"log info/validate/recover, index: {args.mutations} mutations, {cheap.line()}")
    print(f"replay, view, eval, train, rollouts: {args.heavy} mutations, {heavy.line()}")
    print(f"total: {cheap.runs + heavy.runs} runs, {len(findings)} findings, {seconds:.0f} s")
    for finding in findings[:5]:
        print("\n" + str(finding))
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
