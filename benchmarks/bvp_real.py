"""b_vp on the camera's own frames: every substage of recorded successful demonstrations, judged as the planner
judges a prediction (printed only; docs/planner.md).

A cue that rejects what the real camera shows for a successful step rejects every faithful prediction of it:
this is the check that the judge's pixel tests hold on real frames before any model is involved. For each
recorded episode of the family that succeeded (the train split by default, the one the motion note comes
from), the six substages are cut as `planner.derive` cuts them, the stills at 0, 20, ..., 100 % of each are
taken from the recorded frames, and `judge.vp_check` reads them with the planner's arguments: the slot's
marker, the object's own resting place after the held moves as the goal, the catalog drawer, I0.

    .venv/bin/vptwin record --family open_close_drawer --episodes 28 --size 64 --out REAL
    PYTHONPATH=. .venv/bin/python benchmarks/bvp_real.py REAL --family open_close_drawer [--split train]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from replay import open_log
from vptwin_rt.planner import judge as J
from vptwin_rt.planner.derive import OBJECT_KIND, TEST_KINDS, trace_episode
from vptwin_rt.twin import author as A
from vptwin_rt.world import objects as O
from vptwin_rt.world import rig


def judge_episode(path: Path) -> list[tuple[str, J.Check, list[float]]]:
    """(substage name, b_vp's check, tray cover of the stills (drawer) or vacated share (grasp)) per substage."""
    with open_log(path) as log:
        meta = log.meta
        _, frames = log.frames()
        _, names, pos, _ = log.object_poses()
    trace, stage_names = trace_episode(path)
    kind = OBJECT_KIND[meta.family]
    obj = pos[:, names.index(kind)]
    plan = A.catalog_plan(meta.episode_id, meta.family, meta.placement, meta.variant)
    drawer = next((o for o in plan.seed(0)[1] if isinstance(o, O.Drawer)), None)
    slot_xy = np.asarray(rig.MARKERS[meta.placement], float)
    goal_xy = obj[trace.substage_frames[3][1], :2]
    out = []
    for index, (test, (a, b)) in enumerate(zip(TEST_KINDS, trace.substage_frames, strict=True)):
        stills = J.stills_of(frames[a], frames[a + 1:b + 1])  # as the planner takes a prediction's
        check = J.vp_check(meta.family, test, stills, slot_xy, goal_xy, drawer, contact=index == 1, i0=frames[0])
        cue = ([J.tray_cover(s, drawer) for s in stills] if drawer is not None
               else [J.vacated(s, goal_xy) for s in stills])
        out.append((stage_names[index], check, cue))
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("demos", type=Path, help="folder of recorded episodes (vptwin record --out)")
    parser.add_argument("--family", required=True, choices=sorted(OBJECT_KIND))
    parser.add_argument("--split", default="train")
    args = parser.parse_args()
    rejected: dict[str, int] = {}
    judged = 0
    for path in sorted(args.demos.glob(f"{args.family}-*.mcap")):
        if ".rollouts-" in path.name or ".pred-" in path.name:
            continue
        with open_log(path) as log:
            if log.meta.split != args.split or log.meta.outcome != "success":
                continue
        judged += 1
        row = []
        for name, check, cue in judge_episode(path):
            row.append(f"{name} {'ok' if check.ok else 'NO'} " + " ".join(f"{c:.2f}" for c in cue))
            if not check.ok:
                rejected[name] = rejected.get(name, 0) + 1
                print(f"  {path.name}: {name} rejected: {check.text}")
        print(f"{path.name:50s} | " + " | ".join(row))
    print(f"{judged} successful {args.split} episodes; b_vp rejected on the real frames: "
          + (", ".join(f"{k} {v}/{judged}" for k, v in rejected.items()) or "none"))


if __name__ == "__main__":
    main()
