"""`vptwin plan`: staged Real-Sim-Real planning trials on the proxy-real world, one typed log per trial."""

from __future__ import annotations

import json

from vptwin_rt.cli import verb
from vptwin_rt.config.plan import PlanConfig


@verb("plan", help="Plan and execute trials with the staged Real-Sim-Real planner (or the sim-only or open-loop "
                 "policy baseline)",
      config=PlanConfig)
def plan_cmd(c: PlanConfig) -> int:
    from vptwin_rt.planner.run import run_plan, summary_text  # lazy: cv2, mujoco, pinocchio, pxr, scipy

    summary = run_plan(c)
    print(json.dumps(summary, indent=2) if c.json else summary_text(c, summary))
    return 0
