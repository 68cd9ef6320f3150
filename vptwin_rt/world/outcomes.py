"""Task outcome checks from object-pose trajectories (15 Hz samples of `Simulator.object_poses()`).

Each check returns `Outcome(success, failure_mode, reason)`. Thresholds (metres, degrees, frames) are named
constants below; the paper's criteria are: grasp lifts >= 5 cm and the cup ends upright and stable over the last
8 frames; the drawer opens >= 8 cm and then closes to within 3 cm. The cloth, towel and cube checks are the
analogous written-down versions of Table `tab:task_def`'s success conditions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vptwin_rt.world.families import get_family, relocation_target
from vptwin_rt.world.rig import TABLE_TOP_Z

LIFT_MIN = 0.05
STABLE_FRAMES = 8
STABLE_MOTION_MAX = 0.004  # max displacement within the last frames
UPRIGHT_TILT_MAX_DEG = 12.0
NEAR_START_MAX = 0.05  # "near where it began"
RELOCATE_TOL = 0.05
ON_TABLE_TOL = 0.012  # cup base height above its start
DRAWER_OPEN_MIN = 0.08
DRAWER_CLOSED_MAX = 0.03
DRAWER_FULLY_CLOSED_MAX = 0.02  # place_cube_drawer: "pushed fully closed"
WIPE_SLIDE_MIN = 0.01  # the towel must visibly move with the stroke
WIPE_LOCAL_MAX = 0.08  # ... and stay in roughly the same area
WIPE_LIFT_MAX = 0.03
CLOTH_CLEAR_RADIUS = 0.07  # no cloth sample above the cup's footprint within this radius
CLOTH_ON_TABLE = 0.015  # a cloth vertex lower than this above the table counts as lying on the table
PICKUP_CLEAR_HEIGHT = 0.10  # cup base this high above the table = carried away


@dataclass(frozen=True)
class Outcome:
    success: bool
    failure_mode: str  # "" on success
    reason: str


@dataclass
class PoseTrajectory:
    """names (n,), positions (T, n, 3), quaternions wxyz (T, n, 4)."""

    names: list[str]
    pos: np.ndarray
    quat: np.ndarray

    @classmethod
    def from_samples(cls, samples: list[tuple[list[str], np.ndarray, np.ndarray]]) -> PoseTrajectory:
        names = list(samples[0][0])
        return cls(names, np.stack([s[1] for s in samples]), np.stack([s[2] for s in samples]))

    def p(self, name: str) -> np.ndarray:
        return self.pos[:, self.names.index(name)]

    def q(self, name: str) -> np.ndarray:
        return self.quat[:, self.names.index(name)]

    def prefixed(self, prefix: str) -> np.ndarray:
        """(T, k, 3) positions of every pose named prefix + '<something>'."""
        idx = [i for i, n in enumerate(self.names) if n.startswith(prefix)]
        return self.pos[:, idx]


def tilt_deg(quat_wxyz: np.ndarray) -> np.ndarray:
    """Angle between the body z axis and world z, for (..., 4) quaternions."""
    w, x, y, z = np.moveaxis(np.asarray(quat_wxyz, float), -1, 0)
    zz = 1 - 2 * (x * x + y * y)  # R[2, 2]
    return np.degrees(np.arccos(np.clip(zz, -1, 1)))


def _ok(reason: str) -> Outcome:
    return Outcome(True, "", reason)


def _fail(mode: str, reason: str) -> Outcome:
    return Outcome(False, mode, reason)


def _settled(p: np.ndarray, quat: np.ndarray, what: str) -> Outcome | None:
    """None when the last STABLE_FRAMES are upright and still, else the failure."""
    tail = slice(-STABLE_FRAMES, None)
    tilt = tilt_deg(quat[tail]).max()
    if tilt > UPRIGHT_TILT_MAX_DEG:
        return _fail("tipped_over", f"{what} tilted {tilt:.0f} deg at the end (max {UPRIGHT_TILT_MAX_DEG:.0f})")
    motion = np.linalg.norm(p[tail] - p[-1], axis=1).max()
    if motion > STABLE_MOTION_MAX:
        return _fail("unstable", f"{what} still moving {motion * 100:.1f} cm over the last {STABLE_FRAMES} frames")
    return None


def check_grasp_cup(variant: str, tr: PoseTrajectory) -> Outcome:
    p, q = tr.p("cup"), tr.q("cup")
    lift = float((p[:, 2] - p[0, 2]).max())
    if lift < LIFT_MIN:
        return _fail("not_lifted", f"cup rose {lift * 100:.1f} cm (needs {LIFT_MIN * 100:.0f})")
    if (bad := _settled(p, q, "cup")) is not None:
        return bad
    if p[-1, 2] - p[0, 2] > ON_TABLE_TOL:
        return _fail("not_placed", f"cup ends {100 * (p[-1, 2] - p[0, 2]):.1f} cm above its start height")
    target = relocation_target(p[0, :2]) if variant.endswith("relocate") else p[0, :2]
    dist = float(np.linalg.norm(p[-1, :2] - target))
    tol = RELOCATE_TOL if variant.endswith("relocate") else NEAR_START_MAX
    if dist > tol:
        return _fail("misplaced", f"cup ends {dist * 100:.1f} cm from its target (max {tol * 100:.0f})")
    return _ok(f"lifted {lift * 100:.1f} cm, upright, {dist * 100:.1f} cm from target")


def drawer_openings(tr: PoseTrajectory, name: str = "drawer") -> np.ndarray:
    """Opening (m) per frame: the tray's displacement from its first-frame pose relative to the cabinet."""
    rel = tr.p(name) - tr.p(f"{name}/cabinet")
    return np.linalg.norm(rel - rel[0], axis=1)


