"""`vptwin demo`: the bench (vptwin_rt/bench/) at its smallest real scale, on one family, as a user types it.

The demo is `vptwin bench --scale small --families grasp_cup` with one training seed, plus a short planning
session and a Rerun recording: record trials from the proxy-real world, build both settings' rollout banks
and counterfactual failures, train VPTwin-Core and the action-only (IWS) baseline from one stage 1, replay
the test episodes through them and the two reference predictors, run the ablations, plan with VPTwin as the
critic and with the simulation-only baseline, score everything into DuckDB, write the report. Each step prints the exact
`vptwin ...` command it runs (in this process), so the demo doubles as a tutorial; a second run redoes
nothing that is done. `--quick` is the micro scale (one small family, 32 px, a handful of training steps).
"""

from __future__ import annotations

import sys

from vptwin_rt.cli import verb
from vptwin_rt.config.bench import DemoConfig
from vptwin_rt.verbs.bench import what_was_asked

DEMO_FAMILY = "grasp_cup"  # the full demo's family (the quick one keeps the micro scale's)
DEMO_TRIALS = {"small": 4, "micro": 1}  # planning trials per planner
# One training seed: the second seed of the bench's ablation families (the spread table) would add two
# stage-2 models and put the demo over 45 minutes on two cores.
DEMO_TRAIN_SEEDS = (0,)


@verb("demo", help="Run the end-to-end demo on the embedded defaults: record, twin rollouts, train, replay, "
      "eval, report", config=DemoConfig)
def demo(c: DemoConfig) -> int:
    from vptwin_rt.bench import run_bench  # lazy: torch

    scale = "micro" if c.quick else "small"
    return run_bench(scale, c.out, families=None if c.quick else (DEMO_FAMILY,),
                     planner_trials=DEMO_TRIALS[scale], recording=True, stream=sys.stdout,
                     train_seeds=DEMO_TRAIN_SEEDS, jobs=c.run.jobs, threads=c.run.threads,
                     command_line=what_was_asked(c), device=c.run.device)
