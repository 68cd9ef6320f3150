"""Symbolic plans and the geometric `where` rules of the motion notes, evaluated in the world frame.

A `SymbolicPlan` is what PROPOSE / REFINE write: one substage's ordered waypoints (role, primitive, TCP target,
wrist rotation, jaw, duration) plus the metric parameters they came from. `build_waypoints` turns a substage's
rules and parameters into those waypoints, with metres from the reconstructed slot (first substage) and from the
committed seed-0 twin state (later substages), as the paper's appendix prescribes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas import messages as m
from vptwin_rt.planner.notes import MotionNote, Substage
from vptwin_rt.world import ik as ikm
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
    extras: dict[str, float] = field(default_factory=dict)


def arm_for(family: str, xy: np.ndarray) -> str:
    return "right" if family == "open_close_drawer" else ("left" if xy[0] < -0.1 else "right")


def heading(arm: str, family: str, xy: np.ndarray) -> np.ndarray:
    if family == "open_close_drawer":
        return np.array([0.0, 1.0])
    h = np.asarray(xy[:2], float) - np.asarray(rig.ARM_BASES[arm][:2])
    return h / np.linalg.norm(h)


def choose_rotation(kin: ikm.ArmKinematics, note: MotionNote, pos: np.ndarray, head: np.ndarray,
                    q6: np.ndarray) -> np.ndarray:
    """The first wrist pitch from the note's list at which the target is reachable."""
    found = ikm.reachable_pitch(kin, pos, head, q6, note.pitches_deg)
    return ikm.pitched_rotation(head, found[0] if found else float(note.pitches_deg[0]))


def build_waypoints(note: MotionNote, index: int, stage: Substage, params: dict[str, float], ctx: SceneContext,
                    kin: dict[str, ikm.ArmKinematics]) -> list[Waypoint]:
    """Evaluate the substage's rules in order; each rule sees the previous waypoint's position."""
    arm = ctx.arm
    head = heading(arm, ctx.family, ctx.object_xy)
    lateral = np.array([-head[1], head[0], 0.0])
    q6 = ctx.q[7 * rig.ARMS.index(arm):7 * rig.ARMS.index(arm) + 6]
    cur = ctx.tcp[arm].copy()
    out: list[Waypoint] = []
    rot = ctx.rot
    if ctx.family == "grasp_cup":
        grasp = np.r_[ctx.object_xy, rig.TABLE_TOP_Z + params.get("grasp_dz", 0.045)]
        grasp += np.r_[head, 0] * params.get("along", 0.0) + lateral * params.get("lateral", 0.0)
        if rot is None:
            rot = choose_rotation(kin[arm], note, grasp, head, q6)
        standoff, back_up = 0.10, 0.02
    else:
        knob = ctx.object_now + np.array([params.get("knob_dx", 0.0), 0.0, params.get("knob_dz", 0.0)])
        grasp = knob
        if rot is None:
            rot = choose_rotation(kin[arm], note, grasp, head, q6)
        standoff, back_up = 0.08, 0.03
    approach = rot[:, 2]
    for rule in stage.waypoints:
        w = rule.where
        if w == "standoff_behind_cup":
            pos = grasp - approach * standoff + [0, 0, 0.02]
        elif w == "standoff_before_knob":
            pos = grasp - approach * standoff + [0, 0, 0.015]
        elif w in ("cup_between_fingers", "knob_stem_between_fingers"):
            pos = grasp
        elif w == "hold_position":
            if out and out[-1].pos is None:  # after HOME: hold the joints
                out.append(Waypoint(rule.role, rule.primitive, arm, rule.jaw, rule.duration_s))
                continue
            pos = cur
        elif w == "straight_up":
            pos = cur + [0, 0, params["lift"] if "lift" in params else params["rise"]]
        elif w == "set_down_at_start":
            # the cup base rose by (object_now - object_start): lower the hand by that much, plus a small gap
            dz = ctx.object_now[2] - ctx.object_start[2]
            xy = ctx.object_start[:2] + (cur[:2] - ctx.object_now[:2])
            pos = np.r_[xy, cur[2] - dz + params["place_dz"]]
        elif w == "toward_robot":
            pos = cur - [0, params["pull"], 0]
        elif w == "past_closed":
            pos = np.r_[cur[0], cur[1] + ctx.drawer_opening + params["push_past"], cur[2]]
        elif w == "back_along_approach":
            pos = cur - approach * standoff + [0, 0, back_up]
        elif w == "home":
            out.append(Waypoint(rule.role, rule.primitive, arm, rule.jaw, rule.duration_s))
            continue
        else:
            raise ValueError(f"{note.family}: unknown waypoint rule {w!r}")
        cur = np.asarray(pos, float)
        out.append(Waypoint(rule.role, rule.primitive, arm, rule.jaw, rule.duration_s, cur.copy(), rot))
    ctx.rot = rot
    return out