def check_open_close_drawer(variant: str, tr: PoseTrajectory) -> Outcome:
    o = drawer_openings(tr)
    peak_i = int(np.argmax(o))
    if o[peak_i] < DRAWER_OPEN_MIN:
        return _fail("never_opened", f"drawer opened {o[peak_i] * 100:.1f} cm (needs {DRAWER_OPEN_MIN * 100:.0f})")
    if o[-1] > DRAWER_CLOSED_MAX:
        return _fail(
            "not_closed", f"drawer still {o[-1] * 100:.1f} cm open at the end (max {DRAWER_CLOSED_MAX * 100:.0f})"
        )
    return _ok(f"opened {o[peak_i] * 100:.1f} cm, closed to {o[-1] * 100:.1f} cm")


def check_place_cube_drawer(variant: str, tr: PoseTrajectory, drawer_size=(0.20, 0.20, 0.07)) -> Outcome:
    o = drawer_openings(tr)
    if o.max() < DRAWER_OPEN_MIN:
        return _fail("never_opened", f"drawer opened {o.max() * 100:.1f} cm (needs {DRAWER_OPEN_MIN * 100:.0f})")
    cube, cab = tr.p("cube"), tr.p("drawer/cabinet")
    rel = cube[-1] - cab[-1]
    inside = abs(rel[0]) < drawer_size[0] / 2 and abs(rel[1]) < drawer_size[1] / 2 and 0 < rel[2] < drawer_size[2]
    if not inside:
        return _fail("cube_outside", f"cube ends at {np.round(rel * 100, 1).tolist()} cm from the cabinet origin")
    if o[-1] > DRAWER_FULLY_CLOSED_MAX:
        return _fail("not_closed", f"drawer still {o[-1] * 100:.1f} cm open (max {DRAWER_FULLY_CLOSED_MAX * 100:.0f})")
    return _ok(f"opened {o.max() * 100:.1f} cm, cube inside, closed to {o[-1] * 100:.1f} cm")


