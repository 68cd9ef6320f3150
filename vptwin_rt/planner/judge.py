"""The substages' local success tests, twice: b_sim on the seed-0 twin state, b_vp on predicted stills.

b_sim reads the committed-prefix + candidate rollout of seed 0 (object poses, TCP, drawer opening: the twin is
ours, its state is what the paper's Isaac window shows). b_vp sees only pixels — the current image and the
predicted stills at 0, 20, ..., 100 % — and measures them with the scene parser's camera model (the slot from
RECONSTRUCT) and OpenCV cues, each against the frame's own table colour so a prediction in another colour domain
is judged fairly: bare table where the cup stood (lifted / moved; a gripper occluding the base is dark, not
table), an upright cup silhouette, dark gripper pixels at the cup, the yellow knob hidden by the hand, and the
tray covering the table in front of the cabinet.
Each check returns a `Check`: pass / fail, a failure code the refiner understands, a sentence, and a closeness
score (1 = comfortably passing) used to rank candidates in critic mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vptwin_rt.twin.perception import Camera, red_mask, table_region
from vptwin_rt.world import objects as O
from vptwin_rt.world import outcomes as OC
from vptwin_rt.world import rig

STILLS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)  # predicted stills shown to JUDGE (both families)
TCP_AT_OBJECT_MAX = 0.015
DISTURB_MAX = 0.01
VACATED_MIN = 0.6  # the cup has left its spot: this much of its I0 base region shows bare table
VACATED_MAX_PLACED = 0.45
DARK_NEAR_MIN = 12  # dark (gripper) pixels on or next to the cup's image region
KNOB_VISIBLE_MIN = 2
CUP_RADIUS = 0.03
TRAY_COVER_OPEN = 0.85  # fraction of the strip in front of the cabinet the extended tray covers
TRAY_COVER_CLOSED = 0.25


@dataclass(frozen=True)
class Check:
    ok: bool
    code: str  # "" on pass
    text: str
    score: float


def _pass(text: str, score: float = 1.0) -> Check:
    return Check(True, "", text, score)


def _fail(code: str, text: str, score: float) -> Check:
    return Check(False, code, text, float(np.clip(score, 0.0, 0.99)))


# ---- b_sim ------------------------------------------------------------------------------------------------------
def sim_check(family: str, index: int, roll, arm: str, start: np.ndarray, drawer: O.Drawer | None) -> Check:
    """Substage `index`'s test on the seed-0 rollout `roll` (planner.twin.Rollout); `start` is the object's
    position before the first substage."""
    tcp = roll.tcp[arm][-1]
    if family == "grasp_cup":
        p, q = roll.pos[:, roll.names.index("cup")], roll.quat[:, roll.names.index("cup")]
        moved = float(np.linalg.norm(p[-1, :2] - start[:2]))
        tilt = float(OC.tilt_deg(q[-1]))
        rise = float(p[-1, 2] - start[2])
        if index == 0:
            off = float(np.linalg.norm(tcp[:2] - p[-1, :2]))
            height = float(tcp[2] - rig.TABLE_TOP_Z)
            if moved > DISTURB_MAX or tilt > 8:
                return _fail("object_disturbed", f"sim: cup pushed {moved * 100:.1f} cm / tilted {tilt:.0f} deg",
                             0.3)
            if off > TCP_AT_OBJECT_MAX or not 0.025 < height < 0.07:
                return _fail("missed_object", f"sim: fingers {off * 100:.1f} cm from the cup axis at "
                             f"{height * 100:.1f} cm height", 0.5 - off)
            return _pass(f"sim: fingers around the cup ({off * 100:.1f} cm off axis)")
        if index == 1:
            if rise < OC.LIFT_MIN:
                return _fail("not_lifted", f"sim: cup base {rise * 100:.1f} cm up (needs 5)", rise / OC.LIFT_MIN)
            return _pass(f"sim: cup lifted {rise * 100:.1f} cm")
        if tilt > OC.UPRIGHT_TILT_MAX_DEG:
            return _fail("tipped_over", f"sim: cup tilted {tilt:.0f} deg", 0.2)
        if rise > OC.ON_TABLE_TOL:
            return _fail("not_placed", f"sim: cup base still {rise * 100:.1f} cm up", 0.4)
        if moved > OC.NEAR_START_MAX:
            return _fail("misplaced", f"sim: cup {moved * 100:.1f} cm from its start", 0.5)
        if np.linalg.norm(tcp - p[-1]) < 0.05:
            return _fail("not_released", "sim: hand still at the cup", 0.7)
        return _pass(f"sim: cup upright {moved * 100:.1f} cm from its start")
    opening = float(roll.opening[-1])
    if index == 0:
        knob = drawer.knob_world(opening)
        off = float(np.linalg.norm(tcp - knob))
        if opening > DISTURB_MAX:
            return _fail("object_disturbed", f"sim: drawer pushed to {opening * 100:.1f} cm", 0.3)
        if off > TCP_AT_OBJECT_MAX:
            return _fail("missed_object", f"sim: fingers {off * 100:.1f} cm from the knob stem", 0.5 - off)
        return _pass(f"sim: fingers at the knob ({off * 100:.1f} cm)")
    if index == 1:
        if opening < OC.DRAWER_OPEN_MIN:
            return _fail("not_opened", f"sim: drawer open {opening * 100:.1f} cm (needs 8)",
                         opening / OC.DRAWER_OPEN_MIN)
        return _pass(f"sim: drawer open {opening * 100:.1f} cm")
    if opening > OC.DRAWER_CLOSED_MAX:
        return _fail("not_closed", f"sim: drawer still {opening * 100:.1f} cm open", 1 - opening / 0.15)
    return _pass(f"sim: drawer closed to {opening * 100:.1f} cm")


# ---- b_vp (pixels only) -------------------------------------------------------------------------------------------
def object_mask(rgb: np.ndarray) -> np.ndarray:
    """The largest saturated green/blue component (the cup), as a boolean mask."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    mask = ((h >= 35) & (h <= 130) & (s > 80) & (v > 40) & ~red_mask(rgb)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, 8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def dark_mask(rgb: np.ndarray) -> np.ndarray:
    """Dark, unsaturated pixels: the black gripper (the backdrop is excluded by the callers' regions)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return (hsv[..., 2] < 50) & (hsv[..., 1] < 90)


def projected(cam: Camera, points: np.ndarray) -> np.ndarray:
    """Image mask of the convex hull of world points."""
    uv = cam.project(points).astype(np.float32)
    mask = np.zeros((cam.height, cam.width), np.uint8)
    cv2.fillConvexPoly(mask, np.round(cv2.convexHull(uv)).astype(np.int32).reshape(-1, 2), 1)
    return mask.astype(bool)


def cup_region(cam: Camera, slot_xy: np.ndarray, z_lo: float, z_hi: float, radius: float = CUP_RADIUS) -> np.ndarray:
    """Where a cup standing at the slot appears between heights z_lo and z_hi above the table."""
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.c_[slot_xy[0] + radius * np.cos(ang), slot_xy[1] + radius * np.sin(ang)]
    pts = [np.c_[ring, np.full(16, rig.TABLE_TOP_Z + z)] for z in (z_lo, z_hi)]
    return projected(cam, np.concatenate(pts))


def table_like(rgb: np.ndarray, exclude: np.ndarray) -> np.ndarray:
    """Pixels whose colour is the table's, measured against this frame's own tabletop (outside `exclude`), so
    a prediction in another colour domain than I0 is judged against its own table."""
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    cam = Camera(rgb.shape[1], rgb.shape[0])
    table = table_region(cam) & ~exclude & ~red_mask(rgb) & ~dark_mask(rgb)
    median = np.median(lab[table], axis=0)
    chroma = np.linalg.norm(lab[..., 1:] - median[1:], axis=-1)
    return (chroma < 10) & (np.abs(lab[..., 0] - median[0]) < 35)


def vacated(rgb: np.ndarray, slot_xy: np.ndarray) -> float:
    """Fraction of the cup's standing region (its lowest 3 cm at the slot) where bare table shows."""
    cam = Camera(rgb.shape[1], rgb.shape[0])
    base = cup_region(cam, slot_xy, 0.0, 0.03)
    return float(table_like(rgb, cup_region(cam, slot_xy, 0.0, 0.12, 0.05))[base].mean())


