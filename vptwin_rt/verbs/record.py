"""`vptwin record`: scripted demonstrations from the proxy-real world into typed MCAP logs."""

from __future__ import annotations

import json

from vptwin_rt.cli import verb
from vptwin_rt.config.record import RecordConfig


@verb("record", help="Record scripted demonstrations from the proxy-real world (kept = verified successes)",
      config=RecordConfig)
def record_cmd(c: RecordConfig) -> int:
    from vptwin_rt.world.families import parse_families  # lazy: mujoco
    from vptwin_rt.world.record import record  # lazy: mujoco, pinocchio, scipy

    summary = record(
        parse_families(c.family),
        c.episodes,
        c.out,
        placement=c.placement,
        seed=c.seed,
        size=c.size,
        progress=True,
        gap=c.gap,
    )
    if c.json:
        print(json.dumps(summary.as_dict(), indent=2))
    else:
        print(f"kept {len(summary.kept)} of {summary.attempts} episodes in {c.out}")
        for reason, n in sorted(summary.rejected.items()):
            print(f"  rejected {n}: {reason}")
    return 0
