"""Success filtering of seed 0, as the paper's judge does it: from stills (Appendix "Success filtering").

Each seed-0 rollout is judged against its family's success condition (Table tab:task_def) using the object
states at the inspection stills only — 0, 50 and 100 %, and for grasp also 60, 70, 75 and 80 % — the way a VLM
judge sees three (or seven) pictures. The thresholds are the outcome checks' own (`world.outcomes`). The
full-trajectory outcome check is recorded beside the verdict as a cross-check, not used to decide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vptwin_rt.world import outcomes as O
from vptwin_rt.world.families import relocation_target
from vptwin_rt.world.outcomes import Outcome, PoseTrajectory, check_outcome, drawer_openings, tilt_deg

INSPECTION = (0.0, 0.5, 1.0)
GRASP_INSPECTION = (0.0, 0.5, 0.6, 0.7, 0.75, 0.8, 1.0)
# Three stills show only part of a wiping stroke, so the towel's visible shift may be smaller than its maximum.
WIPE_STILL_SHIFT_MIN = O.WIPE_SLIDE_MIN / 2


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str
    failure_mode: str
    keyframes: dict[str, str]
    trajectory_check: str  # the full-trajectory outcome check, recorded for comparison

    def record(self) -> dict[str, str]:
        return {"filter.accepted": str(self.accepted).lower(), "filter.reason": self.reason,
                "filter.failure_mode": self.failure_mode, "filter.trajectory_check": self.trajectory_check,
                **{f"filter.{k}": v for k, v in self.keyframes.items()}}


def inspection_fractions(family: str) -> tuple[float, ...]:
    return GRASP_INSPECTION if family == "grasp_cup" else INSPECTION


def still_indices(n_frames: int, fractions: tuple[float, ...]) -> list[int]:
    return [int(round(f * (n_frames - 1))) for f in fractions]


def _state_summary(family: str, tr: PoseTrajectory, i: int) -> str:
    if family in ("open_close_drawer", "place_cube_drawer"):
        return f"drawer_open_cm={drawer_openings(tr)[i] * 100:.1f}"
    name = "towel" if family == "wipe_table" else "cup"
    p = tr.p(name)[i]
    return f"{name}_xyz_cm={','.join(f'{v * 100:.1f}' for v in p)}"


def _fail(mode: str, reason: str) -> Outcome:
    return Outcome(False, mode, reason)


def _ok(reason: str) -> Outcome:
    return Outcome(True, "", reason)


def _judge_grasp(variant: str, s: PoseTrajectory) -> Outcome:
    p, q = s.p("cup"), s.q("cup")
    lift = float((p[1:-1, 2] - p[0, 2]).max())
    if lift < O.LIFT_MIN:
        return _fail("not_lifted", f"no mid-episode still shows the cup lifted {O.LIFT_MIN * 100:.0f} cm "
                     f"(best {lift * 100:.1f} cm)")
    if tilt_deg(q[-1]) > O.UPRIGHT_TILT_MAX_DEG:
        return _fail("tipped_over", f"cup tilted {tilt_deg(q[-1]):.0f} deg in the last still")
    if p[-1, 2] - p[0, 2] > O.ON_TABLE_TOL:
        return _fail("not_placed", "cup is not back on the table in the last still")
    target = relocation_target(p[0, :2]) if variant.endswith("relocate") else p[0, :2]
    tol = O.RELOCATE_TOL if variant.endswith("relocate") else O.NEAR_START_MAX
    dist = float(np.linalg.norm(p[-1, :2] - target))
    if dist > tol:
        return _fail("misplaced", f"cup ends {dist * 100:.1f} cm from its target (max {tol * 100:.0f})")
    return _ok(f"stills: lifted {lift * 100:.1f} cm, upright, {dist * 100:.1f} cm from target")


def _judge_cube(variant: str, s: PoseTrajectory) -> Outcome:
    cube = s.p("cube")
    if np.linalg.norm(cube[-1, :2] - cube[0, :2]) < O.NEAR_START_MAX:
        return _fail("cube_outside", "cube is still at its starting place in the last still")
    return O.check_place_cube_drawer(variant, s)  # reads only the widest opening and the last frame


def _judge_wipe(variant: str, s: PoseTrajectory) -> Outcome:
    c = s.p("towel")
    shift = np.linalg.norm(c[:, :2] - c[0, :2], axis=1)
    if float((c[:, 2] - c[0, 2]).max()) > O.WIPE_LIFT_MAX:
        return _fail("carried_away", "a still shows the towel lifted off the table")
    if shift.max() < WIPE_STILL_SHIFT_MIN:
        return _fail("no_wipe", f"towel shifted only {shift.max() * 100:.1f} cm across the stills")
    if shift[-1] > O.WIPE_LOCAL_MAX:
        return _fail("displaced", f"towel ends {shift[-1] * 100:.1f} cm from its start")
    return _ok(f"stills: towel shifted up to {shift.max() * 100:.1f} cm and rests nearby")


def _judge_remove_cloth(variant: str, s: PoseTrajectory) -> Outcome:
    cup_p, cup_q = s.p("cup"), s.q("cup")
    if tilt_deg(cup_q[-1]) > O.UPRIGHT_TILT_MAX_DEG:
        return _fail("tipped_over", "cup is not standing in the last still")
    moved = float(np.linalg.norm(cup_p[-1, :2] - cup_p[0, :2]))
    if moved > O.NEAR_START_MAX or cup_p[-1, 2] - cup_p[0, 2] > O.ON_TABLE_TOL:
        return _fail("cup_moved", f"cup moved {moved * 100:.1f} cm / left the table with the cloth")
    pts = np.concatenate([s.prefixed("cloth/v")[-1], s.p("cloth")[-1:]])
    if O._cloth_over(pts, cup_p[-1, :2], cup_p[-1, 2]):
        return _fail("still_covered", "cloth still over the cup in the last still")
    return _ok("stills: cloth off, cup standing near its place")


_JUDGES = {
    "grasp_cup": _judge_grasp,
    "open_close_drawer": O.check_open_close_drawer,  # reads only the widest opening and the last frame
    "place_cube_drawer": _judge_cube,
    "wipe_table": _judge_wipe,
    "remove_cloth": _judge_remove_cloth,
    "pickup_cup_cloth": O.check_pickup_cup_cloth,  # that check reads only the final arrangement (last still)
}


def outcome_of(family: str, variant: str, names: list[str], pos: np.ndarray, quat: np.ndarray) -> Outcome:
    return check_outcome(family, variant, PoseTrajectory(list(names), pos, quat))


def judge_stills(family: str, variant: str, tr: PoseTrajectory, fractions=None) -> Outcome:
    """The family's success condition judged on the inspection stills of a trajectory (by default the family's
    inspection fractions; the planner's baseline passes 0, 20, ..., 100 %)."""
    idx = still_indices(len(tr.pos), fractions or inspection_fractions(family))
    return _JUDGES[family](variant, PoseTrajectory(tr.names, tr.pos[idx], tr.quat[idx]))


def success_filter(family: str, variant: str, seed0) -> Verdict:
    """Verdict on a seed-0 rollout (anything with names, pos (T, n, 3), quat (T, n, 4))."""
    tr = PoseTrajectory(list(seed0.names), seed0.pos, seed0.quat)
    verdict = judge_stills(family, variant, tr)
    trajectory = check_outcome(family, variant, tr)
    idx = still_indices(len(tr.pos), inspection_fractions(family))
    frames = {f"at_{round(f * 100)}pct": _state_summary(family, tr, i)
              for f, i in zip(inspection_fractions(family), idx)}
    return Verdict(verdict.success, verdict.reason, verdict.failure_mode, frames,
                   f"{'success' if trajectory.success else trajectory.failure_mode}: {trajectory.reason}")
