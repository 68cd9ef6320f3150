"""`vptwin demo`: the end-to-end pipeline on the embedded defaults, as the sequence of verbs a user would type.

Each step prints the exact `vptwin ...` command it runs (in this process), so the demo doubles as a tutorial:
record trials from the proxy-real world, validate and index them, query the index with SQL.
"""

from __future__ import annotations

import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True)
class DemoPlan:
    families: str
    episodes: int  # attempts per family
    size: int


FULL = DemoPlan(families="all", episodes=4, size=128)
QUICK = DemoPlan(families="grasp_cup,open_close_drawer", episodes=2, size=64)


def steps(out: Path, plan: DemoPlan) -> list[tuple[str, list[str]]]:
    real, db = out / "real", out / "index.duckdb"
    return [
        ("record trials from the proxy-real world",
         ["record", "--family", plan.families, "--episodes", str(plan.episodes), "--out", str(real),
          "--size", str(plan.size), "--seed", "0"]),
        ("check every message against its schema", ["log", "validate", str(real)]),
        ("index the logs into DuckDB", ["index", str(out), "--db", str(db)]),
        ("query the index with SQL",
         ["sql", "SELECT family, split, count(*) AS episodes, sum(n_frames) AS frames, "
                 "round(avg(duration_s), 1) AS mean_s FROM episodes GROUP BY family, split ORDER BY family, split",
          "--db", str(db)]),
    ]


def _args(p) -> None:
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="directory for every demo output")
    p.add_argument("--quick", action="store_true", help="a smaller run (two families, 64 px) for a fast look")


@verb("demo", help="Run the end-to-end demo on the embedded defaults (record, validate, index, query...)",
      args=_args)
def demo(args) -> int:
    from vptwin_rt.cli import main

    plan = QUICK if args.quick else FULL
    args.out.mkdir(parents=True, exist_ok=True)
    all_steps = steps(args.out, plan)
    started = time.monotonic()
    for number, (title, argv) in enumerate(all_steps, start=1):
        print(f"\n== [{number}/{len(all_steps)}] {title}\n$ vptwin {shlex.join(argv)}", flush=True)
        code = main(argv)
        if code != 0:
            raise VPTwinError(f"step {number} (`vptwin {argv[0]}`) failed with exit code {code}")
    print(f"\ndemo finished in {time.monotonic() - started:.0f} s; outputs in {args.out}/", file=sys.stderr)
    return 0
