"""Seconds per substage attempt of the staged VPTwin planner (printed only; issue 11's goal: <= 5 s on 2 cores).

One attempt is what the planner does for each candidate of a substage: ACTION-IK of its waypoints, the twin's
seed rollouts (rendered), the video prediction over them and the judge. The script runs ordinary critic-mode
trials (`planner.trial.run_trials`, the offline backend) and times each of the four parts by wrapping the
functions the planning loop calls; proposal and refinement are the remainder of the trial's wall time.

    .venv/bin/vptwin record --family grasp_cup --episodes 28 --size 64 --seed 0 --out D   # (or a bench's real/)
    PYTHONPATH=. .venv/bin/python benchmarks/bench_substage.py --demos D --predictor CKPT --family grasp_cup \
        [--trials 2] [--seeds 10] [--size 64] [--threads 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

import vptwin_rt.planner.loop as loop
from vptwin_rt.planner.backend import OfflineBackend
from vptwin_rt.planner.derive import derive_note, load_strips
from vptwin_rt.planner.trial import run_trials
from vptwin_rt.planner.twin import TwinRollouts
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig

PARTS = ("ik", "rollouts", "predict", "judge")


def timed(seconds: dict[str, list[float]], part: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            seconds[part].append(time.perf_counter() - start)
    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--demos", type=Path, required=True, help="recorded episodes of the family (motion note)")
    parser.add_argument("--predictor", required=True, help="a trained VPTwin-Core checkpoint of the family")
    parser.add_argument("--family", default="grasp_cup")
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    note = derive_note(args.demos, args.family)
    strips = load_strips(args.demos, note)
    predictor = load_predictor(args.predictor)
    seconds: dict[str, list[float]] = defaultdict(list)
    loop.action_ik = timed(seconds, "ik", loop.action_ik)
    loop.predict = timed(seconds, "predict", loop.predict)
    TwinRollouts.rollout = timed(seconds, "rollouts", TwinRollouts.rollout)
    backend = OfflineBackend({arm: ikm.ArmKinematics(arm) for arm in rig.ARMS})
    backend.judge = timed(seconds, "judge", backend.judge)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_trials(args.family, args.trials, Path(tmp), predictor, critic=True, seeds=args.seeds, size=args.size,
                   backend=backend, progress=False, note=note, strips=strips)
        wall = time.perf_counter() - start
    attempts = len(seconds["judge"])
    per = {part: sum(seconds[part]) / attempts for part in PARTS}
    print(f"{args.family}: {args.trials} critic-mode trial(s), {attempts} substage attempts, {args.seeds} seeds, "
          f"{args.size} px, {args.threads} thread(s), offline backend; {wall:.1f} s in all")
    for part in PARTS:
        print(f"  {part:9s} {per[part]:7.3f} s per attempt")
    total = sum(per.values())
    print(f"  {'attempt':9s} {total:6.2f} s per attempt (goal <= 5 s); the rest of the trial "
          f"(propose, refine, setup, logs) {(wall / attempts) - total:.2f} s per attempt")


if __name__ == "__main__":
    main()
