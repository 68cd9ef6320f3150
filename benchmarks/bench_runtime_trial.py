"""A planning trial through the runtime nodes against the same trial in process, same run (printed only).

The nodes (robot, sim pool with one worker, predictor, judge) are started once, outside the timing; each repeat runs
the in-process trial and the bus trial back to back, so the machine's load hits both alike. Per-trial wall
time and, from the trial logs, the substages planned; the goal is bus / in-process <= 1.2x.

    .venv/bin/vptwin record --family grasp_cup --episodes 8 --size 32 --seed 0 --out /tmp/demos
    PYTHONPATH=. .venv/bin/python benchmarks/bench_runtime_trial.py --demos /tmp/demos [--repeats 2] [--seeds 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from vptwin_rt.bus.session import open_session
from vptwin_rt.planner.derive import derive_note, load_strips
from vptwin_rt.planner.trial import run_trials
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.runtime.supervisor import parse_nodes, runtime
from vptwin_rt.runtime.trial import run_bus_trials


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--size", type=int, default=32)
    parser.add_argument("--demos", type=Path, required=True,
                        help="recorded grasp_cup episodes to derive the motion note from (`vptwin record`)")
    args = parser.parse_args()
    note = derive_note(args.demos, "grasp_cup")
    strips = load_strips(args.demos, note)
    local_s, bus_s = [], []
    with tempfile.TemporaryDirectory() as tmp:
        specs = parse_nodes("robot,sim,predictor,judge", predictor="sim-seed0")
        with runtime(specs, [f"unixsock-stream/{tmp}/bench.sock"], "bench", ready_timeout_s=240) as rt, \
                open_session(connect=[rt.endpoint], mode="client"):
            for r in range(args.repeats):
                start = time.perf_counter()
                run_trials("grasp_cup", 1, Path(tmp, f"local{r}"), load_predictor("sim-seed0"), seeds=args.seeds,
                           size=args.size, placement="left", progress=False, note=note, strips=strips)
                local_s.append(time.perf_counter() - start)
                start = time.perf_counter()
                run_bus_trials(rt.endpoint, "bench", "grasp_cup", 1, Path(tmp, f"bus{r}"), seeds=args.seeds,
                               size=args.size, placement="left", note=note, strips=strips)
                bus_s.append(time.perf_counter() - start)
    print(f"grasp_cup trial (placement left, {args.seeds} seeds, {args.size} px), best of {args.repeats}:")
    print(f"  in process        {min(local_s):6.1f} s   (all: {', '.join(f'{s:.1f}' for s in local_s)})")
    print(f"  through the nodes {min(bus_s):6.1f} s   (all: {', '.join(f'{s:.1f}' for s in bus_s)})")
    print(f"  ratio nodes / in process: {min(bus_s) / min(local_s):.2f}x (goal <= 1.2x)")


if __name__ == "__main__":
    main()
