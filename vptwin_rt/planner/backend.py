"""The VLM's role in planning — propose, judge, refine — behind `PlannerBackend`, and its offline default.

`OfflineBackend` is a rules stand-in for the VLM. PROPOSE locates the object in the current image (the offline
scene parser's slot on I0; after the first substage the committed seed-0 state), re-anchors the matched
demonstration's substage on it (`skills.demo_waypoints`) and samples each waypoint from the spread of the cached
demonstrations. JUDGE runs `planner.judge`: b_sim, the substage's derived test on the seed-0 twin state, and b_vp,
the same test on the predicted stills through perception (pixels only). REFINE changes one action from the
judge's feedback alone: the failure code and its measured shortfall move the failed action by that shortfall,
scaled up by the number of earlier failures with the same code; a video-only failure (no metres) lengthens the
failed action. Nothing in it knows a correct value.

The OpenAI-compatible backend (`planner.vlm.OpenAIBackend`) implements the same three calls by filling `PROMPTS`
(prompts/*.txt, ours: the paper publishes only the scene-parse and success-criterion prompts, in twin/prompts/)
and validating the fenced JSON against `SCHEMAS` (plan.json, verdict.json, ...); callers do not change.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Protocol

import numpy as np

from schemas import messages as m
from vptwin_rt.planner import judge as J
from vptwin_rt.planner.notes import DemoTrace, MotionNote, Substage, heading_frame
from vptwin_rt.planner.skills import SceneContext, SymbolicPlan, Waypoint, demo_waypoints, held_frame, set_down_disp
from vptwin_rt.twin import success as twin_success
from vptwin_rt.twin.perception import OfflineSceneParser
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import objects as O
from vptwin_rt.world import outcomes as OC
from vptwin_rt.world import rig
from vptwin_rt.world.families import relocation_target
from vptwin_rt.world.outcomes import PoseTrajectory


def _load(name: str) -> str:
    return resources.files("vptwin_rt.planner.prompts").joinpath(name).read_text()


PROMPTS: dict[str, str] = {k: _load(f"{k}.txt") for k in ("system", "retry", "propose", "judge", "refine", "locate",
                                                          "motion_note", "substages", "outcome")}
SCHEMAS: dict[str, dict] = {k: json.loads(_load(f"{k}.json")) for k in ("plan", "verdict", "locate", "motion_note",
                                                                       "substages", "outcome")}

WHOLE_SKILL = -1  # substage index of a whole-skill (SIMPACT-style) plan
BASELINE_SAMPLES = 10  # the baseline's whole-skill plans from I0
OBJECT_KIND = {"grasp_cup": "cup", "open_close_drawer": "drawer"}


@dataclass
class Verdict:
    b_sim: bool
    b_vp: bool | None  # None: the planner does not judge predicted video (the simulation-only baseline)
    code: str  # failure code ("" when both pass)
    feedback: str
    score: float  # closeness to success, for ranking candidates
    shortfall: list[float] | None = None  # world metres the failed action fell short by (from b_sim)
    # b_sim's and b_vp's own closeness (1 = comfortably passing); None: only the boolean is known (a VLM verdict,
    # or one from the judge node: the wire carries `score` alone), `judge_scores` stands in. Not compared: a
    # verdict is the same verdict whether or not its parts' scores travelled with it
    sim_score: float | None = field(default=None, compare=False)
    vp_score: float | None = field(default=None, compare=False)
    # the backend id of the judge that gave it when that is not the trial's backend (the judge node's, read off
    # its reply); None: the trial's own backend judged
    judged_by: str | None = field(default=None, compare=False)

    def judge_scores(self) -> tuple[float, float | None]:
        """(b_sim's score, b_vp's score or None when no video was judged), the booleans where none was given."""
        sim = float(self.b_sim) if self.sim_score is None else self.sim_score
        if self.b_vp is None:
            return sim, None
        return sim, float(self.b_vp) if self.vp_score is None else self.vp_score

    @property
    def passed(self) -> bool:
        return self.b_sim and self.b_vp is not False


NOT_JUDGED = " (b_vp not judged)"  # appended to the logged feedback when no predicted video was judged


def verdict_message(v: Verdict, trial_id: str, substage: int, round_: int, t_ns: int,
                    backend_id: str) -> m.JudgeVerdict:
    """A verdict as the trial log (and the judge node's reply) carries it; `backend_id` is the trial's backend,
    which a verdict judged elsewhere (`judged_by`) does not take."""
    return m.JudgeVerdict(timestamp=m.timestamp(t_ns), trial_id=trial_id, substage=substage, round=round_,
                          b_sim=v.b_sim, b_vp=bool(v.b_vp), accepted=v.passed,
                          feedback=v.feedback + ("" if v.b_vp is not None else NOT_JUDGED),
                          backend_id=v.judged_by or backend_id,
                          failure_code=v.code, score=float(v.score),
                          shortfall=[] if v.shortfall is None else [float(x) for x in v.shortfall],
                          vp_judged=v.b_vp is not None)


def verdict_from_message(msg: m.JudgeVerdict) -> Verdict:
    feedback = msg.feedback.removesuffix(NOT_JUDGED) if not msg.vp_judged else msg.feedback
    return Verdict(msg.b_sim, msg.b_vp if msg.vp_judged else None, msg.failure_code, feedback, msg.score,
                   list(msg.shortfall) if len(msg.shortfall) else None, judged_by=msg.backend_id or None)


@dataclass
class ProposeRequest:
    note: MotionNote | None  # None: the whole-skill baseline, which gets no motion note
    index: int  # substage index, or WHOLE_SKILL
    ctx: SceneContext
    image: np.ndarray  # the current image (I0, then the last committed predicted frame)
    trial_seed: int
    demo: DemoTrace | None = None  # MatchDemo: the demonstration of this slot and task
    strip: np.ndarray | None = None  # its 21 teleop stills (0, 5, ..., 100 %)
    sim_frame: np.ndarray | None = None  # one seed-0 render of the current state
    task: str = ""  # the whole-skill success text (both planners)
    sample: int = 0  # the baseline's candidate number (0..BASELINE_SAMPLES-1)


@dataclass
class JudgeRequest:
    note: MotionNote | None
    index: int
    image: np.ndarray
    i0: np.ndarray
    rollout: object  # planner.twin.Rollout (seed 0 first)
    stills: list[np.ndarray] | None  # predicted stills at 0..100 %, None for simulation-only judging
    ctx: SceneContext
    drawer: O.Drawer | None
    round: int = 0  # refinement round of the candidate (0: the proposal)
    demo: DemoTrace | None = None
    task: str = ""
    whole_at: tuple[float, ...] = J.BASELINE_STILLS  # whole-skill judging: the seed-0 stills' fractions


@dataclass
class RefineRequest:
    propose: ProposeRequest
    failed: SymbolicPlan
    verdict: Verdict
    history: list[tuple[SymbolicPlan, Verdict]] = field(default_factory=list)
    judged: JudgeRequest | None = None  # what the failed candidate was judged on (its stills, its rollout)
    strip_crop: np.ndarray | None = None  # the matched teleop strip cropped to this substage


class PlannerBackend(Protocol):
    backend_id: str

    def propose(self, request: ProposeRequest) -> SymbolicPlan: ...

    def judge(self, request: JudgeRequest) -> Verdict: ...

    def refine(self, request: RefineRequest) -> SymbolicPlan: ...


def stages_of(note: MotionNote | None, index: int) -> list[tuple[int, Substage]]:
    if note is None:
        return []
    return list(enumerate(note.substages)) if index == WHOLE_SKILL else [(index, note.substages[index])]


def waypoint_spread(note: MotionNote, index: int, count: int, scale: float = 1.0,
                    floor_m: float = 0.0) -> list[np.ndarray]:
    """Per waypoint of substage `index`: `scale` x the spread (1 sigma, heading frame) of the demonstrations that
    have `count` waypoints there, or `floor_m` on every axis where fewer than two of them do."""
    rows = [np.asarray([w.rel for w in d.waypoints[index]], float) for d in note.demos
            if len(d.waypoints[index]) == count]
    if len(rows) < 2:
        return [np.full(3, float(floor_m)) for _ in range(count)]
    return list(scale * np.stack(rows).std(axis=0))


def expectation(note: MotionNote, index: int, demo: DemoTrace, ctx: SceneContext) -> dict:
    """What substage `index`'s test expects of this scene, in world metres, from the matched demo alone."""
    head = heading_frame(ctx.arm, ctx.object_start)
    wps = demo.waypoints[index]
    rel = np.asarray(wps[-1].rel, float) if wps else np.zeros(3)
    spread = np.asarray(note.substages[index].test.params.get("spread_m", [0, 0, 0]), float)
    goal = np.asarray(ctx.object_start) + held_frame(demo, ctx) @ set_down_disp(demo)
    return {"hand": head @ rel, "tol": max(J.HAND_TOL, 3 * float(np.linalg.norm(spread))), "head": head,
            "goal": goal, "place_tol": max(OC_NEAR, 3 * float(np.linalg.norm(spread[:2]))),
            "open_jaw": demo.open_jaw}


OC_NEAR = twin_success.O.NEAR_START_MAX


class OfflineBackend:
    """Rules stand-in for the VLM (see module doc)."""

    backend_id = "offline-rules/v2"

    def __init__(self, kin: dict[str, ikm.ArmKinematics], scene_parser=None):
        self.kin = kin
        self.parser = scene_parser or OfflineSceneParser()
        # PROPOSE's noise: the demos' spread times `spread_scale`, `spread_floor_m` where fewer than two demos
        # share a substage's waypoint count (the planner: 1 and 0; the critic experiment widens both, on val)
        self.spread_scale, self.spread_floor_m = 1.0, 0.0

    def _rng(self, request: ProposeRequest, round_: int) -> np.random.Generator:
        return np.random.default_rng([0x9A11, request.trial_seed, request.index + 1, round_, request.sample])

    def perceive(self, request: ProposeRequest) -> np.ndarray:
        """Where the object is: on I0 the slot the scene parser finds in the image (the scene is rebuilt on it:
        the slot's coordinates at the reconstructed object's height); later the committed seed-0 state."""
        ctx = request.ctx
        if request.index > 0:
            return np.asarray(ctx.object_now, float)
        parse = self.parser.parse({0.0: request.image}, family_hint=ctx.family)
        slot = parse.get("vptwin", {}).get("slots", {}).get(OBJECT_KIND[ctx.family], ctx.slot)
        seen = np.asarray(rig.MARKERS[slot], float) - np.asarray(rig.MARKERS[ctx.slot], float)
        return np.asarray(ctx.object_now, float) + np.r_[seen, 0.0]

    def propose(self, request: ProposeRequest) -> SymbolicPlan:
        if request.note is None:
            return self._baseline(request)
        ctx = _copy_ctx(request.ctx)
        ctx.object_now = self.perceive(request)
        if request.index == 0:
            ctx.object_start = ctx.object_now.copy()
        rng = self._rng(request, 0)
        count = len(request.demo.waypoints[request.index])
        noise = [rng.normal(0.0, s) for s in waypoint_spread(request.note, request.index, count, self.spread_scale,
                                                             self.spread_floor_m)]
        wps = demo_waypoints(request.demo, request.index, ctx, noise)
        name = request.note.substages[request.index].name
        return SymbolicPlan(request.index, name, 0, {"demo": 0.0}, wps,
                            f"demo {request.demo.episode} re-anchored on the {ctx.family} at "
                            f"[{', '.join(f'{v:.3f}' for v in ctx.object_now)}], sampled within the demos' spread")

    def judge(self, request: JudgeRequest) -> Verdict:
        family, roll = request.ctx.family, request.rollout
        if request.index == WHOLE_SKILL:  # the baseline: whole-skill success on seed-0 stills, no video
            tr = PoseTrajectory(list(roll.names), roll.pos, roll.quat)
            out = twin_success.judge_stills(family, request.ctx.variant, tr, request.whole_at)
            seen = twin_success.still_indices(len(tr.pos), request.whole_at)
            short = None if out.success else whole_skill_shortfall(
                family, request.ctx, out.failure_mode, PoseTrajectory(tr.names, tr.pos[seen], tr.quat[seen]))
            return Verdict(out.success, None, out.failure_mode, f"sim stills: {out.reason}",
                           1.0 if out.success else 0.5, short)
        stage = request.note.substages[request.index]
        expect = expectation(request.note, request.index, request.demo, request.ctx)
        kind = OBJECT_KIND[family]
        sim = J.sim_check(stage.test, roll, request.ctx.arm, kind, np.asarray(request.ctx.object_start), expect)
        vp = None
        if request.stills is not None:
            vp = J.vp_check(family, stage.test.kind, request.stills, request.ctx.object_xy, expect["goal"][:2],
                            request.drawer, contact=request.index == 1, i0=request.i0)
        code = sim.code or (vp.code if vp is not None else "")
        feedback = sim.text + ("" if vp is None else "; " + vp.text)
        score = sim.score + (0.0 if vp is None else vp.score)
        return Verdict(sim.ok, None if vp is None else vp.ok, code, feedback, score, sim.shortfall, sim.score,
                       None if vp is None else vp.score)

    def refine(self, request: RefineRequest) -> SymbolicPlan:
        """One action changes, from the feedback alone (module doc). Deterministic: the same failed plan, feedback
        and history give the same revision."""
        v = request.verdict
        round_ = len(request.history)
        repeats = sum(1 for _, h in request.history if h.code == v.code)  # this failure, counted in the history
        gain = min(float(repeats), 3.0)
        wps = [Waypoint(w.role, w.primitive, w.arm, w.jaw, w.duration_s, None if w.pos is None else w.pos.copy(),
                        w.rot) for w in request.failed.waypoints]
        moves = [i for i, w in enumerate(wps) if w.primitive == "MOVE" and w.pos is not None]
        whole = request.failed.substage == WHOLE_SKILL
        if whole:  # a whole-skill plan: the move the failure names (the lift, the push back, ...)
            role = WHOLE_SKILL_FIX.get(v.code)
            moves = [i for i in moves if wps[i].role == role] or moves
        if v.shortfall is not None and moves:
            i = moves[-1]
            step = np.asarray(v.shortfall, float) * gain
            after = wps[i:]
            if whole:  # the move and the grip / release at its end; the next move keeps its own target
                nxt = next((k for k in range(i + 1, len(wps)) if wps[k].primitive == "MOVE"), len(wps))
                after = wps[i:nxt]
            for w in after:  # the failed action and what holds after it move together
                if w.pos is not None:
                    w.pos = w.pos + step
            why = f"moved {wps[i].role} by {_fmt(step)} m after {v.code}: {v.feedback}"
        else:
            i = moves[-1] if moves else len(wps) - 1
            wps[i].duration_s *= 1.0 + 0.25 * gain
            why = f"slowed {wps[i].role} to {wps[i].duration_s:.2f} s after {v.code or 'a failure'}: {v.feedback}"
        return SymbolicPlan(request.failed.substage, request.failed.name, round_, dict(request.failed.params), wps,
                            why)

    # -- the SIMPACT-style baseline: no note, no demos, no substages ------------------------------------------
    def _baseline(self, request: ProposeRequest) -> SymbolicPlan:
        """One of ten whole-skill plans from I0: the primitive schema on the reconstructed scene's numbers
        (the object's contact point and size, the task's required travel read from its success text), sampled."""
        ctx = request.ctx
        rng = self._rng(request, 0)
        arm = ctx.arm
        contact = np.asarray(ctx.extras["contact"], float)
        size = float(ctx.extras["size"])
        travel = float(ctx.extras["travel"]) * rng.uniform(1.0, 2.0)
        direction = np.asarray(ctx.extras["direction"], float)
        target = contact + np.r_[0.0, 0.0, rng.uniform(-0.3, 0.3) * size]
        rot = ikm.pitched_rotation(heading_frame(arm, contact)[:2, 0], float(rng.uniform(0, 60)))
        jaw = float(ctx.extras["open_jaw"])
        t = float(rng.uniform(0.7, 1.3))
        after = target + travel * direction
        wps = [Waypoint("to_object", "MOVE", arm, jaw, 1.5 * t, target, rot),
               Waypoint("grip", "GRIP", arm, 0.0, 0.5, target, rot),
               Waypoint("move_object", "MOVE", arm, 0.0, 1.0 * t, after, rot),
               Waypoint("return_object", "MOVE", arm, 0.0, 1.0 * t, target, rot),
               Waypoint("release", "RELEASE", arm, jaw, 0.5, target, rot),
               Waypoint("clear", "MOVE", arm, jaw, 0.6 * t, target + size * np.array([0.0, 0.0, 1.0]), rot),
               Waypoint("home", "HOME", arm, jaw, 1.0)]
        return SymbolicPlan(WHOLE_SKILL, "whole_skill", 0, {"travel": travel}, wps,
                            f"whole-skill sample {request.sample} for: {request.task}")


# Which move of the whole-skill template a failure names: the move that carries the object out (not lifted, not
# opened) or the one that brings it back (set down in the wrong place or in the air, not closed).
WHOLE_SKILL_FIX = {"not_lifted": "move_object", "never_opened": "move_object", "misplaced": "return_object",
                   "not_placed": "return_object", "not_closed": "return_object", "tipped_over": "return_object"}


def whole_skill_shortfall(family: str, ctx: SceneContext, code: str, seen: PoseTrajectory) -> list[float] | None:
    """World metres the whole-skill plan fell short by, measured on the stills the judge saw (None: no distance
    names the failure, e.g. a tipped cup)."""
    direction = np.asarray(ctx.extras["direction"], float)
    if family == "grasp_cup":
        p = seen.p("cup")
        if code == "not_lifted":
            lift = float((p[1:-1, 2] - p[0, 2]).max()) if len(p) > 2 else 0.0
            return (direction * (OC.LIFT_MIN - lift)).tolist()
        if code == "not_placed":
            return [0.0, 0.0, -float(p[-1, 2] - p[0, 2])]
        if code == "misplaced":
            target = relocation_target(p[0, :2]) if ctx.variant.endswith("relocate") else p[0, :2]
            return [*(target - p[-1, :2]).tolist(), 0.0]
        return None
    opening = OC.drawer_openings(seen)
    if code == "never_opened":
        return (direction * (OC.DRAWER_OPEN_MIN - float(opening.max()))).tolist()
    if code == "not_closed":
        return (-direction * float(opening[-1])).tolist()
    return None


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:+.3f}" for x in v) + "]"


def _copy_ctx(ctx: SceneContext) -> SceneContext:
    import copy

    return copy.deepcopy(ctx)
