"""A hand-written MotionNote for tests of the loop and the VLM backend's mechanics (a real note is derived from
recorded demonstrations, tests/test_planner_derive.py)."""

from __future__ import annotations

from vptwin_rt.planner.notes import DemoTrace, DemoWaypoint, MotionNote, Substage, SuccessTest, WaypointRule


def tiny_note(family: str = "grasp_cup", names=("reach", "grasp_lift", "place_release"), placement: str = "center",
              variant: str = "green", arm: str = "right") -> MotionNote:
    stages = tuple(Substage(n, ("MOVE", "HOLD"), (WaypointRule(f"{n}_1", "HOLD", "object"),), f"{n} done", 1.0,
                            SuccessTest("hand_at", f"{n} done", {"spread_m": [0.0, 0.0, 0.0]})) for n in names)
    wp = DemoWaypoint("HOLD", "object", (0.0, 0.0, 0.0), 0.06, 1.0, (0.0, 0.0, 0.0))  # holds: never touches the scene
    demo = DemoTrace("demo.mcap", placement, variant, arm, 15.0, (0.0, 0.0, 0.744), 0.08, (0.0, 0.0, 0.05),
                     ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)), list(range(21)),
                     [(0, 10)] * len(names), [[wp] for _ in names])
    return MotionNote(family, "a test note", "a test reminder", stages, (demo,), ("0" * 16,))
