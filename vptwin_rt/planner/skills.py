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
    # numbers from the scene and the task text: the contact point, size and travel the baseline plans with, and
    # for a relocate task the relocation spot both planners are told (`goal_xy`)
    extras: dict = field(default_factory=dict)


def arm_for(family: str, xy: np.ndarray) -> str:
    """The arm that acts when no demonstration says (the one whose base is nearer)."""
    d = {arm: float(np.linalg.norm(np.asarray(xy[:2]) - np.asarray(rig.ARM_BASES[arm][:2]))) for arm in rig.ARMS}
    return min(d, key=d.get)


def held_frame(demo: DemoTrace, ctx: SceneContext) -> np.ndarray:
    """The frame the demo's held-object motion is replayed in: the heading frame, and for a relocate task that
    frame turned and stretched in the table plane so the demo's set-down lands on the task's relocation spot.
    The demo shows how to carry; the task says where to. Without this, a demo recorded at another slot carried
    the cup its own way (a right-slot trial replaying a left-slot relocate moved it away from the centre)."""
    head = heading_frame(ctx.arm, ctx.object_start)
    goal = ctx.extras.get("goal_xy")
    have = (head @ set_down_disp(demo))[:2]
    if goal is None or np.linalg.norm(have) < 0.01:
        return head
    want = np.asarray(goal, float)[:2] - np.asarray(ctx.object_start, float)[:2]
    z = complex(*want) / complex(*have)  # the plane's rotation and scale taking `have` onto `want`
    turn = np.array([[z.real, -z.imag, 0.0], [z.imag, z.real, 0.0], [0.0, 0.0, 1.0]])
    return turn @ head


def set_down_disp(demo: DemoTrace) -> np.ndarray:
    """The demo's object displacement (heading frame) where it set the object down: the end of the held moves."""
    held = [w for s in demo.waypoints[2:4] for w in s]
    return np.asarray(held[-1].object_disp if held else (0.0, 0.0, 0.0), float)


def demo_waypoints(demo: DemoTrace, index: int, ctx: SceneContext,
                   noise: list[np.ndarray] | None = None) -> list[Waypoint]:
    """Substage `index` of the matched demonstration, re-anchored on the scene (module doc of planner.derive):
    "object" waypoints relative to the object (its position in `ctx.object_now`, from perception or the seed-0
    state), "held" waypoints as the demo's object motion from the object's start plus the current grip offset,
    "fingertip" waypoints relative to the fingertip at the substage's start. `noise[i]` (heading frame, metres)
    is added to waypoint i. The wrist takes the demo's contact rotation in this scene's heading frame; held moves
    follow `held_frame`."""
    arm = ctx.arm
    head = heading_frame(arm, ctx.object_start)
    carry = held_frame(demo, ctx)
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
                cur = ctx.object_start + carry @ rel + grip
            else:
                cur = tcp0 + head @ rel
        out.append(Waypoint(f"{w.kind.lower()}_{i + 1}", w.kind, arm, w.jaw, w.duration_s, cur.copy(), rot))
    ctx.rot = rot
    return out
