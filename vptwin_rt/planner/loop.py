"""The staged Real-Sim-Real planner (Algorithm alg:staged-planning) and the SIMPACT-style baseline.

    RECONSTRUCT once from I0 (placement slot from the 0 % still, via the scene parser)
    for each substage j:
        PROPOSE -> ACTION-IK -> ROLLOUT (committed prefix + candidate, seeds 0..K-1) -> PREDICT -> JUDGE
        up to 3 REFINE rounds; the first candidate with b_sim and b_vp is committed:
        its chunk is appended to A, its last predicted frame and seed-0 state start substage j+1
        none passes: planning ends without execution (normal mode), or — critic mode — the best-ranked
        candidate is committed, planning goes on, and the plan keeps its rejection verdict

The baseline (`planner="sim-only"`) proposes the whole skill at once with the same proposer, judges seed-0
simulation only (no predictor, b_vp unused) against the whole-skill success test, with up to 3 revisions;
it rolls out seed 0 only, since nothing else reads the other seeds.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner import judge as J
from vptwin_rt.planner.actionik import Chunk, action_ik
from vptwin_rt.planner.backend import WHOLE_SKILL, JudgeRequest, PlannerBackend, ProposeRequest, RefineRequest, Verdict
from vptwin_rt.planner.notes import NOTES
from vptwin_rt.planner.skills import SceneContext, SymbolicPlan, arm_for
from vptwin_rt.planner.twin import TwinRollouts
from vptwin_rt.predictor.interface import PredictionRequest, Predictor
from vptwin_rt.twin.perception import OfflineSceneParser, SceneParser
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig

MAX_REFINE = 3
PLANNERS = ("vptwin", "sim-only")
OBJECT_KIND = {"grasp_cup": "cup", "open_close_drawer": "drawer"}  # one per records.PLANNING_FAMILIES


@dataclass
class Attempt:
    substage: int
    round: int
    plan: SymbolicPlan
    chunk: Chunk
    verdict: Verdict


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


def initial_context(family: str, variant: str, slot: str, q0: np.ndarray, twin: TwinRollouts,
                    kin: dict[str, ikm.ArmKinematics]) -> SceneContext:
    xy = np.asarray(rig.MARKERS[slot], float)
    tcp = {arm: kin[arm].fk(q0[7 * k:7 * k + 6])[0] for k, arm in enumerate(rig.ARMS)}
    if family == "grasp_cup":
        names, pos, _ = twin.initial_object_poses()
        start = pos[names.index("cup")].copy()
    else:
        start = twin.drawer.knob_world(0.0)
    return SceneContext(family, variant, slot, xy, np.asarray(q0, float).copy(), tcp, start, start.copy(),
                        arm=arm_for(family, xy))


def _advance(ctx: SceneContext, attempt: Attempt, roll, twin: TwinRollouts) -> SceneContext:
    """The next substage starts from the committed seed-0 state, with the committed plan's wrist rotation."""
    nxt = copy.deepcopy(ctx)
    nxt.q = attempt.chunk.end_q
    nxt.rot = next((w.rot for w in reversed(attempt.plan.waypoints) if w.rot is not None), ctx.rot)
    nxt.tcp = {arm: roll.tcp[arm][-1].copy() for arm in rig.ARMS}
    if ctx.family == "grasp_cup":
        nxt.object_now = roll.pos[-1, roll.names.index("cup")].copy()
    else:
        nxt.drawer_opening = float(roll.opening[-1])
        nxt.object_now = twin.drawer.knob_world(nxt.drawer_opening)
    return nxt


def predict(predictor: Predictor, image: np.ndarray, chunk: Chunk, roll) -> np.ndarray:
    """PREDICT: the real-domain future of the candidate from the current image, its chunk and the clips."""
    actions = np.vstack([chunk.actions, chunk.actions[-1:]]).astype(np.float32)  # T = N + 1 frames
    request = PredictionRequest(image[None], actions, roll.clips, list(roll.seed_ids), 15.0)
    return predictor.predict(request)


def plan_staged(backend: PlannerBackend, predictor: Predictor | None, family: str, variant: str,
                i0: np.ndarray, q0: np.ndarray, trial_id: str, trial_seed: int, twin_dir: Path,
                planner: str = "vptwin", critic: bool = False, seeds: int = 10,
                size: tuple[int, int] = (64, 64), kin: dict[str, ikm.ArmKinematics] | None = None,
                twin_factory=TwinRollouts) -> PlanResult:
    """`twin_factory` builds the rollout engine (TwinRollouts in process; the sim pool's client at run time)."""
    if planner not in PLANNERS:
        raise VPTwinError(f"unknown planner {planner!r}; expected one of {', '.join(PLANNERS)}")
    if planner == "vptwin" and predictor is None:
        raise VPTwinError("the vptwin planner needs a predictor")
    note = NOTES[family] if family in NOTES else None
    if note is None:
        raise VPTwinError(f"no motion note for {family!r}; the planner supports {', '.join(NOTES)}")
    kin = kin or {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}
    slot = reconstruct_slot(family, i0, getattr(backend, "scene_parser", None))  # a VLM backend parses too
    use_vp = planner == "vptwin"
    twin = twin_factory(trial_id, family, slot, variant, seeds if use_vp else 1, size, twin_dir, q0)
    try:
        ctx = initial_context(family, variant, slot, q0, twin, kin)
        image = i0
        committed: list[np.ndarray] = []
        attempts: list[Attempt] = []
        failed: list[str] = []
        rejection = ""
        for index in (range(len(note.substages)) if use_vp else [WHOLE_SKILL]):
            request = ProposeRequest(note, index, ctx, image, trial_seed)
            plan = backend.propose(request)
            history: list[tuple[SymbolicPlan, Verdict]] = []
            tried: list[tuple[Attempt, object, np.ndarray | None]] = []
            for round_ in range(MAX_REFINE + 1):
                chunk = action_ik(plan.waypoints, ctx.q, kin)
                roll = twin.rollout(chunk.actions, render=use_vp)
                predicted = predict(predictor, image, chunk, roll) if use_vp else None
                stills = J.stills_of(image, predicted) if use_vp else None
                judged = JudgeRequest(note, index, image, i0, roll, stills, ctx, twin.drawer, round_)
                verdict = backend.judge(judged)
                attempt = Attempt(index, round_, plan, chunk, verdict)
                attempts.append(attempt)
                tried.append((attempt, roll, predicted))
                if verdict.passed:
                    break
                history.append((plan, verdict))
                if round_ < MAX_REFINE:
                    plan = backend.refine(RefineRequest(request, plan, verdict, list(history), judged))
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
            if predicted is not None:
                image = predicted[-1]
        return PlanResult(not failed, np.concatenate(committed), attempts, slot, failed, rejection)
    finally:
        twin.close()
