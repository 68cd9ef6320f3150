"""Scripted demonstrations standing in for teleoperation.

A script is a list of `Phase`s: for each arm a Cartesian TCP target (or a joint target, or hold) and a duration.
`compile_phases` turns them into 15 Hz 14-D joint actions: the Cartesian path is cut into pieces of at most 2 cm
(orientation slerped), each piece solved by damped-least-squares IK on that arm's Pinocchio model (warm-started
from the previous piece), and the joint waypoints are played back on a minimum-jerk time profile.

The "operator" sees the objects' true initial poses (as a teleoperator sees the table) and varies naturally:
phase timing, approach offsets, grasp height, tool pitch, lift height and stroke lengths come from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.families import Layout, get_family, make_layout, relocation_target
from vptwin_rt.world.objects import ClothSheet, Cube, Drawer, TowelPack
from vptwin_rt.world.outcomes import Outcome, PoseTrajectory, check_outcome
from vptwin_rt.world.proxy_real import ProxyRealWorld
from vptwin_rt.world.sim import CONTROL_HZ

MAX_CART_STEP = 0.02  # metres between IK solves along a Cartesian path
OPEN = 0.08
CLOSED = 0.0


@dataclass
class Target:
    """A TCP pose (world) with a gripper opening, or a joint configuration `q` (6) with an opening."""

    grip: float
    pos: np.ndarray | None = None
    rot: np.ndarray | None = None
    q: np.ndarray | None = None


@dataclass
class Phase:
    duration: float
    left: Target | None = None  # None: hold
    right: Target | None = None
    name: str = ""


@dataclass
class _ArmState:
    q: np.ndarray
    grip: float
    pos: np.ndarray
    rot: np.ndarray


def _min_jerk(t: np.ndarray) -> np.ndarray:
    return 10 * t**3 - 15 * t**4 + 6 * t**5


class PlanCompiler:
    """Phases -> (N, 14) joint-position actions for the rig's two arms."""

    def __init__(self, q14: np.ndarray):
        self.kin = {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}
        self.state: dict[str, _ArmState] = {}
        for k, arm in enumerate(rig.ARMS):
            q = np.asarray(q14[7 * k : 7 * k + 6], float)
            pos, rot = self.kin[arm].fk(q)
            self.state[arm] = _ArmState(q, float(q14[7 * k + 6]), pos, rot)
        self.ik_failures: list[str] = []

    def _arm_path(self, arm: str, target: Target | None, phase_name: str) -> tuple[list[np.ndarray], float, float]:
        """Joint waypoints from the current state to the target, and (grip from, grip to)."""
        st = self.state[arm]
        if target is None:
            return [st.q, st.q], st.grip, st.grip
        if target.q is not None:
            q_end = np.asarray(target.q, float)
            steps = max(2, int(np.ceil(np.abs(q_end - st.q).max() / 0.1)) + 1)
            qs = [st.q + (q_end - st.q) * s for s in np.linspace(0, 1, steps)]
            pos, rot = self.kin[arm].fk(q_end)
        else:
            pos, rot = np.asarray(target.pos, float), np.asarray(target.rot, float)
            dist = np.linalg.norm(pos - st.pos)
            n = max(1, int(np.ceil(dist / MAX_CART_STEP)))
            slerp = Slerp([0, 1], Rotation.from_matrix(np.stack([st.rot, rot])))
            qs, q = [st.q], st.q
            for s in np.linspace(0, 1, n + 1)[1:]:
                res = ikm.solve(self.kin[arm], slerp([s]).as_matrix()[0], st.pos + s * (pos - st.pos), q)
                if not res.ok:
                    self.ik_failures.append(f"{arm}:{phase_name}")
                q = res.q
                qs.append(q)
            if self.ik_failures and self.ik_failures[-1] == f"{arm}:{phase_name}":
                pos, rot = self.kin[arm].fk(q)  # continue from where the arm actually ends up
        grip_from = st.grip
        self.state[arm] = _ArmState(qs[-1], target.grip, pos, rot)
        return qs, grip_from, target.grip

    def compile(self, phases: list[Phase]) -> np.ndarray:
        actions = []
        for ph in phases:
            n = max(1, int(round(ph.duration * CONTROL_HZ)))
            t = (np.arange(n) + 1) / n
            s = _min_jerk(t)
            cols = []
            for arm in rig.ARMS:
                qs, g0, g1 = self._arm_path(arm, ph.left if arm == "left" else ph.right, ph.name)
                qs = np.asarray(qs)
                u = np.linspace(0, 1, len(qs))
                q_t = np.stack([np.interp(s, u, qs[:, j]) for j in range(6)], axis=1)
                grip = g0 + (g1 - g0) * np.clip(t * 1.5, 0, 1)  # grippers settle in the first 2/3
                cols.append(np.column_stack([q_t, grip]))
            actions.append(np.concatenate(cols, axis=1))
        return np.concatenate(actions)

    def pose(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        return self.state[arm].pos.copy(), self.state[arm].rot.copy()


# ---- per-family scripts ---------------------------------------------------------------------------------------
@dataclass
class Operator:
    """The seeded source of natural variation."""

    rng: np.random.Generator
    speed: float = field(init=False)

    def __post_init__(self) -> None:
        self.speed = float(self.rng.uniform(0.9, 1.12))

    def t(self, seconds: float) -> float:
        return seconds * self.speed * float(self.rng.uniform(0.88, 1.12))

    def jitter(self, scale: float) -> float:
        return float(self.rng.uniform(-scale, scale))


def _arm_for(x: float) -> str:
    return "left" if x < -0.1 else "right"


def _heading(arm: str, xy: np.ndarray) -> np.ndarray:
    h = np.asarray(xy[:2], float) - np.asarray(rig.ARM_BASES[arm][:2])
    return h / np.linalg.norm(h)


def _home(grip: float = 0.06) -> Target:
    return Target(grip, q=rig.HOME_Q.copy())


def _side(arm: str, **kw) -> dict:
    return {arm: kw.pop("target")} | kw


def _pick_pitch(
    comp: PlanCompiler,
    arm: str,
    pos: np.ndarray,
    heading: np.ndarray,
    op: Operator,
    pitches: tuple[int, ...],
    closing: np.ndarray | None = None,
) -> float:
    found = ikm.reachable_pitch(comp.kin[arm], pos, heading, comp.state[arm].q, pitches, closing)
    base = found[0] if found else float(pitches[0])
    pitch = base + op.jitter(4.0)
    if not ikm.solve(comp.kin[arm], ikm.pitched_rotation(heading, pitch, closing), pos, comp.state[arm].q).ok:
        pitch = base
    return pitch


def _pick_pitch_for_all(
    comp: PlanCompiler, arm: str, points: list[np.ndarray], heading: np.ndarray, op: Operator,
    pitches: tuple[int, ...], headings: list[np.ndarray] | None = None,
) -> float:
    """Like `_pick_pitch`, but the pitch must reach every point of a stroke (not just its first): at the edge of
    the workspace a pitch that reaches the press point can miss the point above it, and the arm then ends
    somewhere else. `headings` (one per point, default `heading`) are the tool headings there. Falls back to
    `_pick_pitch` on the first point when no listed pitch reaches them all."""
    kin, q0 = comp.kin[arm], comp.state[arm].q
    headings = headings or [heading] * len(points)

    def reaches(pitch: float) -> bool:
        return all(ikm.solve(kin, ikm.pitched_rotation(h, pitch), p, q0).ok for p, h in zip(points, headings))

    base = next((float(p) for p in pitches if reaches(p)), None)
    if base is None:
        return _pick_pitch(comp, arm, points[0], heading, op, pitches)
    pitch = base + op.jitter(4.0)
    return pitch if reaches(pitch) else base


def _joint_approach(comp: PlanCompiler, arm: str, pos: np.ndarray, rot: np.ndarray, grip: float) -> Target:
    """The first move out of home as a joint-space target (IK solved from the current configuration), so the
    way there cannot strand the warm-started Cartesian IK; falls back to the Cartesian target."""
    res = ikm.solve(comp.kin[arm], rot, pos, comp.state[arm].q)
    return Target(grip, q=res.q) if res.ok else Target(grip, pos, rot)


def script_grasp_cup(layout: Layout, poses: dict[str, np.ndarray], comp: PlanCompiler, op: Operator) -> list[Phase]:
    c = poses["cup"]
    arm = _arm_for(c[0])
    heading = _heading(arm, c)
    lateral = np.array([-heading[1], heading[0], 0.0])
    grasp = np.array([c[0], c[1], rig.TABLE_TOP_Z + 0.045 + op.jitter(0.004)])
    grasp += np.r_[heading, 0] * op.jitter(0.005) + lateral * op.jitter(0.003)
    pitch = _pick_pitch(comp, arm, grasp, heading, op, (40, 50, 30, 60, 20, 70, 10, 0))
    rot = ikm.pitched_rotation(heading, pitch)
    approach = rot[:, 2]
    pre = grasp - approach * 0.10 + [0, 0, 0.02]
    lift = grasp + [0, 0, 0.095 + op.jitter(0.015)]
    place_xy = relocation_target(c[:2]) if layout.variant.endswith("relocate") else c[:2]
    place = np.r_[place_xy + (grasp[:2] - c[:2]), grasp[2] + 0.004]
    phases = [
        Phase(op.t(1.3), **{arm: Target(OPEN, pre, rot)}, name="pre_grasp"),
        Phase(op.t(0.9), **{arm: Target(OPEN, grasp, rot)}, name="approach"),
        Phase(op.t(0.5), **{arm: Target(CLOSED, grasp, rot)}, name="close"),
        Phase(op.t(0.9), **{arm: Target(CLOSED, lift, rot)}, name="lift"),
        Phase(op.t(0.3), name="hold"),
    ]
    if layout.variant.endswith("relocate"):
        phases.append(Phase(op.t(1.5), **{arm: Target(CLOSED, np.r_[place[:2], lift[2]], rot)}, name="carry"))
        phases.append(Phase(op.t(0.3), name="steady"))  # let the swing die out before setting the cup down
    phases += [
        Phase(op.t(0.9), **{arm: Target(CLOSED, place, rot)}, name="place"),
        Phase(op.t(0.45), **{arm: Target(OPEN, place, rot)}, name="release"),
    ]
    if layout.variant.endswith("relocate"):
        # Straight back along the heading, just off the table, before going up: rising straight from the
        # set-down spot caught the rim and tipped the cup at the centre and right slots (3 of 28 attempts of
        # the small bench), backing out along the tilted approach axis at the left slot.
        phases.append(Phase(op.t(0.6), **{arm: Target(OPEN, place - np.r_[heading, 0] * 0.08 + [0, 0, 0.005], rot)},
                            name="withdraw"))
    else:
        phases.append(Phase(op.t(0.5), **{arm: Target(OPEN, place + [0, 0, 0.06], rot)}, name="rise"))
    phases += [
        Phase(op.t(0.6), **{arm: Target(OPEN, place - approach * 0.10 + [0, 0, 0.08], rot)}, name="retreat"),
        Phase(op.t(1.0), **{arm: _home()}, name="home"),
        Phase(0.7, name="settle"),
    ]
    return phases


def _drawer_open_close(
    dr: Drawer, comp: PlanCompiler, op: Operator, amount: float, close_after: bool
) -> tuple[list[Phase], list[Phase]]:
    """Phases of the right arm pulling the knob out by `amount` and (later) pushing the drawer closed."""
    arm = "right"
    heading = np.array([0.0, 1.0])
    knob = dr.knob_world(0.0) + [op.jitter(0.003), op.jitter(0.003), op.jitter(0.003)]
    pitch = _pick_pitch(comp, arm, knob, heading, op, (30, 40, 20, 50, 10, 60, 0))
    rot = ikm.pitched_rotation(heading, pitch)
    approach = rot[:, 2]
    pre = knob - approach * 0.08 + [0, 0, 0.015]
    pulled = knob - [0, amount, 0]
    opening = [
        Phase(op.t(1.3), **{arm: Target(OPEN, pre, rot)}, name="pre_knob"),
        Phase(op.t(0.8), **{arm: Target(OPEN, knob, rot)}, name="reach_knob"),
        Phase(op.t(0.45), **{arm: Target(CLOSED, knob, rot)}, name="grip_knob"),
        Phase(op.t(1.2), **{arm: Target(CLOSED, pulled, rot)}, name="pull"),
        Phase(op.t(0.3), name="hold_open"),
    ]
    pushed = knob + [0, 0.012, 0]
    if close_after:
        closing = [Phase(op.t(1.2), **{arm: Target(CLOSED, pushed, rot)}, name="push")]
    else:  # let go now, come back later and push
        opening += [
            Phase(op.t(0.4), **{arm: Target(OPEN, pulled, rot)}, name="release_knob"),
            Phase(op.t(0.7), **{arm: Target(OPEN, pulled - approach * 0.08 + [0, 0, 0.06], rot)}, name="clear"),
        ]
        closing = [
            Phase(op.t(1.0), **{arm: Target(CLOSED, pulled - approach * 0.05, rot)}, name="to_knob"),
            Phase(op.t(1.3), **{arm: Target(CLOSED, pushed, rot)}, name="push"),
        ]
    closing += [
        Phase(op.t(0.4), **{arm: Target(OPEN, pushed, rot)}, name="release"),
        Phase(op.t(0.7), **{arm: Target(OPEN, pushed - approach * 0.08 + [0, 0, 0.03], rot)}, name="retreat"),
        Phase(op.t(1.0), **{arm: _home()}, name="home"),
        Phase(0.7, name="settle"),
    ]
    return opening, closing


def script_open_close_drawer(layout: Layout, poses, comp: PlanCompiler, op: Operator) -> list[Phase]:
    opening, closing = _drawer_open_close(layout.object("drawer"), comp, op, 0.115 + op.jitter(0.012), True)
    return opening + closing


def script_place_cube_drawer(layout: Layout, poses, comp: PlanCompiler, op: Operator) -> list[Phase]:
    dr: Drawer = layout.object("drawer")
    cube: Cube = layout.object("cube")
    amount = 0.125 + op.jitter(0.008)
    opening, closing = _drawer_open_close(dr, comp, op, amount, False)
    c = poses["cube"]
    arm = "left" if c[0] < 0 else "right"
    heading = _heading(arm, c)
    grasp = np.array([c[0], c[1], rig.TABLE_TOP_Z + cube.edge * 0.5 + op.jitter(0.003)])
    # the cube arm plans from where it will be once the drawer is open (right arm) or from home (left arm)
    if arm == "right":
        comp.compile(opening)  # advance the right arm's state past the opening phases
    pitch = _pick_pitch(comp, arm, grasp, heading, op, (70, 60, 80, 50, 88, 40))
    rot = ikm.pitched_rotation(heading, pitch)
    approach = rot[:, 2]
    tray_xy = np.array([dr.pos[0] + op.jitter(0.01), dr.pos[1] - dr.depth / 2 - amount / 2 + 0.01])
    carry_z = rig.TABLE_TOP_Z + dr.height + cube.edge / 2 + 0.05
    drop = np.r_[tray_xy + (grasp[:2] - c[:2]) * 0, rig.TABLE_TOP_Z + dr.floor_top() + cube.edge / 2 + 0.006]
    pick = [
        Phase(op.t(1.2), **{arm: Target(OPEN, grasp - approach * 0.08 + [0, 0, 0.03], rot)}, name="pre_cube"),
        Phase(op.t(0.8), **{arm: Target(OPEN, grasp, rot)}, name="reach_cube"),
        Phase(op.t(0.45), **{arm: Target(CLOSED, grasp, rot)}, name="grip_cube"),
        Phase(op.t(0.8), **{arm: Target(CLOSED, grasp + [0, 0, carry_z - grasp[2]], rot)}, name="lift_cube"),
        Phase(op.t(1.1), **{arm: Target(CLOSED, np.r_[drop[:2], carry_z], rot)}, name="carry"),
        Phase(op.t(0.8), **{arm: Target(CLOSED, drop, rot)}, name="lower"),
        Phase(op.t(0.4), **{arm: Target(OPEN, drop, rot)}, name="drop"),
        Phase(op.t(0.7), **{arm: Target(OPEN, drop + [0, 0, 0.10], rot)}, name="clear_drawer"),
    ]
    if arm == "left":
        pick.append(Phase(op.t(0.9), left=_home(), name="left_home"))
    # closing targets are Cartesian, so they start from wherever the right arm is after the pick
    return opening + pick + closing


def script_wipe_table(layout: Layout, poses, comp: PlanCompiler, op: Operator) -> list[Phase]:
    towel: TowelPack = layout.object("towel")
    c = poses["towel"]
    arm = _arm_for(c[0])
    heading = _heading(arm, c)
    lateral = np.array([-heading[1], heading[0], 0.0])
    top = c[2] + towel.size[2] / 2
    # press 8-10 mm into the pack (6 mm contacts could slip over it and slide it < 1 cm). The spot varies along
    # the heading more than across it and the strokes are 3.8-4.6 cm: a stroke ending > ~5.5 cm off the pack's
    # centre, or a press 11 mm deep, folded the pack's edge up onto the fingers on soft draws (wipe_table left
    # 9/12, near 11/12 over seeds 0-11 with +-1.5 cm spots and 4-5.6 cm strokes)
    along = np.r_[heading, 0.0] * op.jitter(0.015)
    press = np.r_[c[:2], top - 0.009 + op.jitter(0.001)] + along + lateral * op.jitter(0.005)
    stroke = 0.042 + op.jitter(0.004)  # the pack follows about half the stroke, sliding 2-5 cm
    pitches = (65, 55, 75, 45, 85, 35)
    # at the far marker the whole stroke may be out of reach at every pitch: come in lower over the pack, then
    # press up to 3 cm nearer the arm's base (still >= 4 cm inside the 15 cm pack)
    toward_base = -np.r_[heading, 0.0]
    for shift, rise in ((sh, r) for sh in (0.0, 0.01, 0.02, 0.03) for r in (0.06, 0.045, 0.03)):
        p0 = press + toward_base * shift
        above = p0 + [0, 0, rise]
        stroke_points = [p0, above, p0 + lateral * stroke, p0 - lateral * stroke]
        if any(all(ikm.solve(comp.kin[arm], ikm.pitched_rotation(heading, p), x, comp.state[arm].q).ok
                   for x in stroke_points) for p in pitches):
            break
    press = p0
    pitch = _pick_pitch_for_all(comp, arm, stroke_points, heading, op, pitches)
    rot = ikm.pitched_rotation(heading, pitch)
    phases = [
        Phase(op.t(1.3), **{arm: _joint_approach(comp, arm, above, rot, CLOSED)}, name="above_towel"),
        Phase(op.t(0.8), **{arm: Target(CLOSED, press, rot)}, name="press"),
    ]
    for k in range(2):
        phases.append(Phase(op.t(0.7), **{arm: Target(CLOSED, press + lateral * stroke, rot)}, name=f"stroke{k}a"))
        phases.append(Phase(op.t(0.7), **{arm: Target(CLOSED, press - lateral * stroke, rot)}, name=f"stroke{k}b"))
    phases += [
        Phase(op.t(0.5), **{arm: Target(CLOSED, press, rot)}, name="center"),
        Phase(op.t(0.7), **{arm: Target(CLOSED, above, rot)}, name="lift_off"),  # reachable by construction
        Phase(op.t(1.0), **{arm: _home()}, name="home"),
        Phase(0.6, name="settle"),
    ]
    return phases


def script_pickup_cup_cloth(layout: Layout, poses, comp: PlanCompiler, op: Operator) -> list[Phase]:
    """Side-grasp the covered cup low through the cloth, lift the bundle high and carry it out of view."""
    c = poses["cup"]
    arm = _arm_for(c[0])
    heading = _heading(arm, c)
    # grasp where the tapered cup and the cloth fill most of the 8 cm opening, so the squeeze holds both
    grasp = np.array([c[0], c[1], rig.TABLE_TOP_Z + 0.045 + op.jitter(0.003)]) + np.r_[heading, 0] * op.jitter(0.004)
    pitch = _pick_pitch(comp, arm, grasp, heading, op, (35, 45, 25, 55, 15, 65))
    rot = ikm.pitched_rotation(heading, pitch)
    approach = rot[:, 2]
    base = np.asarray(rig.ARM_BASES[arm])
    high = np.r_[c[:2] + (base[:2] - c[:2]) * 0.3, rig.TABLE_TOP_Z + 0.40 + op.jitter(0.02)]
    away = np.r_[base[0] + np.sign(base[0]) * 0.12, base[1] + 0.30, rig.TABLE_TOP_Z + 0.40]
    # carry with the tool as little re-pitched as reach allows: tilting the grip swings the cup out of the cloth
    lift_pitch = _pick_pitch(comp, arm, high, heading, op, (int(pitch), int(pitch) - 8, 20))
    away_pitch = _pick_pitch(comp, arm, away, away[:2] - base[:2], op, (int(lift_pitch), int(lift_pitch) - 8, 10))
    away_rot = ikm.pitched_rotation(away[:2] - base[:2], away_pitch)
    return [
        Phase(op.t(1.3), **{arm: Target(OPEN, grasp - approach * 0.11 + [0, 0, 0.02], rot)}, name="pre_grasp"),
        Phase(op.t(1.0), **{arm: Target(OPEN, grasp, rot)}, name="approach"),
        Phase(op.t(0.6), **{arm: Target(CLOSED, grasp, rot)}, name="close"),
        Phase(op.t(1.6), **{arm: Target(CLOSED, high, ikm.pitched_rotation(heading, lift_pitch))}, name="lift"),
        Phase(op.t(1.8), **{arm: Target(CLOSED, away, away_rot)}, name="away"),
        Phase(0.8, name="settle"),
    ]


# Fingertip geometry for pressing on the table: the tip face is FINGERTIP_BEYOND_TCP past the TCP along the
# approach axis and FINGER_HALF_WIDTH wide, so at pitch p its lowest corner is 5 sin p + 9 cos p mm below the TCP.
FINGERTIP_BEYOND_TCP = 0.005
FINGER_HALF_WIDTH = 0.009


def _pressing_tcp_height(pitch_deg: float, corner_above_table: float) -> float:
    p = np.radians(pitch_deg)
    return rig.TABLE_TOP_Z + corner_above_table + FINGERTIP_BEYOND_TCP * np.sin(p) + FINGER_HALF_WIDTH * np.cos(p)


def script_remove_cloth(layout: Layout, poses, comp: PlanCompiler, op: Operator) -> list[Phase]:
    """Press the closed gripper on the cloth where it lies on the table beside the cup and drag it off sideways.

    A pinch of the flat sheet does not hold on this cloth's 5 cm elements, and the top sags into the hollow cup;
    dragging works because fingers grip cloth harder (friction 1.5) than cloth grips table or cup. The arm on the
    far side drags toward the table's middle for an outer placement (the other way would leave the table).
    """
    cloth: ClothSheet = layout.object("cloth")
    c = poses["cup"]
    if c[0] > 0.1:
        arm, side = "left", -1.0
    elif c[0] < -0.1:
        arm, side = "right", 1.0
    else:
        arm, side = ("right", 1.0) if op.rng.uniform() < 0.5 else ("left", -1.0)
    # the trailing edge (half the sheet beyond the cup) must end clear of the cup's 7 cm; the first few cm only
    # take up the drape's slack
    return _drag_cloth_off(c, arm, side, cloth.size[0] / 2 + 0.13, 2, 0, comp, op)


# A corrective stroke drags as far as the sheet still reaches back past the cup's axis plus this margin, so its
# trailing edge ends outside the 7 cm clear radius (outcomes.CLOTH_CLEAR_RADIUS) though the finger slips some of
# the way on the coarse sheet; and never less than the minimum.
CORRECTION_DRAG_MIN = 0.10
CORRECTION_DRAG_MARGIN = 0.12


def correct_remove_cloth(layout: Layout, poses, comp: PlanCompiler, op: Operator) -> list[Phase]:
    """One more stroke when the two left the sheet on the cup, as an operator who looks would add.

    The finger's grip on the 5 cm elements sometimes slips partway through both strokes (the sheet moved
    14-18 cm on three of the still-covered seeds 300-347), or leaves one sample leaning on the cup. The stroke
    goes the way the sheet went, from the same spot beside the cup, and only as far as its trailing edge needs.
    """
    cloth: ClothSheet = layout.object("cloth")
    c = poses["cup"]
    verts = np.array([v for n, v in poses.items() if n.startswith("cloth/v")])
    side = 1.0 if verts[:, 0].mean() > c[0] else -1.0  # the sheet lies mostly on the side it was dragged to
    arm = "right" if side > 0 else "left"
    trailing = float(np.max(-side * (verts[:, 0] - c[0])))  # how far the sheet still reaches back past the cup
    drag = float(np.clip(trailing + CORRECTION_DRAG_MARGIN, CORRECTION_DRAG_MIN, cloth.size[0] / 2 + 0.13))
    return _drag_cloth_off(c, arm, side, drag, 1, 2, comp, op)


def _drag_cloth_off(c: np.ndarray, arm: str, side: float, drag: float, strokes: int, strokes_before: int,
                    comp: PlanCompiler, op: Operator) -> list[Phase]:
    """`strokes` drags of the sheet `drag` metres (jittered) toward `side`, pressed on it 14 cm beside the cup,
    after `strokes_before` earlier ones.

    The press spot is held within a few mm of the same place on the sheet (it drapes centred on the cup): on
    5 cm elements, where the finger lands relative to the vertices decides the grip.
    """
    start_off = 0.14 + op.jitter(0.003)
    drag = drag + op.jitter(0.01)
    # The right arm presses 2 cm nearer the camera: the sheet's triangulation is not mirror-symmetric, so its
    # mirrored stroke met the elements elsewhere and slipped (left placement 1/4 succeeded; with this 10/10 over
    # seeds 0-7, 100, 101; the same shift for the left arm lost 2 of 6 at the right placement).
    press_y = c[1] + (-0.02 if arm == "right" else 0.0) + op.jitter(0.003)
    press = np.array([c[0] + side * start_off, press_y, 0.0])
    heading = _heading(arm, press)
    end = press + [side * drag, -0.03 + op.jitter(0.01), 0.0]
    # the pitch must also reach the raised waypoints (above the press spot, over the drag's end): near vertical
    # (88 deg) the press reaches but 8-10 cm above it does not, and the arm then wanders off the planned path
    low, high = rig.TABLE_TOP_Z + 0.008, rig.TABLE_TOP_Z + 0.11
    waypoints = [press + [0, 0, low], press + [0, 0, high], end + [0, 0, low], end + [0, 0, high]]
    end_heading = _heading(arm, end)
    pitch = _pick_pitch_for_all(comp, arm, waypoints, heading, op, (88, 80, 70, 60),
                                [heading, heading, end_heading, end_heading])
    # fingertip corner 3 mm over the table: into the 6 mm cloth, so the contact grips without piercing it
    press[2] = _pressing_tcp_height(pitch, 0.003 + op.jitter(0.0005))
    # and rising to 5.5 mm (just into its top) at the drag's end: the grip that takes up the drape's slack would,
    # kept to the end, drag the cup along or tip it once the trailing edge wraps its back and comes over the rim;
    # there the finger slips instead (a second stroke finishes)
    end[2] = press[2] + 0.0025
    rot = ikm.pitched_rotation(heading, pitch)
    rot_end = ikm.pitched_rotation(_heading(arm, end), pitch)
    # Command the press and the drag's end above their spots by the servos' gravity droop (5-7 mm here): without
    # it the corner sat on the table, not 3 mm over it, with the cloth pushed out from under it (finger-cloth
    # normal force 0.01-0.14 N), and the sheet moved only where the stroke happened to catch a vertex. The raised
    # waypoints stay where the pitch was checked to reach.
    kin = comp.kin[arm]
    press_cmd = press - kin.servo_droop(ikm.solve(kin, rot, press, comp.state[arm].q).q)
    end_cmd = end - kin.servo_droop(ikm.solve(kin, rot_end, end, comp.state[arm].q).q)
    phases = [Phase(op.t(1.3), **{arm: _joint_approach(comp, arm, press + [0, 0, 0.08], rot, CLOSED)},
                    name="above_cloth")]
    # strokes from the same spot: when the finger slips off partway (the grip on the coarse sheet is
    # marginal) the second stroke finishes the job; after a clean first stroke it just moves the sheet further.
    # Every stroke after the first presses 1.5 mm less deep: the first leaves the sheet bunched there (two or more
    # layers), and the full-depth press gripped them so hard that the trailing part tipped the cup (right
    # placement, seed 1)
    for k in range(strokes):
        shallower = np.array([0, 0, 0.0015 if k + strokes_before else 0.0])
        phases += [
            Phase(op.t(0.8), **{arm: Target(CLOSED, press_cmd + shallower, rot)}, name=f"press{k}"),
            Phase(op.t(2.2), **{arm: Target(CLOSED, end_cmd + shallower, rot_end)}, name=f"drag{k}"),
            Phase(op.t(0.6), **{arm: Target(CLOSED, end + [0, 0, 0.10], rot_end)}, name=f"lift{k}"),
        ]
        if k < strokes - 1:
            phases.append(Phase(op.t(1.2), **{arm: Target(CLOSED, press + [0, 0, 0.10], rot)}, name="back"))
    return phases + [
        Phase(op.t(1.0), **{arm: _home()}, name="home"),
        Phase(0.8, name="settle"),
    ]


SCRIPTS = {
    "wipe_table": script_wipe_table,
    "pickup_cup_cloth": script_pickup_cup_cloth,
    "remove_cloth": script_remove_cloth,
    "grasp_cup": script_grasp_cup,
    "open_close_drawer": script_open_close_drawer,
    "place_cube_drawer": script_place_cube_drawer,
}

# What the operator does on seeing a failure it can mend, per family: (the failure modes, the script of the fix).
# At most MAX_CORRECTIONS fixes follow the planned demonstration; a failure no fix mends is rejected as before.
CORRECTIONS = {"remove_cloth": ({"still_covered"}, correct_remove_cloth)}
MAX_CORRECTIONS = 2


@dataclass
class DemoEpisode:
    family: str
    placement: str
    variant: str
    seed: int
    frames: np.ndarray  # (T, H, W, 3) uint8; frame i is observed before action i
    actions: np.ndarray  # (T, 14)
    joint_states: np.ndarray  # (T, 14)
    times_ns: np.ndarray  # (T,) int64
    poses: PoseTrajectory
    outcome: Outcome
    ik_failures: list[str]
    true_objects: list
    corrections: int = 0  # the operator's fixes after the planned demonstration (CORRECTIONS)


def plan_demo(
    layout: Layout, initial_poses: PoseTrajectory, q14: np.ndarray, seed: int
) -> tuple[np.ndarray, list[str]]:
    """The scripted operator's action sequence (T, 14) for a layout, given the objects' observed first poses."""
    if layout.family not in SCRIPTS:
        raise NotImplementedError(f"no scripted demonstration for {layout.family}")
    return _plan(SCRIPTS[layout.family], layout, initial_poses, q14, np.random.default_rng([0xDE30, seed]))


def plan_correction(
    layout: Layout, poses: PoseTrajectory, q14: np.ndarray, seed: int, attempt: int
) -> tuple[np.ndarray, list[str]]:
    """The operator's fix (T, 14) for a failure listed in CORRECTIONS, from the objects' poses now."""
    script = CORRECTIONS[layout.family][1]
    return _plan(script, layout, poses, q14, np.random.default_rng([0xDE30, seed, 1 + attempt]))


def _plan(script, layout: Layout, poses: PoseTrajectory, q14: np.ndarray, rng: np.random.Generator):
    op = Operator(rng)
    now = {n: poses.pos[-1, i] for i, n in enumerate(poses.names)}
    comp = PlanCompiler(q14)
    phases = script(layout, now, comp, op)
    comp = PlanCompiler(q14)  # scripts may have advanced a compiler while planning; compile from the start
    return comp.compile(phases), comp.ik_failures


def run_demo(
    family: str,
    placement: str,
    variant: str | None = None,
    seed: int = 0,
    size: tuple[int, int] | int = 128,
    world: ProxyRealWorld | None = None,
    action_hook=None,
    on_step=None,
    gap: float = 1.0,
) -> DemoEpisode:
    """Run one scripted demonstration on the proxy-real world and check its outcome.

    A failure the family's CORRECTIONS mend is followed by the fix, in the same episode, and checked again.
    `action_hook(actions) -> actions` may alter the plan and every fix (tests use it to execute deliberate
    failures); `on_step(t_ns, frame, action, joint_state, object_poses)` sees every step as it happens, before
    the action runs (`vptwin record` streams it to disk). `gap` scales the sim-to-real gap of the world this
    builds (`RealityDistribution.with_gap`); a given `world` keeps its own.
    """
    fam = get_family(family)
    variant = variant or fam.variants[0]
    size = (size, size) if isinstance(size, int) else tuple(size)
    layout = make_layout(family, placement, variant)
    own_world = world is None
    world = world or ProxyRealWorld(size=size, gap=gap)
    try:
        obs = world.reset(layout, seed=seed)
        frames, states, times, samples, all_actions = [], [], [], [], []

        def play(actions: np.ndarray) -> PoseTrajectory:
            nonlocal obs
            if action_hook is not None:
                actions = action_hook(actions)
            for a in actions:
                frames.append(obs.frame)
                states.append(obs.joint_state)
                times.append(obs.time_ns)
                samples.append(obs.object_poses)
                if on_step is not None:
                    on_step(obs.time_ns, obs.frame, a, obs.joint_state, obs.object_poses)
                obs = world.step(a)
            all_actions.extend(actions)
            # the state after the last action decides the outcome too
            return PoseTrajectory.from_samples([*samples, obs.object_poses])

        actions, failures = plan_demo(layout, PoseTrajectory.from_samples([obs.object_poses]), obs.joint_state, seed)
        poses = play(actions)
        outcome = check_outcome(family, variant, poses)
        mends = CORRECTIONS.get(family, (set(), None))[0]
        corrections = 0
        while corrections < MAX_CORRECTIONS and not outcome.success and outcome.failure_mode in mends:
            actions, more = plan_correction(layout, poses, obs.joint_state, seed, corrections)
            failures += more
            poses = play(actions)
            outcome = check_outcome(family, variant, poses)
            corrections += 1
        return DemoEpisode(
            family,
            placement,
            variant,
            seed,
            np.stack(frames),
            np.asarray(all_actions),
            np.stack(states),
            np.asarray(times, np.int64),
            PoseTrajectory(poses.names, poses.pos[:-1], poses.quat[:-1]),
            outcome,
            failures,
            list(world.true_objects),
            corrections,
        )
    finally:
        if own_world:
            world.close()
