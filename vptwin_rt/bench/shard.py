"""`vptwin shard`: pack one bench run's results into a shard folder that is committed and assembled later.

A shard is what `results/bench-small/<family>/` holds: the metric tables (`evaluator.shards`), the run's steps
with their wall times and code versions, the sha256 of every episode it recorded (a fresh set-up that records
the same family and seed makes the same bytes: tests/test_recording_hashes.py), the run's own report, and
`shard.json` with the command, the code version, the hashes of the source files that produce or score the
results (the import closure of the steps' verbs) and the library versions. `vptwin report --shards` assembles
shards and flags those whose code differs where it counts.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from evaluator.shards import export_tables, write_facts
from schemas.artifacts import is_derived
from vptwin_rt.bench.protocol import Layout
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import file_sha256
from vptwin_rt.provenance import code_version, import_closure, library_versions, source_manifest

# What produces or scores a bench's results: the modules of the verbs its steps run, the protocol, the
# assembly. Everything they import counts; the rest of the tree (the runtime, the bus, the viewers) does not.
PRODUCING_MODULES = (
    "vptwin_rt.verbs.record", "vptwin_rt.verbs.twin", "vptwin_rt.verbs.train", "vptwin_rt.verbs.evaluate",
    "vptwin_rt.verbs.plan", "vptwin_rt.bench.protocol", "vptwin_rt.bench.shard", "evaluator.shards",
    "evaluator.report", "evaluator.plots",
)
NUMERICS = ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "VPTWIN_NATIVE_NUMERICS")


def pack(bench_out: Path, out: Path) -> dict:
    """Write the shard of the bench run in `bench_out` to `out` (replacing an older one whole); its facts."""
    layout = Layout(Path(bench_out))
    facts_in = _read_json(layout.facts, "the bench's run facts (written when `vptwin bench` starts)")
    steps = _read_json(layout.steps_file, "the bench's step list")
    if not layout.db.is_file():
        raise VPTwinError(f"{layout.db}: no such database (the bench's eval step has not run)")
    out = Path(out)
    partial = out.with_name(out.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        counts = export_tables(layout.db, partial, root=layout.root)
        if layout.report.is_dir():
            shutil.copytree(layout.report, partial / "report")
        recordings = {p.name: file_sha256(p) for p in sorted(layout.real.glob("*.mcap")) if not is_derived(p)}
        step_codes = sorted({v.strip() for r in steps for v in str(r.get("code") or "unrecorded").split(",")})
        facts = {**facts_in, "code_version": code_version(), "step_codes": step_codes,
                 "sources": source_manifest(import_closure(PRODUCING_MODULES)), "libraries": library_versions(),
                 "numerics": {k: os.environ.get(k) for k in NUMERICS}, "recordings": recordings, "tables": counts,
                 "steps": steps}
        write_facts(partial, facts)
        old = out.with_name(out.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        if out.exists():
            out.rename(old)
        partial.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return facts


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise VPTwinError(f"{path}: no such file ({what})") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise VPTwinError(f"{path}: unreadable ({what}): {exc}") from None