def gripper_near(rgb: np.ndarray, region: np.ndarray, grow: int = 2) -> int:
    """Dark pixels on or next to `region`, below the horizon (the backdrop is dark too)."""
    cam = Camera(rgb.shape[1], rgb.shape[0])
    near = cv2.dilate(region.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)).astype(bool)
    rows = np.flatnonzero(table_region(cam).any(axis=1))
    near[: rows.min()] = False
    return int((dark_mask(rgb) & near).sum())


def upright(rgb: np.ndarray, slot_xy: np.ndarray) -> bool:
    """A cup-coloured silhouette at the slot that is taller than wide (a lying cup is wider than tall)."""
    mask = object_mask(rgb)
    cam = Camera(rgb.shape[1], rgb.shape[0])
    if mask.sum() < 0.3 * cup_region(cam, slot_xy, 0.0, 0.10).sum():
        return False
    ys, xs = np.nonzero(mask)
    return (ys.max() - ys.min() + 1) >= 0.9 * (xs.max() - xs.min() + 1)


def tray_strip(cam: Camera, drawer: O.Drawer) -> np.ndarray:
    """Mask of the table in front of the cabinet's left half (the right arm reaches from the right)."""
    x0, x1 = drawer.pos[0] - drawer.width / 2 + 0.015, drawer.pos[0] - 0.02
    front = drawer.pos[1] - drawer.depth / 2
    y0, y1 = front - 0.075, front - 0.02
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return projected(cam, np.c_[corners, np.full(4, rig.TABLE_TOP_Z)])


