"""The staged Real-Sim-Real planner (Algorithm alg:staged-planning) and the SIMPACT-style baseline.

    RECONSTRUCT once from I0 (placement slot from the 0 % still, via the scene parser)
    for each substage j:
        PROPOSE -> ACTION-IK -> ROLLOUT (committed prefix + candidate, seeds 0..K-1) -> PREDICT -> JUDGE
        up to 3 REFINE rounds; the first candidate with b_sim and b_vp is committed:
        its chunk is appended to A, its last predicted frame and seed-0 state start substage j+1
        none passes: planning ends without execution (normal mode), or — critic mode — the best-ranked
        candidate is committed, planning goes on, and the plan keeps its rejection verdict

The baseline (`planner="sim-only"`, SIMPACT as published) gets no motion note, no teleop strips, no substages
and no predictor: ten whole-skill plans from I0, each rolled out (and rendered) in seed 0 and judged on its stills
at 0, 20, ..., 100 % against the whole-skill success text; the first passing plan is accepted, else the
best-ranked one is revised up to three times, each revision moving the move the failure names by the shortfall
measured on those stills (`backend.whole_skill_shortfall`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner import judge as J
from vptwin_rt.planner.actionik import Chunk, action_ik
from vptwin_rt.planner.backend import (
    BASELINE_SAMPLES,
    OBJECT_KIND,
    WHOLE_SKILL,
    JudgeRequest,
    PlannerBackend,
    ProposeRequest,
    RefineRequest,
    Verdict,
)
from vptwin_rt.planner.derive import is_relocate
from vptwin_rt.planner.notes import DemoTrace, MotionNote
from vptwin_rt.planner.skills import SceneContext, SymbolicPlan, arm_for
from vptwin_rt.planner.twin import TwinRollouts
from vptwin_rt.predictor.interface import PredictionRequest, Predictor
from vptwin_rt.twin.perception import OfflineSceneParser, SceneParser
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import outcomes as OC
from vptwin_rt.world import rig
from vptwin_rt.world.families import RELOCATION_DISTANCE, relocation_target

MAX_REFINE = 3
PLANNERS = ("vptwin", "sim-only")


@dataclass
class Attempt:
    substage: int
    round: int
    plan: SymbolicPlan
    chunk: Chunk
    verdict: Verdict
    stills: list[tuple[str, np.ndarray]] = field(default_factory=list)  # what its judge saw: (label, image)


def judge_stills(substage: int, predicted: list[np.ndarray] | None, roll, at: tuple[float, ...] = J.SIM_WINDOW
                 ) -> list[tuple[str, np.ndarray]]:
    """The stills a judge is shown for one candidate, labelled for the trial log: the predicted stills at 0, 20,
    ..., 100 % (b_vp) and seed 0's rendered rollout at `at` (what a VLM judge sees of the simulation)."""
    where = "whole skill" if substage == WHOLE_SKILL else f"substage {substage}"
    out = [(f"{where} predicted {f:.0%}", img) for f, img in zip(J.STILLS, predicted or [])]
    clips = np.asarray(roll.clips)
    if clips.ndim == 5 and clips.shape[1]:
        seed0 = clips[0]
        out += [(f"{where} seed 0 {f:.0%}", seed0[int(round(f * (len(seed0) - 1)))]) for f in at]
    return out


@dataclass
class PlanResult:
    accepted: bool
    actions: np.ndarray | None  # the trajectory to execute (None: nothing to execute)
    attempts: list[Attempt]
    slot: str
    failed_substages: list[str] = field(default_factory=list)
    rejection: str = ""  # "substage: feedback" of the first substage that did not pass

    @property
    def refinement_rounds(self) -> int:
        return sum(1 for a in self.attempts if a.round > 0)


