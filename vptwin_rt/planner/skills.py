"""Symbolic plans and the geometric `where` rules of the motion notes, evaluated in the world frame.

A `SymbolicPlan` is what PROPOSE / REFINE write: one substage's ordered waypoints (role, primitive, TCP target,
wrist rotation, jaw, duration) plus what they came from. `demo_waypoints` re-anchors the matched demonstration's
substage on the scene, with metres from the reconstructed slot (first substage) and from the committed seed-0
twin state (later substages), as the paper's appendix prescribes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas import messages as m
from vptwin_rt.planner.notes import DemoTrace, heading_frame
from vptwin_rt.world import rig


@dataclass
class Waypoint:
    role: str
    primitive: str
    arm: str
    jaw: float
    duration_s: float
    pos: np.ndarray | None = None  # world TCP target; None: HOME (a joint target), or a HOLD after it
    rot: np.ndarray | None = None

    def text(self) -> str:
        if self.pos is None:
            where = "q=HOME" if self.primitive == "HOME" else "q=hold"
        else:
            where = "tcp=[" + ",".join(f"{v:.3f}" for v in self.pos) + "]"
        return f"{self.primitive} role={self.role} arm={self.arm} {where} jaw={self.jaw:.3f} t={self.duration_s:.2f}s"


@dataclass
class SymbolicPlan:
    substage: int  # index into the note's substages; -1 for a whole-skill plan
    name: str
    round: int
    params: dict[str, float]
    waypoints: list[Waypoint]
    rationale: str = ""

    def to_message(self, trial_id: str, t_ns: int) -> m.SymbolicPlan:
        steps = [w.text() for w in self.waypoints]
        steps.append("PARAMS " + " ".join(f"{k}={v:.4f}" for k, v in sorted(self.params.items())))
        return m.SymbolicPlan(timestamp=m.timestamp(t_ns), trial_id=trial_id, substage=self.substage,
                              round=self.round, steps=steps, rationale=self.rationale)


@dataclass
class SceneContext:
    """What planning knows: the reconstructed slot and the state the next substage starts from.

    `object_pos` / `tcp` / `drawer_opening` come from the committed seed-0 twin state (or, before any commit and
    for whole-skill plans, from the slot and forward kinematics)."""

    family: str
    variant: str
    slot: str
    object_xy: np.ndarray  # the slot's coordinates (reconstructed from I0)
    q: np.ndarray  # (14,) joint configuration the next chunk starts from
    tcp: dict[str, np.ndarray]  # arm -> TCP position
    object_start: np.ndarray  # object position at the start (cup base / drawer knob)
    object_now: np.ndarray
    drawer_opening: float = 0.0
    rot: np.ndarray | None = None  # wrist rotation fixed by the first substage
    arm: str = "right"
    extras: dict = field(default_factory=dict)  # the baseline's scene numbers (contact point, size, travel)


def arm_for(family: str, xy: np.ndarray) -> str:
    """The arm that acts when no demonstration says (the one whose base is nearer)."""
    d = {arm: float(np.linalg.norm(np.asarray(xy[:2]) - np.asarray(rig.ARM_BASES[arm][:2]))) for arm in rig.ARMS}
    return min(d, key=d.get)


def demo_waypoints(demo: DemoTrace, index: int, ctx: SceneContext,
                   noise: list[np.ndarray] | None = None) -> list[Waypoint]:
    """Substage `index` of the matched demonstration, re-anchored on the scene (module doc of planner.derive):
    "object" waypoints relative to the object (its position in `ctx.object_now`, from perception or the seed-0
    state), "held" waypoints as the demo's object motion from the object's start plus the current grip offset,
    "fingertip" waypoints relative to the fingertip at the substage's start. `noise[i]` (heading frame, metres)
    is added to waypoint i. The wrist takes the demo's contact rotation in this scene's heading frame."""
    arm = ctx.arm
    head = heading_frame(arm, ctx.object_start)
    rot = ctx.rot if ctx.rot is not None else head @ np.asarray(demo.wrist_rel, float)
    tcp0 = ctx.tcp[arm].copy()
    grip = tcp0 - ctx.object_now
    cur: np.ndarray | None = tcp0.copy()
    out: list[Waypoint] = []
    for i, w in enumerate(demo.waypoints[index]):
        rel = np.asarray(w.rel, float) + (noise[i] if noise is not None else 0.0)
        if w.kind == "HOME":
            out.append(Waypoint(f"{w.kind.lower()}_{i + 1}", "HOME", arm, w.jaw, w.duration_s))
            cur = None
            continue
        if cur is None:  # after HOME the joints hold
            out.append(Waypoint(f"{w.kind.lower()}_{i + 1}", w.kind, arm, w.jaw, w.duration_s))
            continue
        if w.kind == "MOVE":
            if w.frame == "object":
                cur = ctx.object_now + head @ rel
            elif w.frame == "held":
                cur = ctx.object_start + head @ rel + grip
            else:
                cur = tcp0 + head @ rel
        out.append(Waypoint(f"{w.kind.lower()}_{i + 1}", w.kind, arm, w.jaw, w.duration_s, cur.copy(), rot))
    ctx.rot = rot
    return out
