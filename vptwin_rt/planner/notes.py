"""Motion notes and substage specifications — the data types of CachedMotionAndStages, no values.

A `MotionNote` is what `planner.derive` writes from a family's recorded training demonstrations (or what the
VLM's two cached passes would write): prose, a planner reminder, six `Substage`s (allowed primitives, ordered
waypoint rules without metres, a local `SuccessTest`, a duration hint) and one `DemoTrace` per demonstration —
the teleop strip (21 still indices), the substage frame ranges, and each substage's waypoints relative to the
object in the heading frame, which PROPOSE reads for the demo that matches the scene (MatchDemo).
No planner module holds per-family metres: they are all in the traces, derived from logs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vptwin_rt.world import rig


@dataclass(frozen=True)
class WaypointRule:
    role: str
    primitive: str  # MOVE | GRIP | RELEASE | HOLD | HOME
    where: str  # "object" (relative to the object's start), "held" (object-anchored), "fingertip" (relative)


@dataclass(frozen=True)
class SuccessTest:
    kind: str  # hand_at | object_moved | object_at | released | withdrawn (planner.judge implements them)
    text: str
    params: dict = field(default_factory=dict)  # derived numbers (metres) the test compares against


@dataclass(frozen=True)
class Substage:
    name: str
    primitives: tuple[str, ...]
    waypoints: tuple[WaypointRule, ...]
    success: str  # the local test in words
    duration_s: float  # duration hint (mean over the demos)
    test: SuccessTest | None = None


@dataclass(frozen=True)
class DemoWaypoint:
    kind: str  # the phase's primitive
    frame: str  # see WaypointRule.where
    rel: tuple[float, float, float]  # metres in the heading frame (see planner.derive)
    jaw: float  # commanded jaw opening at the phase's end (m)
    duration_s: float
    object_disp: tuple[float, float, float]  # the object's displacement from its start at the phase's end


@dataclass(frozen=True)
class DemoTrace:
    episode: str
    placement: str
    variant: str
    arm: str
    fps: float
    object_start: tuple[float, float, float]
    open_jaw: float
    grip_offset: tuple[float, float, float]  # fingertip - object at contact, heading frame
    wrist_rel: tuple  # 3x3: the wrist rotation at contact in the heading frame
    strip: list[int]  # frame indices of the 21 teleop stills
    substage_frames: list  # per substage (first frame, last frame)
    waypoints: list  # per substage: list[DemoWaypoint]
    final_tilt_deg: float = 0.0


@dataclass(frozen=True)
class MotionNote:
    family: str
    text: str
    reminder: str
    substages: tuple[Substage, ...]
    demos: tuple[DemoTrace, ...] = ()
    demo_hashes: tuple[str, ...] = ()


def heading_frame(arm: str, object_xyz) -> np.ndarray:
    """3x3 with columns: along (arm base -> object, horizontal), left of it, up. A rig convention."""
    h = np.asarray(object_xyz, float)[:2] - np.asarray(rig.ARM_BASES[arm][:2])
    h = h / np.linalg.norm(h)
    return np.array([[h[0], -h[1], 0.0], [h[1], h[0], 0.0], [0.0, 0.0, 1.0]])


def note_from_dict(doc: dict) -> MotionNote:
    """Rebuild a MotionNote from its cached JSON (dataclasses.asdict of the note)."""
    subs = tuple(Substage(s["name"], tuple(s["primitives"]), tuple(WaypointRule(**w) for w in s["waypoints"]),
                          s["success"], float(s["duration_s"]), SuccessTest(**s["test"]) if s["test"] else None)
                 for s in doc["substages"])
    demos = []
    for d in doc["demos"]:
        wps = [[DemoWaypoint(w["kind"], w["frame"], tuple(w["rel"]), w["jaw"], w["duration_s"],
                             tuple(w["object_disp"])) for w in stage] for stage in d["waypoints"]]
        demos.append(DemoTrace(**{**d, "waypoints": wps, "object_start": tuple(d["object_start"]),
                                  "grip_offset": tuple(d["grip_offset"]),
                                  "wrist_rel": tuple(map(tuple, d["wrist_rel"])),
                                  "substage_frames": [tuple(b) for b in d["substage_frames"]]}))
    return MotionNote(doc["family"], doc["text"], doc["reminder"], subs, tuple(demos), tuple(doc["demo_hashes"]))