def reconstruct_slot(family: str, i0: np.ndarray, parser: SceneParser | None = None) -> str:
    """RECONSTRUCT: the placement slot of the task's object, from the 0 % still alone (offline parser default)."""
    if family not in OBJECT_KIND:
        raise VPTwinError(f"the planner supports {', '.join(OBJECT_KIND)}, not {family!r}")
    parse = (parser or OfflineSceneParser()).parse({0.0: i0}, family_hint=family)
    slots = parse.get("vptwin", {}).get("slots", {})
    slot = slots.get(OBJECT_KIND[family])
    if not slot:
        raise VPTwinError(f"{family}: the scene parser found no {OBJECT_KIND[family]} slot in I0")
    return slot


def whole_skill_success(family: str, variant: str) -> str:
    """The whole-skill success text both planners receive (from the world's outcome thresholds)."""
    if family == "grasp_cup":
        where = (f"at the relocation spot, {RELOCATION_DISTANCE * 100:.0f} cm from its start toward the table "
                 "centre" if variant.endswith("relocate") else "near its start")
        return (f"the cup is lifted at least {OC.LIFT_MIN * 100:.0f} cm, then stands upright on the table {where} "
                "after the gripper releases and withdraws")
    return (f"the drawer opens at least {OC.DRAWER_OPEN_MIN * 100:.0f} cm and then closes to within "
            f"{OC.DRAWER_CLOSED_MAX * 100:.0f} cm")


def match_demo(note: MotionNote, slot: str, variant: str) -> DemoTrace:
    """MatchDemo: the cached demonstration of the same task (relocate or not) at the same slot, else one by the
    arm that serves this slot at the nearest slot, else the nearest slot's; VPTwinError when the cache holds no
    demonstration of the task."""
    same = [d for d in note.demos if is_relocate(d.variant) == is_relocate(variant)]
    if not same:
        task = "relocate" if is_relocate(variant) else "put back"
        raise VPTwinError(f"{note.family}: the cached motion note has no demonstration of the {task} task "
                          f"(variant {variant!r}); record one into --demos")
    xy = np.asarray(rig.MARKERS[slot])
    arm = arm_for(note.family, xy)
    return min(same, key=lambda d: (d.placement != slot, d.arm != arm,
                                    float(np.linalg.norm(np.asarray(rig.MARKERS[d.placement]) - xy))))


def initial_context(family: str, variant: str, slot: str, q0: np.ndarray, twin: TwinRollouts,
                    kin: dict[str, ikm.ArmKinematics], demo: DemoTrace | None = None) -> SceneContext:
    xy = np.asarray(rig.MARKERS[slot], float)
    tcp = {arm: kin[arm].fk(q0[7 * k:7 * k + 6])[0] for k, arm in enumerate(rig.ARMS)}
    names, pos, _ = twin.initial_object_poses()
    kind = OBJECT_KIND[family]
    start = pos[names.index(kind)].copy()
    arm = demo.arm if demo is not None else arm_for(family, xy)
    ctx = SceneContext(family, variant, slot, xy, np.asarray(q0, float).copy(), tcp, start, start.copy(), arm=arm)
    # the scene's numbers: the contact point and size of the reconstructed object, the travel and direction
    # the success text asks for (and a relocate task's spot, which both planners are told), the jaw's opening
    obj = next(o for o in twin.objects if o.name == kind)
    if family == "grasp_cup":
        ctx.extras = {"contact": start + np.r_[0.0, 0.0, obj.height / 2], "size": obj.height,
                      "travel": OC.LIFT_MIN, "direction": np.array([0.0, 0.0, 1.0])}
        if variant.endswith("relocate"):
            ctx.extras["goal_xy"] = relocation_target(start[:2])
    else:
        ctx.extras = {"contact": twin.drawer.knob_world(0.0), "size": twin.drawer.depth,
                      "travel": OC.DRAWER_OPEN_MIN, "direction": np.array([0.0, -1.0, 0.0])}
    ctx.extras["open_jaw"] = rig.GRIPPER_MAX_OPENING
    return ctx


