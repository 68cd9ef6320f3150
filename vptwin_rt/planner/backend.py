"""The VLM's role in planning — propose, judge, refine — behind `PlannerBackend`, and its offline default.

`OfflineBackend` is a rules stand-in for the VLM: it proposes from the cached motion notes with seeded parameter
noise (a share of proposals carry a gross mistake, as a VLM's do: an offset past the object, a too-short lift, a
missed handle), judges with `planner.judge` (b_sim on the seed-0 twin state, b_vp on predicted stills, pixels
only) and refines by pulling the parameters the failure code names back toward the note's values.

The OpenAI-compatible backend (`planner.vlm.OpenAIBackend`) implements the same three calls by filling `PROMPTS`
(prompts/*.txt, ours: the paper publishes only the scene-parse and success-criterion prompts, in twin/prompts/)
and validating the fenced JSON against `SCHEMAS` (plan.json, verdict.json, ...); callers do not change.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Protocol

import numpy as np

from vptwin_rt.planner import judge as J
from vptwin_rt.planner.notes import MotionNote, Substage
from vptwin_rt.planner.skills import SceneContext, SymbolicPlan, build_waypoints
from vptwin_rt.twin import success as twin_success
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import objects as O
from vptwin_rt.world.outcomes import PoseTrajectory


def _load(name: str) -> str:
    return resources.files("vptwin_rt.planner.prompts").joinpath(name).read_text()


PROMPTS: dict[str, str] = {k: _load(f"{k}.txt") for k in ("system", "retry", "propose", "judge", "refine", "locate",
                                                          "motion_note", "substages")}
SCHEMAS: dict[str, dict] = {k: json.loads(_load(f"{k}.json")) for k in ("plan", "verdict", "locate", "motion_note",
                                                                       "substages")}

WHOLE_SKILL = -1  # substage index of a whole-skill (SIMPACT-style) plan


@dataclass
class Verdict:
    b_sim: bool
    b_vp: bool | None  # None: the planner does not judge predicted video (the simulation-only baseline)
    code: str  # failure code ("" when both pass)
    feedback: str
    score: float  # closeness to success, for ranking candidates

    @property
    def passed(self) -> bool:
        return self.b_sim and self.b_vp is not False


@dataclass
class ProposeRequest:
    note: MotionNote
    index: int  # substage index, or WHOLE_SKILL
    ctx: SceneContext
    image: np.ndarray  # the current image (I0, then the last committed predicted frame)
    trial_seed: int


@dataclass
class JudgeRequest:
    note: MotionNote
    index: int
    image: np.ndarray
    i0: np.ndarray
    rollout: object  # planner.twin.Rollout (seed 0 first)
    stills: list[np.ndarray] | None  # predicted stills at 0..100 %, None for simulation-only judging
    ctx: SceneContext
    drawer: O.Drawer | None
    round: int = 0  # refinement round of the candidate (0: the proposal)


@dataclass
class RefineRequest:
    propose: ProposeRequest
    failed: SymbolicPlan
    verdict: Verdict
    history: list[tuple[SymbolicPlan, Verdict]] = field(default_factory=list)
    judged: JudgeRequest | None = None  # what the failed candidate was judged on (its stills, its rollout)


class PlannerBackend(Protocol):
    backend_id: str

    def propose(self, request: ProposeRequest) -> SymbolicPlan: ...

    def judge(self, request: JudgeRequest) -> Verdict: ...

    def refine(self, request: RefineRequest) -> SymbolicPlan: ...


def stages_of(note: MotionNote, index: int) -> list[tuple[int, Substage]]:
    return list(enumerate(note.substages)) if index == WHOLE_SKILL else [(index, note.substages[index])]


def plan_waypoints(note: MotionNote, index: int, params: dict[str, float], ctx: SceneContext,
                   kin: dict[str, ikm.ArmKinematics]):
    """Waypoints of one substage, or of every substage in turn for a whole-skill plan (then the state between
    substages is the planned one: the hand where the last waypoint put it, the object moving with the hand)."""
    waypoints = []
    for j, stage in stages_of(note, index):
        wps = build_waypoints(note, j, stage, params, ctx, kin)
        waypoints += wps
        if index == WHOLE_SKILL:
            last = next(w.pos for w in reversed(wps) if w.pos is not None)
            moved = last - ctx.tcp[ctx.arm]
            ctx.tcp[ctx.arm] = last
            if stage.name in ("grasp_lift", "grip_pull"):  # the object now travels with the closed hand
                ctx.object_now = ctx.object_now + moved
                ctx.drawer_opening += max(0.0, -moved[1]) if note.family == "open_close_drawer" else 0.0
    return waypoints


class OfflineBackend:
    """Rules stand-in for the VLM (see module doc). `mistake_rate`: share of proposals with one gross mistake."""

    backend_id = "offline-rules/v1"

    def __init__(self, kin: dict[str, ikm.ArmKinematics], mistake_rate: float = 0.3):
        self.kin = kin
        self.mistake_rate = mistake_rate

    def _rng(self, request: ProposeRequest, round_: int) -> np.random.Generator:
        return np.random.default_rng([0x9A11, request.trial_seed, request.index + 1, round_])

    def _plan(self, request: ProposeRequest, params: dict[str, float], round_: int, rationale: str) -> SymbolicPlan:
        ctx = copy.deepcopy(request.ctx)
        waypoints = plan_waypoints(request.note, request.index, params, ctx, self.kin)
        name = "whole_skill" if request.index == WHOLE_SKILL else request.note.substages[request.index].name
        return SymbolicPlan(request.index, name, round_, params, waypoints, rationale)

    def propose(self, request: ProposeRequest) -> SymbolicPlan:
        rng = self._rng(request, 0)
        params, mistakes = {}, []
        for _, stage in stages_of(request.note, request.index):
            for key, p in stage.params.items():
                params[key] = p.nominal + rng.normal(0, p.noise_m)
            if rng.uniform() < self.mistake_rate:
                key = str(rng.choice([k for k, p in stage.params.items() if p.mistakes]))
                params[key] = stage.params[key].nominal + float(rng.choice(stage.params[key].mistakes))
                mistakes.append(key)
        why = "from the motion note" + (f"; wrote {', '.join(mistakes)} off the note" if mistakes else "")
        return self._plan(request, params, 0, why)

    def judge(self, request: JudgeRequest) -> Verdict:
        family, roll = request.note.family, request.rollout
        if request.index == WHOLE_SKILL:  # the baseline: whole-skill success on seed-0 stills, no video
            tr = PoseTrajectory(list(roll.names), roll.pos, roll.quat)
            out = twin_success.judge_stills(family, request.ctx.variant, tr)
            code = {"never_opened": "not_opened"}.get(out.failure_mode, out.failure_mode)
            return Verdict(out.success, None, code, f"sim stills: {out.reason}", 1.0 if out.success else 0.5)
        start = request.ctx.object_start
        sim = J.sim_check(family, request.index, roll, request.ctx.arm, start, request.drawer)
        vp = None
        if request.stills is not None:
            vp = J.vp_check(family, request.index, request.stills, request.ctx.object_xy, request.drawer)
        code = sim.code or (vp.code if vp is not None else "")
        feedback = sim.text + ("" if vp is None else "; " + vp.text)
        score = sim.score + (0.0 if vp is None else vp.score)
        return Verdict(sim.ok, None if vp is None else vp.ok, code, feedback, score)

    def refine(self, request: RefineRequest) -> SymbolicPlan:
        prop = request.propose
        round_ = len(request.history)
        rng = self._rng(prop, round_)
        params = dict(request.failed.params)
        specs = {k: p for _, stage in stages_of(prop.note, prop.index) for k, p in stage.params.items()}
        keys: list[str] = []
        for _, stage in stages_of(prop.note, prop.index):
            keys += stage.refine.get(request.verdict.code, ())
        if prop.index == WHOLE_SKILL and request.verdict.code in ("not_lifted", "not_opened"):
            keys += list(prop.note.substages[0].params)  # a whole-skill miss may start at the reach
        revised = list(dict.fromkeys(keys))
        for key in revised:
            p = specs[key]
            params[key] = p.nominal + 0.25 * (params[key] - p.nominal) + rng.normal(0, p.noise_m)
        why = f"revised {', '.join(revised) or 'nothing'} after: {request.verdict.feedback}"
        return self._plan(prop, params, round_, why)
