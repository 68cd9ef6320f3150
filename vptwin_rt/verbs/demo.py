"""`vptwin demo`: the end-to-end pipeline on the embedded defaults, as the sequence of verbs a user would type.

Each step prints the exact `vptwin ...` command it runs (in this process), so the demo doubles as a tutorial:
record trials from the proxy-real world; validate and index them; build the rollout bank and counterfactual
failures in the twin; train VPTwin-Core and the action-only (IWS) baseline for one family; replay the test
episodes through them and through the two reference predictors; run planning trials with VPTwin as the
critic and with the simulation-only baseline; score everything into DuckDB; write the report; save a Rerun
recording to look at.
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
    attempts_per_family: int  # the small multi-family set
    train_family: str
    train_attempts: int  # extra episodes of the trained family
    size: int
    stage1_steps: int
    stage2_steps: int
    seeds: int
    trials: int  # planning trials per planner


FULL = DemoPlan(attempts_per_family=3, train_family="grasp_cup", train_attempts=30, size=128,
                stage1_steps=1000, stage2_steps=1500, seeds=10, trials=4)
QUICK = DemoPlan(attempts_per_family=1, train_family="grasp_cup", train_attempts=10, size=64,
                 stage1_steps=30, stage2_steps=30, seeds=3, trials=1)
QUICK_FAMILIES = "grasp_cup,open_close_drawer"


def steps(out: Path, plan: DemoPlan, quick: bool) -> list[tuple[str, list[str]]]:
    real, db, models, preds = out / "real", out / "metrics.duckdb", out / "models", out / "predictions"
    trials = out / "trials"
    family = plan.train_family
    core, iws = models / f"{family}-vptwin", models / f"{family}-iws"
    families = QUICK_FAMILIES if quick else "all"
    size = ["--size", str(plan.size)]
    train = ["--family", family, "--logs", str(real), "--quiet"]
    replays = [
        ("vptwin", str(core)), ("iws", str(iws)), ("copy-last", "copy-last"), ("sim-seed0", "sim-seed0"),
    ]
    return [
        ("record a small multi-family set of trials from the proxy-real world",
         ["record", "--family", families, "--episodes", str(plan.attempts_per_family), "--out", str(real), *size,
          "--seed", "0"]),
        (f"record more {family} trials to train on",
         ["record", "--family", family, "--episodes", str(plan.train_attempts), "--out", str(real), *size,
          "--seed", "1"]),
        ("check every message against its schema", ["log", "validate", str(real)]),
        ("build the rollout bank: the recorded actions replayed in randomized twins",
         ["rollouts", str(real), "--setting", "measured-catalog", "--seeds", str(plan.seeds)]),
        ("synthesize counterfactual failures (grasp, drawer never-open / fail-close)",
         ["failures", str(real), "--out", str(out / "failures")]),
        ("index every log into DuckDB", ["index", str(out), "--db", str(db)]),
        ("query the index with SQL",
         ["sql", "SELECT family, kind, split, count(*) AS logs, sum(n_frames) AS frames FROM episodes "
                 "GROUP BY ALL ORDER BY family, kind, split", "--db", str(db)]),
        ("train stage 1 (encoder + consistency decoder)",
         ["train", "--stage", "1", *train, "--out", str(core), "--steps", str(plan.stage1_steps)]),
        ("train stage 2 of VPTwin-Core (conditioned on the rollouts)",
         ["train", "--stage", "2", *train, "--out", str(core), "--context", "sim",
          "--steps", str(plan.stage2_steps)]),
        ("train stage 2 of the action-only baseline (IWS), on the same stage 1",
         ["train", "--stage", "2", *train, "--out", str(iws), "--context", "none", "--stage1", str(core),
          "--steps", str(plan.stage2_steps)]),
        *[(f"replay the {family} test episodes through {name}",
           ["replay", str(real), "--predictor", spec, "--name", name, "--out", str(preds), "--split", "test"])
          for name, spec in replays],
        *[(f"plan {plan.trials} {family} trials with the {planner} planner in critic mode (execute even when rejected)",
           ["plan", "--family", family, "--trials", str(plan.trials), "--critic", "--planner", planner,
            "--predictor", str(core), "--size", str(plan.size), "--seeds", str(plan.seeds), "--seed", "0",
            "--out", str(trials / planner)])
          for planner in ("vptwin", "sim-only")],
        ("score the predictions and the planners' critics into DuckDB (FID/FVD/LPIPS skipped unless their weights "
         "are installed)", ["eval", str(preds), str(trials), "--db", str(db), "--skip-unavailable"]),
        ("compare the models with SQL",
         ["sql", "SELECT model, count(*) AS episodes, round(avg(psnr), 2) AS psnr, round(avg(ssim), 3) AS ssim "
                 "FROM episode_metrics WHERE horizon = 'full' GROUP BY model ORDER BY psnr DESC", "--db", str(db)]),
        ("write the report (Markdown tables + PNG plots)", ["report", "--db", str(db), "--out", str(out / "report")]),
        ("save a Rerun recording of the test episodes and their predictions",
         ["view", str(preds), "--save", str(out / "demo.rrd")]),
    ]


def _args(p) -> None:
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="directory for every demo output")
    p.add_argument("--quick", action="store_true",
                   help="a small, fast run (two families, 64 px, a few training steps) to see every step work")


@verb("demo", help="Run the end-to-end demo on the embedded defaults: record, twin rollouts, train, replay, "
      "eval, report", args=_args)
def demo(args) -> int:
    from vptwin_rt.cli import main

    plan = QUICK if args.quick else FULL
    args.out.mkdir(parents=True, exist_ok=True)
    all_steps = steps(args.out, plan, args.quick)
    started = time.monotonic()
    for number, (title, argv) in enumerate(all_steps, start=1):
        print(f"\n== [{number}/{len(all_steps)}] {title}\n$ vptwin {shlex.join(argv)}", flush=True)
        step_start = time.monotonic()
        code = main(argv)
        if code != 0:
            raise VPTwinError(f"step {number} (`vptwin {argv[0]}`) failed with exit code {code}")
        print(f"   ({time.monotonic() - step_start:.0f} s)", flush=True)
    print(f"\ndemo finished in {time.monotonic() - started:.0f} s; the report is {args.out / 'report'}/report.md",
          file=sys.stderr)
    return 0
