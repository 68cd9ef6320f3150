"""The substages' local success tests, twice: b_sim on the seed-0 twin state, b_vp on predicted stills.

b_sim reads the committed-prefix + candidate rollout of seed 0 (object poses, TCP, drawer opening: the twin is
ours, its state is what the paper's Isaac window shows). b_vp sees only pixels — the current image and the
predicted stills at 0, 20, ..., 100 % — and measures them with the scene parser's camera model (the slot from
RECONSTRUCT) and OpenCV cues, each against the frame's own table colour so a prediction in another colour domain
is judged fairly: bare table where the cup stood (lifted / moved; a gripper occluding the base is dark, not
table), an upright cup silhouette, the hand at the cup (what changed around it since I0), dark gripper pixels
left there after the withdrawal, the yellow knob hidden by the hand, and the tray covering the table in front of
the cabinet.
Each check returns a `Check`: pass / fail, a failure code the refiner understands, a sentence, and a closeness
score (1 = comfortably passing) used to rank candidates in critic mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.twin.perception import Camera, red_mask, table_region
from vptwin_rt.world import objects as O
from vptwin_rt.world import outcomes as OC
from vptwin_rt.world import rig

STILLS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)  # predicted stills shown to JUDGE (both families)
SIM_WINDOW = (0.0, 0.5, 1.0)  # the seed-0 simulation window shown to JUDGE
BASELINE_STILLS = STILLS  # the baseline's seed-0 stills
DISTURB_MAX = 0.01
VACATED_MIN = 0.6  # the cup was knocked off its spot: this much of its I0 base region shows bare table
# The cup is up: this much of its base region shows table. On predicted frames (the small bench's failmix model,
# 12 fresh episodes at three slots, `benchmarks/bvp_cues.py`) the base reads <= 0.08 bare before the lift and a
# median 0.27-1.00 while the cup is 4 cm up, where the real frames read >= 0.28: 0.6 rejected lifts the video shows.
LIFTED_MIN = 0.35
VACATED_MAX_PLACED = 0.45
DARK_NEAR_MIN = 12  # dark (gripper) pixels on or next to the cup's image region
DARK_V = 50  # HSV value below which a pixel is dark (the black gripper; the table is ~155)
# The hand is at the cup: this share of the cup's surroundings changed colour since I0 (by CHANGED_MIN in some
# channel). Predicted frames with the hand at the cup read >= 0.28 at the centre, far and left slots but one
# episode (0.08), <= 0.14 with the hand away (`benchmarks/bvp_cues.py`).
REACHED_MIN = 0.2
CHANGED_MIN = 50
KNOB_VISIBLE_MIN = 2
# The thresholds above were set on decoded predictions. With the pixel residual (docs/predictor.md) a predicted
# hand is a fainter change against the camera's own I0 and b_vp missed it: the demo's 4 critic trials, all
# executed successes, were 0/4 accepted with it and 4/4 decoded. Until the cues are set again on residual
# frames, the planner's predictor decodes (`load_judge_predictor`; the user's --predictor-option wins).
JUDGE_PREDICTOR_OPTIONS: dict = {"pixel_residual": False}
CUP_RADIUS = 0.03
TRAY_COVER_OPEN = 0.85  # fraction of the strip in front of the cabinet the extended tray covers
TRAY_COVER_CLOSED = 0.25
# The push ends with the forearm over the strip (0.71-0.99 covered on the real frames of 21 of the 22 recorded
# train demonstrations, `benchmarks/bvp_real.py`), so its end cannot show the tray back. What shows it: the
# tray slides back before the hand follows, and some still of the push has the strip mostly bare (at most 0.41
# covered on those demos; a tray that stays out keeps it covered all through).
TRAY_COVER_PUSHED = 0.6


@dataclass(frozen=True)
class Check:
    ok: bool
    code: str  # "" on pass
    text: str
    score: float
    shortfall: list[float] | None = None  # world metres the failed action fell short by (b_sim only)


def _pass(text: str, score: float = 1.0) -> Check:
    return Check(True, "", text, score)


def _fail(code: str, text: str, score: float, shortfall: list[float] | None = None) -> Check:
    return Check(False, code, text, float(np.clip(score, 0.0, 0.99)), shortfall)


# ---- b_sim ------------------------------------------------------------------------------------------------------
HAND_TOL = 0.02  # the fingertip within this of the demonstrated offset (or 3 demo spreads, if larger)
MOVED_SHARE = 0.75  # the held object moves at least this share of the shortest demonstration
RELEASED_SHARE = 0.3  # the measured jaw has opened to this share of the demo's opening (it lags the command)


def object_track(roll, kind: str) -> tuple[np.ndarray, np.ndarray]:
    i = roll.names.index(kind)
    return roll.pos[:, i], roll.quat[:, i]


def sim_check(test, roll, arm: str, kind: str, start: np.ndarray, expect: dict) -> Check:
    """A substage's derived `SuccessTest` on the seed-0 rollout `roll` (planner.twin.Rollout). `start` is the
    object's position before the first substage; `expect` holds the matched demo's numbers in world metres:
    `hand` (the fingertip's target offset from the object's start), `goal` (where the object rests after the
    held moves), `tol` (position tolerance). A failing check carries `shortfall`: the world vector the action
    fell short by."""
    p, q = object_track(roll, kind)
    tcp = roll.tcp[arm][-1]
    tilt = float(OC.tilt_deg(q[-1]))
    during = float(np.linalg.norm(p[-1] - p[0]))
    if test.kind == "hand_at":
        if during > DISTURB_MAX or tilt > OC.UPRIGHT_TILT_MAX_DEG:
            return _fail("object_disturbed", f"sim: the {kind} was pushed {during * 100:.1f} cm / tilted "
                         f"{tilt:.0f} deg before the grip", 0.3, shortfall=(start - p[-1]).tolist())
        want = p[-1] + expect["hand"]
        off = want - tcp
        if np.linalg.norm(off) > expect["tol"]:
            return _fail("missed_object", f"sim: fingertip {np.linalg.norm(off) * 100:.1f} cm from its place at the "
                         f"{kind} (short by {_cm(off)})", 0.5 - float(np.linalg.norm(off)), shortfall=off.tolist())
        return _pass(f"sim: fingertip at the {kind} ({np.linalg.norm(off) * 100:.1f} cm off)")
    if test.kind == "object_moved":
        d = np.asarray(test.params["direction"], float)
        head = expect["head"]
        d = head @ d
        moved = float((p[-1] - p[0]) @ d)
        need = MOVED_SHARE * float(test.params["min_m"])
        if moved < need:
            return _fail("not_moved", f"sim: the {kind} moved {moved * 100:.1f} cm along the demonstrated direction "
                         f"(needs {need * 100:.1f})", max(moved, 0.0) / need, shortfall=((need - moved) * d).tolist())
        return _pass(f"sim: the {kind} moved {moved * 100:.1f} cm")
    goal = expect["goal"]
    miss = goal - p[-1]
    if tilt > OC.UPRIGHT_TILT_MAX_DEG:
        return _fail("tipped_over", f"sim: the {kind} tilted {tilt:.0f} deg", 0.2)
    if test.kind == "object_at":
        if abs(miss[2]) > OC.ON_TABLE_TOL or np.linalg.norm(miss[:2]) > expect["place_tol"]:
            return _fail("misplaced", f"sim: the {kind} is {_cm(-miss)} from where the demonstration set it",
                         0.5, shortfall=miss.tolist())
        return _pass(f"sim: the {kind} rests {np.linalg.norm(miss) * 100:.1f} cm from the demonstrated spot")
    if during > DISTURB_MAX or np.linalg.norm(miss[:2]) > expect["place_tol"]:
        return _fail("object_disturbed", f"sim: the {kind} moved {during * 100:.1f} cm while the hand let go",
                     0.5, shortfall=(p[0] - p[-1]).tolist())
    if test.kind == "released":
        jaw = float(roll.end_q[7 * rig.ARMS.index(arm) + 6])
        if jaw < RELEASED_SHARE * expect["open_jaw"]:
            return _fail("not_released", f"sim: jaw at {jaw * 100:.1f} cm", 0.6)
        return _pass(f"sim: jaw open ({jaw * 100:.1f} cm), the {kind} stays")
    away = float(np.linalg.norm(tcp - p[-1]))
    need = 0.5 * float(test.params.get("min_m", 0.0))
    if away < need:
        return _fail("not_withdrawn", f"sim: the hand is {away * 100:.1f} cm from the {kind} (needs "
                     f"{need * 100:.1f})", away / max(need, 1e-9), shortfall=((tcp - p[-1]) / max(away, 1e-9)
                                                                              * (need - away)).tolist())
    return _pass(f"sim: the hand withdrew {away * 100:.1f} cm, the {kind} stays")


def _cm(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x * 100:+.1f}" for x in v) + ") cm"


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
    return (hsv[..., 2] < DARK_V) & (hsv[..., 1] < 90)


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


def _near(region: np.ndarray, grow: int) -> np.ndarray:
    return cv2.dilate(region.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)).astype(bool)


def near_below_horizon(region: np.ndarray, grow: int = 2) -> np.ndarray:
    """`region` grown by `grow` pixels, cut at the horizon (above it the backdrop is dark too)."""
    near = _near(region, grow)
    rows = np.flatnonzero(table_region(Camera(region.shape[1], region.shape[0])).any(axis=1))
    near[: rows.min()] = False
    return near


def gripper_near(rgb: np.ndarray, region: np.ndarray, grow: int = 2) -> int:
    """Dark (unsaturated) pixels on or next to `region`, below the horizon."""
    return int((dark_mask(rgb) & near_below_horizon(region, grow)).sum())


def hand_near(rgb: np.ndarray, region: np.ndarray, before: np.ndarray, grow: int = 3) -> float:
    """Share of `region`'s surroundings whose colour changed by CHANGED_MIN or more since `before` (the same
    view without the hand there). No colour and no horizon: a predicted gripper is dark but colour-cast, and at
    the far slot the hand meets the cup against the dark backdrop, where only the light forearm stands out;
    counting dark pixels below the horizon saw 1-8 of them there on predictions with the hand at the cup."""
    near = _near(region, grow)
    changed = np.abs(rgb.astype(np.int16) - before.astype(np.int16)).max(axis=-1) >= CHANGED_MIN
    return float(changed[near].mean())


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


def vp_check(family: str, test_kind: str, stills: list[np.ndarray], slot_xy: np.ndarray, goal_xy: np.ndarray,
             drawer: O.Drawer | None, contact: bool = False, i0: np.ndarray | None = None) -> Check:
    """A substage's test on the predicted stills at 0, 20, ..., 100 % (pixels only: the slot from RECONSTRUCT,
    the place the note sets the object down, `goal_xy`, and the catalog drawer of the reconstructed scene).
    `contact`: this hand_at substage ends with the fingers at the object (the approach, not the standoff);
    `i0`: the trial's first image (no hand near the object), against which the approach's gripper is seen
    (without it: the first still)."""
    end = stills[-1]
    cam = Camera(end.shape[1], end.shape[0])
    if family == "grasp_cup":
        gone = [vacated(f, slot_xy) for f in stills]
        if test_kind == "hand_at":
            if max(gone) > VACATED_MIN:
                return _fail("object_disturbed", f"video: the cup left its spot ({max(gone):.2f} of its base is "
                             "table in some still)", 0.3)
            before = stills[0] if i0 is None else i0
            reached = hand_near(end, cup_region(cam, slot_xy, 0.0, 0.10), before)
            if contact and reached < REACHED_MIN:
                return _fail("missed_object", f"video: no hand at the cup ({reached:.2f} of its surroundings "
                             "changed)", 0.5)
            return _pass(f"video: the cup stands, the hand at it ({reached:.2f} of its surroundings changed)")
        if test_kind == "object_moved":
            if gone[-1] < LIFTED_MIN:
                return _fail("not_moved", f"video: the cup still stands on its spot ({gone[-1]:.2f} vacated)",
                             gone[-1])
            return _pass(f"video: the cup is up, its spot is bare ({gone[-1]:.2f})")
        back = vacated(end, goal_xy)
        if back > VACATED_MAX_PLACED:
            return _fail("misplaced", f"video: no cup on the spot it is set down at ({back:.2f} vacated)", 1 - back)
        if test_kind == "withdrawn" and not upright(end, goal_xy):  # until then the hand hides the silhouette
            return _fail("tipped_over", "video: no upright cup at the end", 0.2)
        if test_kind == "withdrawn":  # the gripper pixels at the cup fall to half of the first still's, or few
            region = cup_region(cam, goal_xy, 0.0, 0.10)
            dark, first = gripper_near(end, region), gripper_near(stills[0], region)
            if dark >= DARK_NEAR_MIN and dark > 0.5 * first:
                return _fail("not_withdrawn", f"video: the gripper is still at the cup ({dark} px)", 0.6)
        return _pass(f"video: cup standing on its spot ({back:.2f} vacated)")
    cover = [tray_cover(f, drawer) for f in stills]
    knob = knob_pixels(end, cam.project(drawer.knob_world(0.0)))
    if test_kind == "hand_at":  # the approaching forearm covers the strip in front: only the knob is seen
        if contact and knob >= KNOB_VISIBLE_MIN:
            return _fail("missed_object", f"video: the knob is in plain view ({knob} px), no hand at it", 0.5)
        return _pass(f"video: drawer closed, knob {knob} px visible")
    if test_kind == "object_moved":  # weak from this camera: the forearm hides the drawer front (docs/planner.md)
        if cover[-1] < TRAY_COVER_OPEN or knob >= KNOB_VISIBLE_MIN:
            return _fail("not_moved", f"video: strip in front {cover[-1]:.2f} covered, knob at rest {knob} px",
                         cover[-1])
        return _pass(f"video: strip in front covered ({cover[-1]:.2f}), knob left its rest")
    if test_kind == "withdrawn" and cover[-1] > TRAY_COVER_CLOSED:
        return _fail("misplaced", f"video: tray still covers {cover[-1]:.2f} of the strip", 1 - cover[-1])
    if test_kind == "object_at" and cover[-1] > TRAY_COVER_CLOSED and min(cover[1:]) > TRAY_COVER_PUSHED:
        return _fail("misplaced", f"video: the tray did not go back (the strip in front stayed at least "
                     f"{min(cover[1:]):.2f} covered)", 1 - min(cover[1:]))
    if test_kind == "released":  # the hand over the strip hides the tray (real frames read 0.2-1.0): b_sim's jaw
        return _pass(f"video: the hand hides the strip ({cover[-1]:.2f} covered); the withdrawal shows the tray")
    return _pass(f"video: drawer front back ({cover[-1]:.2f} of the strip covered)")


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


def load_judge_predictor(spec: str, options: dict | None = None, device: str = "cpu"):
    """The predictor whose stills b_vp judges: a checkpoint gets JUDGE_PREDICTOR_OPTIONS under `options`, on
    `device`; built-ins and plugins get `options` only."""
    base = JUDGE_PREDICTOR_OPTIONS if Path(spec).is_dir() else {}
    return load_predictor(spec, device=device, **{**base, **(options or {})})
