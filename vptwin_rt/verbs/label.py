"""`vptwin label`: the outcome and the layout of a log whose robot measured no object poses."""

from __future__ import annotations

import json

from vptwin_rt.cli import verb
from vptwin_rt.config.label import LabelConfig
from vptwin_rt.world import label as L


@verb("label", help="Label a log's outcome (success or failure, by the operator or the VLM) or its layout",
      config=LabelConfig)
def label_cmd(c: LabelConfig) -> int:
    label = None
    if c.success or c.failure:
        label = L.operator_label(c.success, c.by, failure_mode=c.failure_mode, reason=c.reason, trial_id=c.trial)
    elif c.vlm:
        from vptwin_rt.planner.vlm import VLMOutcomeJudge  # lazy: cv2, mujoco, pinocchio

        judge = VLMOutcomeJudge(c.vlm_backend.chat())
        label = L.judge_log(judge, c.log, c.trial)
    meta, decided = L.label_log(c.log, label, placement=c.placement, variant=c.variant,
                                calls=judge.take_calls() if c.vlm else [])
    if c.json:
        print(json.dumps({"log": c.log, "trials": decided, **meta.to_wire()}, indent=2))
        return 0
    said = [f"{label.outcome}{' (' + label.failure_mode + ')' if label.failure_mode else ''}, by {label.by} "
            f"{label.labeller}" + (f" ({label.reason})" if c.vlm and label.reason else "")] if label else []
    said += [f"trials {', '.join(decided)}"] if decided else []
    said += [f"layout {meta.placement} ({meta.variant})"] if c.placement or c.variant else []
    print(f"{c.log}: " + "; ".join(said))
    return 0
