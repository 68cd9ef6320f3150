"""Measured success rate of the scripted demonstrations on the proxy-real world, per family and placement.

Each (family, placement) runs seeds F..F+N-1 (--first-seed F, default 0; variant cycling with the seed, as
tests/test_world_demos.py does); the outcome is the family's check in vptwin_rt/world/outcomes.py, after the
operator's fixes (demos.CORRECTIONS; "mended": successes that needed one). Printed, never asserted.

Run: .venv/bin/python benchmarks/demo_success_rates.py [--seeds 4] [--first-seed 0] [--families all] [--size 32]
     [--jobs 1] [--placements left,right]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "egl")

from vptwin_rt.world.demos import run_demo  # noqa: E402
from vptwin_rt.world.families import FAMILIES, parse_families  # noqa: E402


def one_trial(job: tuple[str, str, int, int]) -> tuple[str, str, int, bool, str, float, int]:
    family, placement, seed, size = job
    variant = FAMILIES[family].variants[seed % len(FAMILIES[family].variants)]
    t = time.perf_counter()
    ep = run_demo(family, placement, variant, seed=seed, size=size)
    elapsed = time.perf_counter() - t
    return family, placement, seed, ep.outcome.success, ep.outcome.failure_mode, elapsed, ep.corrections


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=4, help="seeded trials per placement")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (a held-out range after a fix)")
    p.add_argument("--families", default="all", help="'all' or a comma list")
    p.add_argument("--size", type=int, default=32, help="frame width = height (small frames save render time)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes")
    p.add_argument("--placements", default="", help="a comma list to run only those placements (default: every one)")
    args = p.parse_args()
    only = set(filter(None, args.placements.split(",")))
    families = parse_families(args.families)
    unknown = only - {pl for f in families for pl in FAMILIES[f].placements}
    if unknown:
        names = ", ".join(sorted(unknown))
        print(f"--placements: {names} is not a placement of {', '.join(families)}", file=sys.stderr)
        return 2
    jobs = [
        (f, pl, s, args.size)
        for f in families
        for pl in FAMILIES[f].placements
        if not only or pl in only
        for s in range(args.first_seed, args.first_seed + args.seeds)
    ]
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(one_trial, jobs))
    else:
        results = [one_trial(j) for j in jobs]
    wall = time.perf_counter() - t0

    print(f"{'family':20s} {'placement':10s} {'success':>9s} {'rate':>6s}  {'s/episode':>9s}  {'mended':>6s}  failures")
    by_family: dict[str, list[bool]] = {}
    for family in dict.fromkeys(r[0] for r in results):
        for placement in FAMILIES[family].placements:
            rows = [r for r in results if r[0] == family and r[1] == placement]
            if not rows:
                continue
            ok = [r[3] for r in rows]
            by_family.setdefault(family, []).extend(ok)
            modes = Counter(r[4] for r in rows if not r[3])
            seeds = {m: [r[2] for r in rows if not r[3] and r[4] == m] for m in modes}  # to replay a failure
            secs = sum(r[5] for r in rows) / len(rows)
            fails = ", ".join(f"{m} x{n} (seeds {','.join(map(str, seeds[m]))})" for m, n in modes.items()) or "-"
            rate = sum(ok) / len(ok)
            mended = sum(r[3] and r[6] > 0 for r in rows)  # successes that needed the operator's fix
            print(f"{family:20s} {placement:10s} {sum(ok):4d}/{len(ok):<4d} {rate:6.0%}  {secs:9.1f}  {mended:6d}  "
                  f"{fails}")
    print()
    for family, ok in by_family.items():
        print(f"{family:20s} {'all':10s} {sum(ok):4d}/{len(ok):<4d} {sum(ok) / len(ok):6.0%}")
    print(f"\n{len(results)} episodes at {args.size}x{args.size} px in {wall:.0f} s wall, {args.jobs} process(es)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
