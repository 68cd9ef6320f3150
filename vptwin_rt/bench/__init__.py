"""The bench: the paper's video-prediction protocol on the proxy-real world as one resumable pipeline.

`plan` holds the scales, `protocol` the steps (each a verb's config), `executor` runs them, with `cache` (the
content keys and stamps that say a step is done).
`run_bench` is what `vptwin bench` and `vptwin demo` call.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import TextIO

from recorder.signals import graceful_termination
from vptwin_rt.bench.plan import get_scale
from vptwin_rt.device import resolve_device
from vptwin_rt.errors import VPTwinError


def run_bench(scale_name: str, out: Path, *, families: tuple[str, ...] | None = None, dry_run: bool = False,
              planner_trials: int = 0, recording: bool = False, stream: TextIO | None = None,
              threads: int | None = None, train_seeds: tuple[int, ...] | None = None, jobs: int = 1,
              command_line: str = "", device: str = "cpu") -> int:
    """Run (or with `dry_run` print and check) the bench of `scale_name` into `out`; returns 0.
    `train_seeds` replaces the scale's training seeds (the demo trains one); `command_line`: the command that
    asked for it (its shard names it); `device`: where the steps run their networks (`--device`)."""
    # the CLI's configs import this package (its `plan`): the protocol loads only when a bench runs
    from vptwin_rt.bench.protocol import Bench, check_config  # lazy: torch

    stream = stream or sys.stdout

    def echo(line: str) -> None:
        print(line, file=stream, flush=True)

    if Path(out).exists() and not Path(out).is_dir():
        raise VPTwinError(f"--out {out}: exists and is not a directory")
    scale = get_scale(scale_name, families)
    if train_seeds is not None:
        scale = replace(scale, train_seeds=tuple(train_seeds))
    resolve_device(device)  # a GPU that is not there: one line before the first step
    bench = Bench(scale, Path(out), planner_trials=planner_trials, recording=recording, echo=echo, threads=threads,
                  jobs=jobs, command_line=command_line, device=device)
    echo(f"bench scale {scale.name}: families {', '.join(scale.families)}; settings {', '.join(scale.settings)}; "
         f"{scale.size} px, {scale.seeds} rollout seeds, config {scale.config}, "
         f"{scale.stage1_steps} + {scale.stage2_steps} steps, training seeds {list(scale.train_seeds)} "
         f"({', '.join(scale.ablation_families)}; seed 0 elsewhere)"
         + (f"; training steps {jobs} at a time" if jobs > 1 else "") + (f"; on {device}" if device != "cpu" else ""))
    # SIGTERM (a `kill`, a job scheduler, a session's end) unwinds like Ctrl-C, so the training steps running
    # beside this process are stopped with it instead of going on as orphans that a resumed run would race.
    if not dry_run:
        bench.write_facts()
    with graceful_termination():
        result = bench.run(dry_run=dry_run)
    if dry_run:
        check_config(scale, echo, device)
        echo(f"\n{len(result.steps)} steps planned (per-episode steps run on the episodes recorded first)")
        return 0
    count = {status: sum(r.status == status for r in result.steps) for status in ("ran", "cached", "empty")}
    echo(f"\nbench finished in {result.seconds:.0f} s: {count['ran']} step(s) ran, {count['cached']} cached, "
         f"{count['empty']} without episodes; report: {bench.layout.report / 'report.md'}")
    report = bench.layout.report / "report.md"
    if report.is_file():
        goals = [line for line in report.read_text().splitlines() if line.startswith("- ") and "**" in line
                 and line.rstrip().endswith(("**met**", "**MISSED**", "**no data**"))]
        for line in goals:
            echo(line.replace("**", ""))
    return 0
