"""Cached motion notes and substage specifications per task family — plain data, no geometry code.

The paper's first VLM pass writes, from teleop stills, how the hand moves (ordered Cartesian waypoint rules:
clearance, then jaw gap, then wrist relative to the object), jaw timing and one planner reminder; the second
pass cuts the skill into substages, each with allowed primitives, a duration hint, ordered waypoints (role,
geometric `where`, jaw, primitive) and a local success test. Here both passes are written down from the
structure of the scripted demonstrations (`world/demos.py`), which stand in for teleoperation.

The paper uses six substages; these two families need three each (reach / act / finish), because the scripted
demonstrations have three contact milestones: fingers at the object, object moved (lifted / pulled), object
returned and hand withdrawn.

`where` names a geometric rule the proposer evaluates (planner/skills.py); `params` are the metric parameters a
proposal fills in (nominal value from the demonstrations, and the gross mistakes a proposer makes);
`refine` maps a judge failure code to the parameters a refinement revises.
"""

from __future__ import annotations

from dataclasses import dataclass, field

OPEN = 0.08  # jaw opening (m)
CLOSED = 0.0


@dataclass(frozen=True)
class WaypointRule:
    role: str
    where: str  # geometric rule name (no metres here)
    jaw: float
    primitive: str  # MOVE | GRIP | RELEASE | HOLD | HOME
    duration_s: float


@dataclass(frozen=True)
class Param:
    nominal: float  # metres
    noise_m: float  # natural spread of a correct proposal (1 sigma)
    mistakes: tuple[float, ...] = ()  # gross values a wrong proposal writes instead (offsets from nominal)


@dataclass(frozen=True)
class Substage:
    name: str
    primitives: tuple[str, ...]
    waypoints: tuple[WaypointRule, ...]
    params: dict[str, Param]
    success: str  # the local test, as the second pass writes it (the judge implements it)
    refine: dict[str, tuple[str, ...]] = field(default_factory=dict)  # failure code -> parameters to revise


@dataclass(frozen=True)
class MotionNote:
    family: str
    text: str  # the first pass's prose: motion, jaw timing, contact, withdrawal, waypoint rules
    reminder: str  # the one-sentence planner reminder
    pitches_deg: tuple[int, ...]  # wrist pitches (deg below horizontal) in the order the demos try them
    substages: tuple[Substage, ...]
    whole_skill_success: str


GRASP_CUP = MotionNote(
    family="grasp_cup",
    text=("The arm on the cup's side moves its open jaw (8 cm) to a standoff 10 cm behind the cup along the approach "
          "axis and 2 cm higher, then slides straight in until the cup is between the fingers at about 4.5 cm "
          "above the table. The jaw closes while the wrist is still, the cup is lifted about 9.5 cm and held, set "
          "down at its start, released, and the hand rises 6 cm and withdraws backwards before going home."),
    reminder=("If the standoff is skipped and one straight MOVE is sent into the cup, the wrist is still parked, the "
              "fingers meet the rim or the wall, and the cup is pushed or tipped."),
    pitches_deg=(40, 50, 30, 60, 20, 70, 10, 0),
    substages=(
        Substage(
            "reach", ("MOVE",),
            (WaypointRule("pre_grasp", "standoff_behind_cup", OPEN, "MOVE", 1.3),
             WaypointRule("approach", "cup_between_fingers", OPEN, "MOVE", 0.9)),
            {"grasp_dz": Param(0.045, 0.003, (0.045, 0.060)),
             "along": Param(0.0, 0.003, (-0.040, 0.035)),
             "lateral": Param(0.0, 0.002, (-0.030, 0.030))},
            "open fingers straddle the cup at grasp height; the cup has not moved or tipped",
            {"missed_object": ("along", "lateral", "grasp_dz"), "object_disturbed": ("along", "lateral")}),
        Substage(
            "grasp_lift", ("GRIP", "MOVE", "HOLD"),
            (WaypointRule("close", "hold_position", CLOSED, "GRIP", 0.5),
             WaypointRule("lift", "straight_up", CLOSED, "MOVE", 0.9),
             WaypointRule("hold", "hold_position", CLOSED, "HOLD", 0.3)),
            {"lift": Param(0.095, 0.008, (-0.075, -0.060))},
            "the cup is held and its base is at least 5 cm above the table at the end",
            {"not_lifted": ("lift",)}),
        Substage(
            "place_release", ("MOVE", "RELEASE", "HOME", "HOLD"),
            (WaypointRule("place", "set_down_at_start", CLOSED, "MOVE", 0.9),
             WaypointRule("release", "hold_position", OPEN, "RELEASE", 0.45),
             WaypointRule("rise", "straight_up", OPEN, "MOVE", 0.5),
             WaypointRule("retreat", "back_along_approach", OPEN, "MOVE", 0.6),
             WaypointRule("home", "home", 0.06, "HOME", 1.0),
             WaypointRule("settle", "hold_position", 0.06, "HOLD", 0.7)),
            {"place_dz": Param(0.004, 0.002, (0.060, 0.045)),
             "rise": Param(0.06, 0.005, (-0.055,))},
            "the cup stands upright on the table near its start and the hand has withdrawn",
            {"not_placed": ("place_dz",), "tipped_over": ("place_dz", "rise"), "misplaced": ("place_dz",),
             "not_released": ("rise",)}),
    ),
    whole_skill_success=("the cup is lifted at least 5 cm, then stands upright on the table within 5 cm of its start "
                         "after the gripper releases and withdraws"),
)