def tray_cover(rgb: np.ndarray, drawer: O.Drawer) -> float:
    """Fraction of the strip in front of the cabinet that is not bare table (the tray slid over it)."""
    cam = Camera(rgb.shape[1], rgb.shape[0])
    strip = tray_strip(cam, drawer)
    return float(1.0 - table_like(rgb, strip)[strip].mean())


def vp_check(family: str, index: int, stills: list[np.ndarray], slot_xy: np.ndarray,
             drawer: O.Drawer | None) -> Check:
    """Substage `index`'s test on predicted stills (the last one is the substage's end)."""
    end = stills[-1]
    cam = Camera(end.shape[1], end.shape[0])
    if family == "grasp_cup":
        gone = vacated(end, slot_xy)
        dark = gripper_near(end, cup_region(cam, slot_xy, 0.0, 0.10))
        if index == 0:
            if gone > VACATED_MIN:
                return _fail("object_disturbed", f"video: the cup left its spot ({gone:.2f} of its base is table)",
                             0.3)
            if dark < DARK_NEAR_MIN:
                return _fail("missed_object", f"video: no gripper at the cup ({dark} px)", 0.5)
            return _pass(f"video: gripper at the standing cup ({dark} px)")
        if index == 1:
            if gone < VACATED_MIN:
                return _fail("not_lifted", f"video: the cup still stands on its spot ({gone:.2f} vacated)", gone)
            return _pass(f"video: the cup is up, its spot is bare ({gone:.2f})")
        if gone > VACATED_MAX_PLACED:
            return _fail("misplaced", f"video: no cup back on its spot ({gone:.2f} vacated)", 1 - gone)
        if not upright(end, slot_xy):
            return _fail("tipped_over", "video: no upright cup at the end", 0.2)
        return _pass(f"video: cup standing on its spot ({gone:.2f} vacated)")
    cover = tray_cover(end, drawer)
    knob = knob_pixels(end, cam.project(drawer.knob_world(0.0)))
    if index == 0:
        if knob >= KNOB_VISIBLE_MIN:
            return _fail("missed_object", f"video: the knob is in plain view ({knob} px), no hand at it", 0.5)
        return _pass(f"video: the hand covers the knob ({knob} px visible)")
    if index == 1:  # weak from this camera: the forearm hides the drawer front (see docs/planner.md)
        if cover < TRAY_COVER_OPEN or knob >= KNOB_VISIBLE_MIN:
            return _fail("not_opened", f"video: strip in front {cover:.2f} covered, knob at rest {knob} px", cover)
        return _pass(f"video: strip in front covered ({cover:.2f}), knob left its rest")
    if cover > TRAY_COVER_CLOSED:
        return _fail("not_closed", f"video: tray still covers {cover:.2f} of the strip", 1 - cover)
    return _pass(f"video: drawer front back in place ({cover:.2f})")


def knob_pixels(rgb: np.ndarray, uv: np.ndarray, radius: int = 2) -> int:
    """Yellow (knob) pixels within `radius` of the knob's rest position in the image."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    yellow = (hsv[..., 0] >= 18) & (hsv[..., 0] <= 34) & (hsv[..., 1] > 100) & (hsv[..., 2] > 90)
    u, v = np.round(uv).astype(int)
    return int(yellow[max(v - radius, 0):v + radius + 1, max(u - radius, 0):u + radius + 1].sum())


def stills_of(current: np.ndarray, predicted: np.ndarray) -> list[np.ndarray]:
    """The JUDGE stills at 0..100 %: the current image then the predicted frames."""
    frames = [current, *predicted]
    return [frames[int(round(f * (len(frames) - 1)))] for f in STILLS]
