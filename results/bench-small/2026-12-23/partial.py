"""The small bench's steps that the critic table needs, run first through the Bench class (the same stamps a full
`vptwin bench` run makes and finds done): grasp_cup's models (already trained), open_close_drawer's failure-aware
model beside the planners, grasp_cup's replays, eval, report. Run in /work/exp; the bench folder is bench8."""
import sys
from pathlib import Path

from recorder.signals import graceful_termination
from vptwin_rt.bench.plan import get_scale
from vptwin_rt.bench.protocol import Bench

DRAWER_FM = "train/open_close_drawer/vlm-authored/failmix-s0"
BLOCK = [DRAWER_FM, "plan/grasp_cup/vptwin", "plan/open_close_drawer/vptwin", "plan/grasp_cup/sim-only",
         "plan/open_close_drawer/sim-only", "train-policy/grasp_cup", "plan/grasp_cup/open-loop",
         "train-policy/open_close_drawer", "plan/open_close_drawer/open-loop"]


class Partial(Bench):
    def steps(self):
        every = super().steps()
        by = {s.id: s for s in every}
        up = [s for s in every if s.id.startswith(("record/", "rollouts/", "failures"))
              or s.id.endswith("/stage1") or s.id.startswith("train/grasp_cup/")]
        replays = [s for s in every if s.id.startswith("replay/") and "/grasp_cup/" in s.id]
        return up + [by[i] for i in BLOCK] + replays + [by["eval"], by["report"]]


bench = Partial(get_scale("small", ("grasp_cup", "open_close_drawer")), Path("/work/exp/bench8"), planner_trials=30,
                jobs=2)
with graceful_termination():
    result = bench.run()
print(f"partial run: {result.seconds:.0f} s")
sys.exit(0)