OPEN_CLOSE_DRAWER = MotionNote(
    family="open_close_drawer",
    text=("The right arm brings the open jaw to 8 cm in front of the drawer's knob and 1.5 cm higher, moves in until "
          "the knob stem is between the fingers, closes, pulls the drawer straight toward the robot about 11.5 cm "
          "and holds; then pushes it back 1.2 cm past closed, opens, withdraws 8 cm and goes home."),
    reminder=("If the standoff is skipped and one straight MOVE is sent at the knob, the fingers hit the knob's "
              "face and push the closed drawer instead of enclosing the stem."),
    pitches_deg=(30, 40, 20, 50, 10, 60, 0),
    substages=(
        Substage(
            "reach_knob", ("MOVE",),
            (WaypointRule("pre_knob", "standoff_before_knob", OPEN, "MOVE", 1.3),
             WaypointRule("reach_knob", "knob_stem_between_fingers", OPEN, "MOVE", 0.8)),
            {"knob_dx": Param(0.0, 0.002, (-0.035, 0.035)),
             "knob_dz": Param(0.0, 0.002, (0.035, -0.030))},
            "open fingers enclose the knob stem; the drawer has not moved",
            {"missed_object": ("knob_dx", "knob_dz"), "object_disturbed": ("knob_dx", "knob_dz")}),
        Substage(
            "grip_pull", ("GRIP", "MOVE", "HOLD"),
            (WaypointRule("grip_knob", "hold_position", CLOSED, "GRIP", 0.45),
             WaypointRule("pull", "toward_robot", CLOSED, "MOVE", 1.2),
             WaypointRule("hold_open", "hold_position", CLOSED, "HOLD", 0.3)),
            {"pull": Param(0.115, 0.006, (-0.075, -0.060))},
            "the drawer is open at least 8 cm at the end",
            {"not_opened": ("pull",)}),
        Substage(
            "push_release", ("MOVE", "RELEASE", "HOME", "HOLD"),
            (WaypointRule("push", "past_closed", CLOSED, "MOVE", 1.2),
             WaypointRule("release", "hold_position", OPEN, "RELEASE", 0.4),
             WaypointRule("retreat", "back_along_approach", OPEN, "MOVE", 0.7),
             WaypointRule("home", "home", 0.06, "HOME", 1.0),
             WaypointRule("settle", "hold_position", 0.06, "HOLD", 0.7)),
            {"push_past": Param(0.012, 0.003, (-0.060, -0.050))},
            "the drawer is closed to within 3 cm and the hand has withdrawn",
            {"not_closed": ("push_past",)}),
    ),
    whole_skill_success="the drawer opens at least 8 cm and then closes to within 3 cm",
)

NOTES: dict[str, MotionNote] = {n.family: n for n in (GRASP_CUP, OPEN_CLOSE_DRAWER)}
