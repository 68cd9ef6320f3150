"""Wall time of a 10-seed rollout bank per episode, per family, on one worker and on two (printed, not asserted).

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_twin.py [--size 64] [--seeds 10] [--families all]

Families with a scripted demonstration bank its recorded actions; the others (no script yet) bank a 45-frame
episode holding the arms at home, which still times the deformable physics and the rendering.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    from replay import open_log
    from vptwin_rt.twin import bank
    from vptwin_rt.twin.demo_logs import record_demo, record_still
    from vptwin_rt.world.demos import SCRIPTS
    from vptwin_rt.world.families import FAMILIES, parse_families

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--families", default="all")
    args = ap.parse_args()
    print(f"{'family':<20}{'frames':>7}{'1 worker s':>12}{'2 workers s':>13}{'speed-up':>10}{'s/seed (2w)':>13}")
    with tempfile.TemporaryDirectory() as tmp:
        for family in parse_families(args.families):
            placement = FAMILIES[family].placements[0]
            path = Path(tmp) / f"{family}.mcap"
            if family in SCRIPTS:
                record_demo(path, family, placement, seed=1, size=args.size)
            else:
                record_still(path, family, placement, seed=1, size=args.size, frames=45)
            n = len(open_log(path).frames()[0])
            times = []
            for workers in (1, 2):
                start = time.perf_counter()
                bank.build_banks([path], "measured-catalog", seeds=args.seeds, workers=workers, overwrite=True,
                                 progress=False)
                times.append(time.perf_counter() - start)
            print(f"{family:<20}{n:>7}{times[0]:>12.1f}{times[1]:>13.1f}{times[0] / times[1]:>9.2f}x"
                  f"{times[1] / args.seeds:>13.2f}")


if __name__ == "__main__":
    main()
