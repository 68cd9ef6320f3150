"""CachedMotionAndStages offline: the motion note and six substages of a family, derived from recorded demos.

Input: recorded training episodes (`vptwin record` logs, split "train", verified successes) of one family — the
paper's five grasp and three drawer teleoperation episodes. Everything metric comes from the logs:

* the acting arm (the arm whose joint commands move most), its fingertip path by forward kinematics of the
  logged actions (the commanded joints, what a teleop leader arm records), its jaw command;
* phases: the commanded joint path is cut at its speed minima and at every jaw change (a scripted or teleop
  move starts and ends at rest); each phase is MOVE (the fingertip travels), GRIP / RELEASE (the jaw closes /
  opens), HOME (ends at the rig's home joints) or HOLD;
* events: the first GRIP (contact) and the first RELEASE after it cut the skill into six substages:
  1 reach_standoff (every move before the last pre-contact move), 2 approach (the last pre-contact move),
  3 grip_<verb> (the grip and the first move with the object, then any hold), 4 <verb> (the remaining moves
  with the object until the jaw opens), 5 release (the jaw opening), 6 withdraw (the rest);
* object poses (logged `/world/object_poses`): the object's displacement at the end of every phase. A
  demonstration whose robot measured none (a real rig's, teleoperated) has its object placed at the layout's
  slot (its metadata's placement and variant, as the operator recorded them) and moved with the fingertip
  while the jaw holds it, by the arm's kinematics (`held_track`).

Waypoints are stored relative to the object, in the heading frame (x along the arm base -> object direction,
y to its left, z up), per demo: before contact relative to the object's start; while the jaw holds the object
as the object's displacement from its start plus the change of the fingertip-object offset since contact;
after the release relative to the fingertip at the substage's start. The wrist rotation at contact is stored
relative to the heading frame. Each substage's success test is derived from the same numbers (see
`SuccessTest`). The note is cached as JSON (`<demos>/.vptwin-cache/motion-<family>.json`), keyed by the
demos' content hashes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import mujoco
import numpy as np

from replay import open_log
from schemas import topics
from schemas.artifacts import classify_path
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.notes import (
    DemoTrace,
    DemoWaypoint,
    MotionNote,
    Substage,
    SuccessTest,
    WaypointRule,
    heading_frame,
    note_from_dict,
)
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.objects import Drawer
from vptwin_rt.world.sim import nominal_poses

FORMAT = "vptwin.motion-note/v1"
CACHE_DIR = ".vptwin-cache"
DEMO_COUNT = {"grasp_cup": 5, "open_close_drawer": 3}  # the paper's appendix: five grasp, three drawer episodes
OBJECT_KIND = {"grasp_cup": "cup", "open_close_drawer": "drawer"}
STRIP = np.linspace(0.0, 1.0, 21)  # the teleop strip: stills at 0, 5, ..., 100 %
STILL_FRAC = 1e-3  # a joint step under this share of the path's peak step is "at rest"
MOVED_M = 6e-3  # a phase whose fingertip travels less than this (a few millimetres) is not a MOVE
MIN_WINDOW = 6  # frames either side a speed minimum is compared with
DEEP_MIN = 0.25  # a minimum this far under both neighbouring peaks separates two moves
SUBSTAGE_COUNT = 6
# The success test of each substage: reach and approach, the held move, set down / push back, release, withdraw.
TEST_KINDS = ("hand_at", "hand_at", "object_moved", "object_at", "released", "withdrawn")


# ---- phases from one episode ------------------------------------------------------------------------------------
def acting_arm(actions: np.ndarray) -> str:
    travel = [float(np.abs(np.diff(actions[:, 7 * k:7 * k + 6], axis=0)).sum()) for k in range(len(rig.ARMS))]
    return rig.ARMS[int(np.argmax(travel))]


def phases(actions: np.ndarray, arm: str, kin: ikm.ArmKinematics) -> list[dict]:
    """[start, end] frame ranges (inclusive end = the phase's last frame) with their kind and fingertip ends."""
    k = rig.ARMS.index(arm)
    q, jaw = actions[:, 7 * k:7 * k + 6].astype(float), actions[:, 7 * k + 6].astype(float)
    tip = np.stack([kin.fk(row)[0] for row in q])
    step = np.r_[np.linalg.norm(np.diff(q, axis=0), axis=1), 0.0]
    speed = np.r_[np.linalg.norm(np.diff(tip, axis=0), axis=1), 0.0]
    dj = np.r_[np.diff(jaw), 0.0]
    rest = step.max() * STILL_FRAC
    cuts = {0}
    for t in range(1, len(q) - 1):
        if step[t] <= rest < step[t - 1] or step[t - 1] <= rest < step[t]:
            cuts.add(t)  # into or out of rest
        elif speed[t] <= speed[t - 1] and speed[t] <= speed[t + 1]:
            before, after = speed[max(0, t - MIN_WINDOW):t].max(), speed[t + 1:t + 1 + MIN_WINDOW].max()
            if speed[t] < DEEP_MIN * min(before, after):
                cuts.add(t)  # a deep speed minimum: one move ends, the next begins
        if step[t] <= rest and (abs(dj[t]) > 1e-6) != (abs(dj[t - 1]) > 1e-6):
            cuts.add(t)  # the jaw starts or stops while the arm rests
    bounds = sorted(cuts) + [len(q) - 1]
    out: list[dict] = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b <= a:
            continue
        p0, p1 = kin.fk(q[a])[0], kin.fk(q[b])[0]
        kind = "HOLD"
        if np.allclose(q[b], rig.HOME_Q, atol=1e-3) and not np.allclose(q[a], rig.HOME_Q, atol=1e-3):
            kind = "HOME"
        elif np.linalg.norm(p1 - p0) > MOVED_M:
            kind = "MOVE"
        elif jaw[b] < jaw[a] - 1e-4:
            kind = "GRIP"
        elif jaw[b] > jaw[a] + 1e-4:
            kind = "RELEASE"
        if out and kind == out[-1]["kind"] and kind in ("HOLD", "GRIP", "RELEASE", "HOME"):
            out[-1]["end"] = b  # one grip / hold / home, however its speed profile is cut
            out[-1]["tcp_end"] = p1
            continue
        out.append({"start": a, "end": b, "kind": kind, "tcp_start": p0, "tcp_end": p1, "jaw": float(jaw[b])})
    return out


def cut_substages(ph: list[dict]) -> list[list[int]]:
    """Phase indices of the six substages (see module doc), or VPTwinError when the events are not there."""
    grips = [i for i, p in enumerate(ph) if p["kind"] == "GRIP"]
    if not grips:
        raise VPTwinError("no jaw closing in the demonstration: cannot find the contact")
    c = grips[0]
    opens = [i for i, p in enumerate(ph) if p["kind"] == "RELEASE" and i > c]
    if not opens:
        raise VPTwinError("the jaw never opens after the contact: cannot find the release")
    o = opens[0]
    pre = [i for i in range(c) if ph[i]["kind"] == "MOVE"]
    held = [i for i in range(c + 1, o) if ph[i]["kind"] == "MOVE"]
    if len(pre) < 2 or len(held) < 2:
        raise VPTwinError(f"{len(pre)} moves before the contact and {len(held)} with the object: six substages need "
                          "at least two of each")
    k3 = held[0] + 1
    while k3 < o and ph[k3]["kind"] == "HOLD":
        k3 += 1
    return [list(range(0, pre[-1])), list(range(pre[-1], c)), list(range(c, k3)), list(range(k3, o)),
            [o], list(range(o + 1, len(ph)))]


def substage_frames(ph: list[dict], groups: list[list[int]]) -> list[tuple[int, int]]:
    """The [first, last] frame of each substage (`cut_substages`'s phase groups; (0, 0) for an empty one)."""
    return [(ph[g[0]]["start"], ph[g[-1]]["end"]) if g else (0, 0) for g in groups]


def _verb(d: np.ndarray, head: np.ndarray) -> str:
    """The dominant direction of an object displacement (world), in words."""
    if abs(d[2]) >= np.linalg.norm(d[:2]):
        return "lift" if d[2] > 0 else "set_down"
    return "pull" if d[1] < 0 else "push"


def held_track(actions: np.ndarray, arm: str, kin: ikm.ArmKinematics, contact: int, release: int, kind: str,
               start_pos: np.ndarray, start_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The object's track (positions (T, 3), quaternions wxyz (T, 4)) where nothing measured it: at its slot
    until the jaw closes on it (`contact`), then held: it moves with the fingertip (a drawer's tray only along
    its slide, toward the robot and back, within its travel; a cup turns with the wrist too), and it stays where
    the jaw opens (`release`)."""
    k = rig.ARMS.index(arm)
    fk = [kin.fk(row) for row in actions[:, 7 * k:7 * k + 6]]
    pos = np.tile(np.asarray(start_pos, float), (len(actions), 1))
    quat = np.tile(np.asarray(start_quat, float), (len(actions), 1))
    tip0, rot0 = fk[contact]
    start_rot = np.zeros(9)
    mujoco.mju_quat2Mat(start_rot, np.asarray(start_quat, float))
    for t in range(contact, len(actions)):
        held = min(t, release)
        moved = fk[held][0] - tip0
        if kind == "drawer":
            pos[t, 1] = start_pos[1] - np.clip(-moved[1], 0.0, Drawer().travel)
            continue
        pos[t] = start_pos + moved
        mujoco.mju_mat2Quat(quat[t], (fk[held][1] @ rot0.T @ start_rot.reshape(3, 3)).ravel())
    return pos, quat


def trace_episode(path: Path, kin: dict[str, ikm.ArmKinematics] | None = None) -> tuple[DemoTrace, list[str]]:
    """One demo -> its trace and the six substage names."""
    kin = kin or {a: ikm.ArmKinematics(a) for a in rig.ARMS}
    with open_log(path) as log:
        meta = log.meta
        _, actions = log.actions()
        measured = topics.OBJECT_POSES.name in log.channels
        if measured:
            _, names, pos, quat = log.object_poses()
    family = meta.family
    kind = OBJECT_KIND[family]
    actions = actions.astype(float)
    arm = acting_arm(actions)
    ph = phases(actions, arm, kin[arm])
    try:
        groups = cut_substages(ph)
    except VPTwinError as exc:
        raise VPTwinError(f"{path}: {exc}") from None
    if not measured:  # a rig's demonstration: the object at its recorded slot, then in the jaw
        names, pos0, quat0 = nominal_poses(make_layout(family, meta.placement, meta.variant or None).objects)
        held = held_track(actions, arm, kin[arm], ph[groups[2][0]]["start"], ph[groups[4][0]]["start"], kind,
                          pos0[names.index(kind)], quat0[names.index(kind)])
        names, pos, quat = [kind], held[0][:, None], held[1][:, None]
    if kind not in names:
        raise VPTwinError(f"{path}: no {kind!r} in /world/object_poses (objects {names})")
    obj = pos[:, names.index(kind)].astype(float)
    start = obj[0]
    head = heading_frame(arm, start)
    k = rig.ARMS.index(arm)
    contact = ph[groups[2][0]]["start"]
    grip_offset = kin[arm].fk(actions[contact, 7 * k:7 * k + 6])[0] - obj[contact]
    rot_contact = kin[arm].fk(actions[contact, 7 * k:7 * k + 6])[1]
    stages, names_out = [], []
    open_jaw = float(actions[0, 7 * k + 6])
    for j, group in enumerate(groups):
        sub_start = ph[group[0]]["start"] if group else ph[groups[j - 1][-1]]["end"]
        tcp0 = kin[arm].fk(actions[sub_start, 7 * k:7 * k + 6])[0]
        wps = []
        for i in group:
            p = ph[i]
            end = p["end"]
            tcp = p["tcp_end"]
            if j < 2:
                frame, rel = "object", tcp - start
            elif j < 4:
                frame = "held"
                rel = (obj[end] - start) + ((tcp - obj[end]) - grip_offset)  # object motion + slip of the hold
            else:
                frame, rel = "fingertip", tcp - tcp0
            wps.append(DemoWaypoint(p["kind"], frame, tuple(head.T @ rel), p["jaw"],
                                    (end - p["start"]) / meta.fps, tuple((head.T @ (obj[end] - start)).tolist())))
        stages.append(wps)
        end_frame = ph[group[-1]]["end"] if group else sub_start
        d = obj[end_frame] - obj[sub_start]
        names_out.append(["reach_standoff", "approach", "grip_" + _verb(d, head[:2, 0]), _verb(d, head[:2, 0]),
                          "release", "withdraw"][j])
    n = len(actions)
    strip = [int(round(f * (n - 1))) for f in STRIP]
    bounds = substage_frames(ph, groups)
    tilt = float(np.degrees(2 * np.arccos(np.clip(np.abs(quat[-1, names.index(kind), 0]), 0, 1))))
    trace = DemoTrace(
        episode=str(Path(path).name), placement=meta.placement, variant=meta.variant, arm=arm, fps=float(meta.fps),
        object_start=tuple(start.tolist()), open_jaw=open_jaw, grip_offset=tuple((head.T @ grip_offset).tolist()),
        wrist_rel=tuple(map(tuple, (head.T @ rot_contact).tolist())), strip=strip, substage_frames=bounds,
        waypoints=stages, final_tilt_deg=tilt)
    return trace, names_out


# ---- the note: substages and tests from the traces ------------------------------------------------------------------
def _spread(values: list) -> tuple[float, ...]:
    arr = np.asarray(values, float)
    return tuple(arr.std(axis=0).tolist()) if len(arr) > 1 else tuple(np.zeros(arr.shape[-1]).tolist())


def build_note(family: str, traces: list[DemoTrace], names: list[str], hashes: list[str]) -> MotionNote:
    ref = traces[0]
    substages = []
    for j in range(SUBSTAGE_COUNT):
        kinds = [w.kind for w in ref.waypoints[j]]
        if any([w.kind for w in t.waypoints[j]] != kinds for t in traces[1:]):
            # variants differ in their phase count (e.g. a carry before setting down): keep the longest list
            kinds = max(([w.kind for w in t.waypoints[j]] for t in traces), key=len)
        rules = tuple(WaypointRule(f"{names[j]}_{i + 1}", kind, ref.waypoints[j][0].frame if ref.waypoints[j]
                                   else "fingertip") for i, kind in enumerate(kinds))
        ends = [np.asarray(t.waypoints[j][-1].rel if t.waypoints[j] else (0, 0, 0)) for t in traces]
        moved = [np.asarray(t.waypoints[j][-1].object_disp if t.waypoints[j] else (0, 0, 0)) for t in traces]
        if j < 2:
            test = SuccessTest(TEST_KINDS[j], "the open fingers are at the demonstrated offset from the object, which "
                               "has not moved", {"spread_m": list(_spread(ends))})
        elif j == 2:
            before = [np.asarray(t.waypoints[1][-1].object_disp) for t in traces]
            disp = [m - b for m, b in zip(moved, before)]
            mags = [float(np.linalg.norm(d)) for d in disp]
            direction = np.mean([d / max(m, 1e-9) for d, m in zip(disp, mags)], axis=0)
            test = SuccessTest(TEST_KINDS[j], f"the held object has moved ({names[j]}) at least as far as the "
                               "shortest demonstration, less a quarter",
                               {"direction": (direction / np.linalg.norm(direction)).tolist(),
                                "min_m": min(mags)})
        elif j == 3:
            test = SuccessTest(TEST_KINDS[j], "the object rests, upright, where the demonstration left it",
                               {"spread_m": list(_spread(moved))})
        elif j == 4:
            test = SuccessTest(TEST_KINDS[j], "the jaw is open and the object stays where it was set", {})
        else:
            far = [float(np.linalg.norm(np.asarray(t.waypoints[5][-1].rel) + np.asarray(t.grip_offset)))
                   for t in traces if t.waypoints[5]]
            test = SuccessTest(TEST_KINDS[j], "the hand has left the object, which stays where it was set",
                               {"min_m": min(far) if far else 0.0})
        dur = float(np.mean([sum(w.duration_s for w in t.waypoints[j]) for t in traces]))
        prims = tuple(dict.fromkeys(kinds))
        substages.append(Substage(names[j], prims, rules, test.text, dur, test))
    text = _note_text(family, traces, names)
    reminder = ("If the standoff and approach are skipped and one straight MOVE is sent into the object, the wrist "
                "is still parked, the fingers meet the object's side and push or tip it instead of enclosing it.")
    return MotionNote(family, text, reminder, tuple(substages), tuple(traces), tuple(hashes))


def _note_text(family: str, traces: list[DemoTrace], names: list[str]) -> str:
    t = traces[0]
    parts = [f"{len(traces)} demonstrations of {family}; the {t.arm} arm acts in the first."]
    for j, wps in enumerate(t.waypoints):
        parts.append(f"{j + 1}. {names[j]}: " + ", ".join(f"{w.kind} ({w.duration_s:.2f} s)" for w in wps))
    parts.append(f"The jaw starts open at {t.open_jaw * 100:.1f} cm, closes at the start of substage 3 and opens "
                 "at the start of substage 5.")
    return " ".join(parts)


# ---- selection, hashing, cache ------------------------------------------------------------------------------------
def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def select_demos(demo_dir: Path, family: str, count: int | None = None) -> list[Path]:
    """The family's recorded training successes, in name order: first one of each (acting arm, task) pair, then
    distinct (slot, task) pairs, then the rest. A demonstration only transfers to slots its arm serves (its
    offsets are in that arm's heading frame): with (slot, task) coverage alone the five grasp demos held one
    relocate, from the left arm, and the right arm's far-slot relocate replaying it ended 60 cm short."""
    if not demo_dir.is_dir():
        raise VPTwinError(f"--demos {demo_dir}: not a directory of recorded episodes")
    count = count or DEMO_COUNT[family]
    found, unlabelled = [], 0
    for path in sorted(demo_dir.glob("*.mcap")):
        if classify_path(path) != "episode":  # rollout banks and predictions beside the episodes are no demos
            continue
        with open_log(path) as log:
            meta = log.meta
            if meta.family == family and meta.split == "train" and meta.outcome == "success":
                arm = acting_arm(log.actions()[1])
                found.append((path, (arm, is_relocate(meta.variant)), (meta.placement, is_relocate(meta.variant))))
            unlabelled += meta.family == family and meta.outcome == "" and not meta.source_episode
    if not found:
        waiting = (f"; {unlabelled} of its episodes have no outcome yet (a rig's: `vptwin label LOG --success`)"
                   if unlabelled else "")
        raise VPTwinError(f"--demos {demo_dir}: no recorded training success of {family} (record some with "
                          f"`vptwin record --family {family} --out {demo_dir}`){waiting}")
    chosen: list[Path] = []
    for cover in (1, 2):  # (arm, task) pairs, then (slot, task) pairs
        seen = {entry[cover] for entry in found if entry[0] in chosen}
        for entry in found:
            if entry[0] not in chosen and entry[cover] not in seen and len(chosen) < count:
                chosen.append(entry[0])
                seen.add(entry[cover])
    chosen += [p for p, _, _ in found if p not in chosen][: count - len(chosen)]
    return sorted(chosen)


def is_relocate(variant: str) -> bool:
    """The task text differs for the relocate variants ("set it down at the relocation spot")."""
    return variant.endswith("relocate")


def derive_note(demo_dir: Path, family: str, count: int | None = None, use_cache: bool = True) -> MotionNote:
    """The family's motion note from `demo_dir` (cached as JSON next to the logs, keyed by the demos' hashes)."""
    if family not in OBJECT_KIND:
        raise VPTwinError(f"the planner supports {', '.join(OBJECT_KIND)}, not {family!r}")
    demo_dir = Path(demo_dir)
    paths = select_demos(demo_dir, family, count)
    hashes = [_sha(p) for p in paths]
    cache = demo_dir / CACHE_DIR / f"motion-{family}.json"
    if use_cache and cache.exists():
        doc = json.loads(cache.read_text())
        if doc.get("format") == FORMAT and doc.get("demo_hashes") == hashes:
            return note_from_dict(doc)
    kin = {a: ikm.ArmKinematics(a) for a in rig.ARMS}
    traces, names = [], None
    for p in paths:
        trace, n = trace_episode(p, kin)
        traces.append(trace)
        names = names or n
    note = build_note(family, traces, names, hashes)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps({"format": FORMAT, **asdict(note)}, indent=1))
    tmp.replace(cache)
    return note


def load_strips(demo_dir: Path, note: MotionNote) -> dict[str, np.ndarray]:
    """The teleop strip (21 stills) of every demonstration in the note, by episode file name."""
    out = {}
    for d in note.demos:
        path = Path(demo_dir) / d.episode
        if not path.exists():
            raise VPTwinError(f"--demos {demo_dir}: {d.episode} of the cached motion note is missing")
        with open_log(path) as log:
            _, frames = log.frames()
        out[d.episode] = frames[d.strip]
    return out


def check_checkpoint(spec: str | None, family: str) -> None:
    """VPTwin mode needs a trained, simulation-conditioned VPTwin-Core for the family (one clear line if not)."""
    from vptwin_rt.predictor import checkpoint as ckpt  # lazy: torch

    train = (f"vptwin train --stage 1 --family {family} --logs DIR --out CKPT, then vptwin train --stage 2 "
             f"--family {family} --logs DIR --failmix --out CKPT")
    if spec is None:
        raise VPTwinError(f"--planner vptwin needs --predictor CKPT, a VPTwin-Core checkpoint trained for {family} "
                          f"(run: {train})")
    path = Path(spec)
    if not path.is_dir():
        raise VPTwinError(f"--predictor {spec}: not a checkpoint directory; VPTwin mode judges b_vp with a trained "
                          f"VPTwin-Core (run: {train}; --reference-predictor allows {spec} for debugging)")
    try:
        manifest = ckpt.read_manifest(path)
    except VPTwinError as exc:
        raise VPTwinError(f"--predictor {spec}: {exc} (run: {train})") from None
    if manifest.get("family") != family or "2" not in manifest.get("stages", {}) or manifest.get("context") != "sim":
        raise VPTwinError(f"--predictor {spec}: not a stage-2, simulation-conditioned checkpoint for {family} "
                          f"(family {manifest.get('family')!r}, stages {sorted(manifest.get('stages', {}))}, context "
                          f"{manifest.get('context')!r}; run: {train})")