def _advance(ctx: SceneContext, attempt: Attempt, roll, twin: TwinRollouts) -> SceneContext:
    """The next substage starts from the committed seed-0 state, with the committed plan's wrist rotation."""
    nxt = copy.deepcopy(ctx)
    nxt.q = attempt.chunk.end_q
    nxt.rot = next((w.rot for w in reversed(attempt.plan.waypoints) if w.rot is not None), ctx.rot)
    nxt.tcp = {arm: roll.tcp[arm][-1].copy() for arm in rig.ARMS}
    nxt.object_now = roll.pos[-1, roll.names.index(OBJECT_KIND[ctx.family])].copy()
    if roll.opening is not None:
        nxt.drawer_opening = float(roll.opening[-1])
    return nxt


def predict(predictor: Predictor, image: np.ndarray, chunk: Chunk, roll, i0: np.ndarray) -> np.ndarray:
    """PREDICT: the real-domain future of the candidate from the current image, its chunk and the clips; `i0`,
    the trial's first image, is the anchor (after the first substage the current image has the arm in it)."""
    actions = np.vstack([chunk.actions, chunk.actions[-1:]]).astype(np.float32)  # T = N + 1 frames
    request = PredictionRequest(image[None], actions, roll.clips, list(roll.seed_ids), 15.0, anchor_frame=i0)
    return predictor.predict(request)


def _crop(strip: np.ndarray | None, demo: DemoTrace, index: int) -> np.ndarray | None:
    """The teleop strip's stills that fall inside substage `index` of the demo."""
    if strip is None:
        return None
    a, b = demo.substage_frames[index]
    keep = [i for i, f in enumerate(demo.strip) if a <= f <= b]
    return strip[keep] if keep else strip[:0]


def plan_staged(backend: PlannerBackend, predictor: Predictor | None, family: str, variant: str,
                i0: np.ndarray, q0: np.ndarray, trial_id: str, trial_seed: int, twin_dir: Path,
                planner: str = "vptwin", critic: bool = False, seeds: int = 10,
                size: tuple[int, int] = (64, 64), kin: dict[str, ikm.ArmKinematics] | None = None,
                twin_factory=TwinRollouts, note: MotionNote | None = None,
                strips: dict[str, np.ndarray] | None = None) -> PlanResult:
    """`twin_factory` builds the rollout engine (TwinRollouts in process; the sim pool's client at run time);
    `note` is the family's cached motion note (`planner.derive.derive_note`), `strips` its teleop strips by
    episode name (`planner.derive.load_strips`); the baseline takes neither."""
    if planner not in PLANNERS:
        raise VPTwinError(f"unknown planner {planner!r}; expected one of {', '.join(PLANNERS)}")
    if family not in OBJECT_KIND:
        raise VPTwinError(f"the planner supports {', '.join(OBJECT_KIND)}, not {family!r}")
    use_vp = planner == "vptwin"
    if use_vp and predictor is None:
        raise VPTwinError("the vptwin planner needs a predictor")
    if use_vp and (note is None or note.family != family):
        raise VPTwinError(f"the vptwin planner needs the cached motion note of {family} (derive it from recorded "
                          "demonstrations: vptwin plan --demos DIR)")
    kin = kin or {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}
    slot = reconstruct_slot(family, i0, getattr(backend, "scene_parser", None))  # a VLM backend parses too
    demo = match_demo(note, slot, variant) if use_vp else None
    strip = (strips or {}).get(demo.episode) if demo is not None else None
    task = whole_skill_success(family, variant)
    twin = twin_factory(trial_id, family, slot, variant, seeds if use_vp else 1, size, twin_dir, q0)
    try:
        ctx = initial_context(family, variant, slot, q0, twin, kin, demo)
        if not use_vp:
            return _plan_baseline(backend, twin, ctx, i0, trial_seed, task, slot, kin, critic)
        image = i0
        committed: list[np.ndarray] = []
        attempts: list[Attempt] = []
        failed: list[str] = []
        rejection = ""
        for index in range(len(note.substages)):
            sim_frame = twin.render_current() if hasattr(twin, "render_current") else None
            request = ProposeRequest(note, index, ctx, image, trial_seed, demo, strip, sim_frame, task)
            plan = backend.propose(request)
            history: list[tuple[SymbolicPlan, Verdict]] = []
            tried: list[tuple[Attempt, object, np.ndarray | None]] = []
            for round_ in range(MAX_REFINE + 1):
                chunk = action_ik(plan.waypoints, ctx.q, kin)
                roll = twin.rollout(chunk.actions, render=True)
                predicted = predict(predictor, image, chunk, roll, i0)
                stills = J.stills_of(image, predicted)
                judged = JudgeRequest(note, index, image, i0, roll, stills, ctx, twin.drawer, round_, demo, task)
                verdict = backend.judge(judged)
                attempt = Attempt(index, round_, plan, chunk, verdict, judge_stills(index, stills, roll))
                attempts.append(attempt)
                tried.append((attempt, roll, predicted))
                if verdict.passed:
                    break
                history.append((plan, verdict))
                if round_ < MAX_REFINE:
                    plan = backend.refine(RefineRequest(request, plan, verdict, list(history), judged,
                                                        _crop(strip, demo, index)))
            best, roll, predicted = tried[-1]
            if not best.verdict.passed:
                failed.append(plan.name)
                rejection = rejection or f"{plan.name}: {best.verdict.feedback}"
                if not critic:
                    return PlanResult(False, None, attempts, slot, failed, rejection)
                best, roll, predicted = max(tried, key=lambda t: t[0].verdict.score)
            twin.commit(roll)
            committed.append(best.chunk.actions)
            ctx = _advance(ctx, best, roll, twin)
            image = predicted[-1]
        return PlanResult(not failed, np.concatenate(committed), attempts, slot, failed, rejection)
    finally:
        twin.close()