def check_wipe_table(variant: str, tr: PoseTrajectory) -> Outcome:
    c = tr.p("towel")
    disp = np.linalg.norm(c[:, :2] - c[0, :2], axis=1)
    lift = float((c[:, 2] - c[0, 2]).max())
    if lift > WIPE_LIFT_MAX:
        return _fail("carried_away", f"towel lifted {lift * 100:.1f} cm off the table")
    if disp.max() < WIPE_SLIDE_MIN:
        return _fail("no_wipe", f"towel slid only {disp.max() * 100:.1f} cm (needs {WIPE_SLIDE_MIN * 100:.0f})")
    if disp[-1] > WIPE_LOCAL_MAX:
        return _fail("displaced", f"towel ends {disp[-1] * 100:.1f} cm from its start (max {WIPE_LOCAL_MAX * 100:.0f})")
    return _ok(f"towel slid up to {disp.max() * 100:.1f} cm, ends {disp[-1] * 100:.1f} cm from start")


def _cloth_over(cloth_pts: np.ndarray, cup_xy: np.ndarray, cup_base_z: float) -> int:
    """Number of cloth samples above the cup's base height within CLOTH_CLEAR_RADIUS of the cup axis."""
    horiz = np.linalg.norm(cloth_pts[:, :2] - cup_xy, axis=1)
    return int(np.sum((horiz < CLOTH_CLEAR_RADIUS) & (cloth_pts[:, 2] > cup_base_z + 0.03)))


def check_remove_cloth(variant: str, tr: PoseTrajectory) -> Outcome:
    cup_p, cup_q = tr.p("cup"), tr.q("cup")
    if (bad := _settled(cup_p, cup_q, "cup")) is not None:
        return bad
    moved = float(np.linalg.norm(cup_p[-1, :2] - cup_p[0, :2]))
    if moved > NEAR_START_MAX or cup_p[-1, 2] - cup_p[0, 2] > ON_TABLE_TOL:
        return _fail("cup_moved", f"cup moved {moved * 100:.1f} cm / left the table with the cloth")
    pts = np.concatenate([tr.prefixed("cloth/v")[-1], tr.p("cloth")[-1:]])
    over = _cloth_over(pts, cup_p[-1, :2], cup_p[-1, 2])
    if over:
        return _fail("still_covered", f"{over} cloth samples still over the cup")
    return _ok(f"cloth off, cup upright {moved * 100:.1f} cm from start")


def check_pickup_cup_cloth(variant: str, tr: PoseTrajectory) -> Outcome:
    cup_p = tr.p("cup")
    rise = float(cup_p[-1, 2] - TABLE_TOP_Z)
    if rise < PICKUP_CLEAR_HEIGHT:
        return _fail(
            "cup_left_behind", f"cup ends {rise * 100:.1f} cm above the table (needs {PICKUP_CLEAR_HEIGHT * 100:.0f})"
        )
    pts = tr.prefixed("cloth/v")[-1]
    low = int(np.sum(pts[:, 2] < TABLE_TOP_Z + CLOTH_ON_TABLE))
    if low:
        return _fail("cloth_left_behind", f"{low} cloth samples still lie on the table")
    return _ok(f"cup and cloth lifted; cup {rise * 100:.0f} cm above the table")


_CHECKS = {
    "grasp_cup": check_grasp_cup,
    "open_close_drawer": check_open_close_drawer,
    "place_cube_drawer": check_place_cube_drawer,
    "wipe_table": check_wipe_table,
    "remove_cloth": check_remove_cloth,
    "pickup_cup_cloth": check_pickup_cup_cloth,
}


def check_outcome(family: str, variant: str, trajectory: PoseTrajectory) -> Outcome:
    """Success / failure of an episode of `family` from its object-pose trajectory."""
    get_family(family)
    if len(trajectory.pos) < STABLE_FRAMES:
        return _fail("too_short", f"{len(trajectory.pos)} frames; needs at least {STABLE_FRAMES}")
    return _CHECKS[family](variant, trajectory)
