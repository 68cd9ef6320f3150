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
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import objects as O
from vptwin_rt.world import rig
from vptwin_rt.world.outcomes import PoseTrajectory


def _load(name: str) -> str:
    return resources.files("vptwin_rt.planner.prompts").joinpath(name).read_text()


PROMPTS: dict[str, str] = {k: _load(f"{k}.txt") for k in ("system", "retry", "propose", "judge", "refine", "locate",
                                                          "motion_note", "substages")}
SCHEMAS: dict[str, dict] = {k: json.loads(_load(f"{k}.json")) for k in ("plan", "verdict", "locate", "motion_note",
                                                                       "substages")}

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

    @property
    def passed(self) -> bool:
        return self.b_sim and self.b_vp is not False


NOT_JUDGED = " (b_vp not judged)"  # appended to the logged feedback when no predicted video was judged


def verdict_message(v: Verdict, trial_id: str, substage: int, round_: int, t_ns: int,
                    backend_id: str) -> m.JudgeVerdict:
    """A verdict as the trial log (and the judge node's reply) carries it."""
    return m.JudgeVerdict(timestamp=m.timestamp(t_ns), trial_id=trial_id, substage=substage, round=round_,
                          b_sim=v.b_sim, b_vp=bool(v.b_vp), accepted=v.passed,
                          feedback=v.feedback + ("" if v.b_vp is not None else NOT_JUDGED), backend_id=backend_id,
                          failure_code=v.code, score=float(v.score),
                          shortfall=[] if v.shortfall is None else [float(x) for x in v.shortfall],
                          vp_judged=v.b_vp is not None)


def verdict_from_message(msg: m.JudgeVerdict) -> Verdict:
    feedback = msg.feedback.removesuffix(NOT_JUDGED) if not msg.vp_judged else msg.feedback
    return Verdict(msg.b_sim, msg.b_vp if msg.vp_judged else None, msg.failure_code, feedback, msg.score,
                   list(msg.shortfall) if len(msg.shortfall) else None)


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


def waypoint_spread(note: MotionNote, index: int, count: int) -> list[np.ndarray]:
    """Per waypoint of substage `index`: the spread (1 sigma, heading frame) of the demonstrations that have
    `count` waypoints there."""
    rows = [np.asarray([w.rel for w in d.waypoints[index]], float) for d in note.demos
            if len(d.waypoints[index]) == count]
    if len(rows) < 2:
        return [np.zeros(3) for _ in range(count)]
    return list(np.stack(rows).std(axis=0))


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
        from vptwin_rt.twin.perception import OfflineSceneParser

        self.kin = kin
        self.parser = scene_parser or OfflineSceneParser()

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
        noise = [rng.normal(0.0, s) for s in waypoint_spread(request.note, request.index, count)]
        wps = demo_waypoints(request.demo, request.index, ctx, noise)
        name = request.note.substages[request.index].name
        return SymbolicPlan(request.index, name, 0, {"demo": 0.0}, wps,
                            f"demo {request.demo.episode} re-anchored on the {ctx.family} at "
                            f"[{', '.join(f'{v:.3f}' for v in ctx.object_now)}], sampled within the demos' spread")

    def judge(self, request: JudgeRequest) -> Verdict:
        family, roll = request.ctx.family, request.rollout
        if request.index == WHOLE_SKILL:  # the baseline: whole-skill success on seed-0 stills, no video
            tr = PoseTrajectory(list(roll.names), roll.pos, roll.quat)
            out = twin_success.judge_stills(family, request.ctx.variant, tr, J.BASELINE_STILLS)
            return Verdict(out.success, None, out.failure_mode, f"sim stills: {out.reason}",
                           1.0 if out.success else 0.5)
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
        return Verdict(sim.ok, None if vp is None else vp.ok, code, feedback, score, sim.shortfall)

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
        if v.shortfall is not None and moves:
            i = moves[-1]
            step = np.asarray(v.shortfall, float) * gain
            for w in wps[i:]:  # the failed action and what holds after it move together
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


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:+.3f}" for x in v) + "]"


def _copy_ctx(ctx: SceneContext) -> SceneContext:
    import copy

    return copy.deepcopy(ctx)