def _plan_baseline(backend: PlannerBackend, twin, ctx: SceneContext, i0: np.ndarray, trial_seed: int, task: str,
                   slot: str, kin, critic: bool = False) -> PlanResult:
    """SIMPACT: ten whole-skill plans from I0, the first that passes the seed-0 stills is accepted; else the
    best-ranked is revised up to three times (critic mode then executes the best-ranked candidate)."""
    attempts: list[Attempt] = []
    best: tuple[Attempt, ProposeRequest, JudgeRequest] | None = None
    for k in range(BASELINE_SAMPLES):
        request = ProposeRequest(None, WHOLE_SKILL, ctx, i0, trial_seed, task=task, sample=k)
        plan = backend.propose(request)
        chunk = action_ik(plan.waypoints, ctx.q, kin)
        roll = twin.rollout(chunk.actions, render=True)  # its judge sees seed-0 stills
        judged = JudgeRequest(None, WHOLE_SKILL, i0, i0, roll, None, ctx, twin.drawer, 0, None, task)
        verdict = backend.judge(judged)
        attempts.append(Attempt(WHOLE_SKILL, 0, plan, chunk, verdict, judge_stills(WHOLE_SKILL, None, roll,
                                                                                   J.BASELINE_STILLS)))
        if verdict.passed:
            return PlanResult(True, chunk.actions, attempts, slot)
        if best is None or verdict.score > best[0].verdict.score:
            best = (attempts[-1], request, judged)
    attempt, request, judged = best
    history = [(attempt.plan, attempt.verdict)]
    plan = attempt.plan
    for round_ in range(1, MAX_REFINE + 1):
        plan = backend.refine(RefineRequest(request, plan, history[-1][1], list(history), judged))
        chunk = action_ik(plan.waypoints, ctx.q, kin)
        roll = twin.rollout(chunk.actions, render=True)  # its judge sees seed-0 stills
        judged = JudgeRequest(None, WHOLE_SKILL, i0, i0, roll, None, ctx, twin.drawer, round_, None, task)
        verdict = backend.judge(judged)
        attempts.append(Attempt(WHOLE_SKILL, round_, plan, chunk, verdict, judge_stills(WHOLE_SKILL, None, roll,
                                                                                        J.BASELINE_STILLS)))
        if verdict.passed:
            return PlanResult(True, chunk.actions, attempts, slot)
        history.append((plan, verdict))
    ranked = max(attempts, key=lambda a: a.verdict.score)
    return PlanResult(False, ranked.chunk.actions if critic else None, attempts, slot, ["whole_skill"],
                      f"whole_skill: {attempts[-1].verdict.feedback}")
