"""One trial of the matched critic experiment: its candidate whole plans, every critic's verdict on each, and
each candidate's outcome in the proxy-real world.

A candidate is the staged planner's proposer run through all six substages without REFINE: substage j's
proposal (sample c of the backend's noise) is committed whatever the judge says, so the pool holds plans that
fail as well as plans that succeed. Each substage is rolled out in every seed of the twin, predicted and judged
once; the whole plan is then judged by the SIMPACT-style whole-skill judge on seed-0 stills, and each seed's
object track gives the bank's own outcome. Finally the plan runs in a freshly reset proxy-real world (the same
seed and layout): the ground truth every critic is scored against. One log per candidate keeps the executed
trajectory, every plan, chunk and verdict, and the stills each judge saw.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from vptwin_rt.critic.protocol import Trial
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner import judge as J
from vptwin_rt.planner.actionik import action_ik
from vptwin_rt.planner.backend import OBJECT_KIND, WHOLE_SKILL, JudgeRequest, ProposeRequest, Verdict, verdict_message
from vptwin_rt.planner.loop import (
    Attempt,
    PlanResult,
    _advance,
    initial_context,
    judge_stills,
    match_demo,
    predict,
    reconstruct_slot,
    whole_skill_success,
)
from vptwin_rt.planner.trial import execute, planning_records, vlm_records, write_stopped
from vptwin_rt.planner.twin import Rollout, TwinRollouts
from vptwin_rt.world import outcomes as OC
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.label import write_measured
from vptwin_rt.world.proxy_real import T0_NS, ProxyRealWorld

# The critics, in the table's order: name -> what it reads. The bank vote's decision needs its m (chosen on
# val), so its row holds the score (the share of seeds whose twin outcome succeeds) and `report` decides.
CRITICS: dict[str, str] = {
    "accept-all": "accepts every candidate (the base rate)",
    "b_sim": "the substage tests on the seed-0 twin state (b_sim alone)",
    "simpact": "SIMPACT's critic: the whole-skill judge on seed-0 stills at 0, 20, ..., 100 %",
    "bank-vote": "at least m of the bank's seeds succeed in the twin (no predictor)",
    "b_vp": "the substage tests on the predicted real-domain stills (b_vp alone)",
    "vptwin": "VPTwin: b_sim and b_vp on every substage",
}
SPREAD_FLOOR_M = 0.005  # proposal noise (1 sigma, m) per unit of --spread where fewer than two demos agree


@dataclass
class Candidate:
    index: int
    actions: np.ndarray
    substages: list[Attempt]  # one a substage, each with the stills its judges saw
    whole: Verdict | None  # SIMPACT's critic (None: not judged)
    whole_stills: list[tuple[str, np.ndarray]]  # the seed-0 stills SIMPACT's critic saw
    bank: list[bool]  # per seed: the plan succeeds in that twin seed
    outcome: OC.Outcome | None = None  # in the proxy-real world
    undecided: str = ""  # a judge that gave no usable verdict (a VLM after its retries): the critics abstain
    calls: list = field(default_factory=list)  # the VLM exchanges behind it (topic, message), for its log

    def decisions(self) -> dict[str, tuple[bool | None, float | None]]:
        """Every critic's (decision, score) on this candidate; a whole plan scores as its weakest substage. The
        bank vote's decision is left to `report` (it needs m)."""
        if self.undecided or self.whole is None:  # left out of every critic's table, so all judge one set
            return {name: (None, None) for name in CRITICS}
        bank = float(np.mean(self.bank)) if self.bank else None
        sims, vps = zip(*(a.verdict.judge_scores() for a in self.substages))
        b_sim = all(a.verdict.b_sim for a in self.substages)
        b_vp = all(a.verdict.b_vp for a in self.substages)
        return {"accept-all": (True, 1.0), "b_sim": (b_sim, min(sims)),
                "simpact": (self.whole.passed, self.whole.score), "bank-vote": (None, bank),
                "b_vp": (b_vp, min(vps)),
                "vptwin": (b_sim and b_vp, min(min(s, v) for s, v in zip(sims, vps)))}


@dataclass
class TrialSetup:
    """What every candidate of one trial starts from."""

    trial: Trial
    i0: np.ndarray
    q0: np.ndarray
    slot: str
    true_xy: np.ndarray  # the task object's true position in the proxy-real world
    twin_xy: np.ndarray  # where the reconstructed twin puts it

    @property
    def perception_gap_mm(self) -> float:
        return float(np.linalg.norm(self.true_xy - self.twin_xy) * 1000)


def _world(size: int, gap: float) -> ProxyRealWorld:
    return ProxyRealWorld(size=(size, size), gap=gap)


def observe_trial(trial: Trial, size: int, gap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """I0, q0 and the task object's true xy from a fresh reset of the trial's world."""
    world = _world(size, gap)
    try:
        obs = world.reset(make_layout(trial.family, trial.placement, trial.variant), seed=trial.seed)
        kind = OBJECT_KIND[trial.family]
        true_xy = np.asarray(next(o.pos for o in world.true_objects if o.name == kind), float)[:2]
        return obs.frame, obs.joint_state, true_xy
    finally:
        world.close()


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    """Substage tracks joined in time: each after the first starts with the frame the previous one ended on."""
    return np.concatenate([parts[0], *[p[1:] for p in parts[1:]]])


def whole_rollout(rolls: list[Rollout], render: bool) -> Rollout:
    """Seed 0's object track (and clip) of the whole plan, as the whole-skill judge reads it."""
    last = rolls[-1]
    clips = _concat([r.clips[0] for r in rolls])[None] if render else np.zeros((0,), np.uint8)
    tcp = {arm: _concat([r.tcp[arm] for r in rolls]) for arm in last.tcp}
    opening = None if last.opening is None else _concat([r.opening for r in rolls])
    return Rollout(clips, [0], list(last.names), _concat([r.pos for r in rolls]), _concat([r.quat for r in rolls]),
                   tcp, opening, [], last.end_q)


def substage_ends(rolls: list[Rollout]) -> tuple[float, ...]:
    """Where SIMPACT's critic looks at a staged plan: the start and each substage's end, as fractions of the
    whole. Evenly spaced stills (0, 20, ..., 100 %) fall between the events of a six-substage plan: on val they
    missed the lift of every candidate, successes included (docs/critic.md)."""
    ends = np.cumsum([len(r.pos) - 1 for r in rolls])
    return (0.0, *(float(e) / float(ends[-1]) for e in ends))


def bank_outcomes(family: str, variant: str, rolls: list[Rollout]) -> list[bool]:
    """Per seed of the twin: does the whole plan succeed there (the world's own outcome check)."""
    names = list(rolls[0].names)
    out = []
    for k in range(len(rolls[0].seed_ids)):
        pos = _concat([r.seed_pos[k] for r in rolls])
        quat = _concat([r.seed_quat[k] for r in rolls])
        out.append(OC.check_outcome(family, variant, OC.PoseTrajectory(names, pos, quat)).success)
    return out


def build_candidates(setup: TrialSetup, backend, predictor, note, strips, candidates: int, seeds: int, size: int,
                     twin_dir: Path, kin, judge: bool = True, progress=None) -> list[Candidate]:
    """The trial's `candidates` whole plans, judged by every critic (`judge=False`: plans and the bank only, no
    prediction and seed 0 alone, as the spread calibration needs; the plans are the same, since the offline
    proposer reads the twin's seed-0 state, never a predicted frame)."""
    trial = setup.trial
    family, variant = trial.family, trial.variant
    demo = match_demo(note, setup.slot, variant)
    strip = (strips or {}).get(demo.episode)
    task = whole_skill_success(family, variant)
    twin = TwinRollouts(trial.trial_id, family, setup.slot, variant, seeds if judge else 1, (size, size), twin_dir,
                        setup.q0)
    try:
        start = list(twin.committed)
        ctx0 = initial_context(family, variant, setup.slot, setup.q0, twin, kin, demo)
        pool = []
        for c in range(candidates):
            twin.committed = list(start)
            try:
                cand = _candidate(c, setup, backend, predictor, note, demo, strip, task, twin, ctx0, kin, judge)
            except VPTwinError as exc:
                if not getattr(backend, "take_calls", None):  # not a VLM that gave up: a real error
                    raise
                cand = Candidate(c, np.zeros((0, topics.ACTION_DIM)), [], None, [], [], undecided=str(exc))
            cand.calls = vlm_records(backend, f"{trial.trial_id}-c{c}", T0_NS)
            pool.append(cand)
            if progress is not None:
                progress()
        return pool
    finally:
        twin.close()


def _candidate(c: int, setup: TrialSetup, backend, predictor, note, demo, strip, task, twin, ctx0, kin,
               judge: bool) -> Candidate:
    trial = setup.trial
    ctx, image = copy.deepcopy(ctx0), setup.i0
    parts: list[Attempt] = []
    rolls: list[Rollout] = []
    for index in range(len(note.substages)):
        sim_frame = twin.render_current() if judge else None
        plan = backend.propose(ProposeRequest(note, index, ctx, image, trial.seed, demo, strip, sim_frame, task,
                                              sample=c))
        chunk = action_ik(plan.waypoints, ctx.q, kin)
        roll = twin.rollout(chunk.actions, render=judge)
        attempt = Attempt(index, 0, plan, chunk, Verdict(True, None, "", "not judged", 1.0))
        if judge:
            predicted = predict(predictor, image, chunk, roll, setup.i0)
            stills = J.stills_of(image, predicted)
            attempt.verdict = backend.judge(JudgeRequest(note, index, image, setup.i0, roll, stills, ctx,
                                                         twin.drawer, 0, demo, task))
            attempt.stills = judge_stills(index, stills, roll)
            image = predicted[-1]
        parts.append(attempt)
        rolls.append(roll)
        twin.commit(roll)
        ctx = _advance(ctx, attempt, roll, twin)
    whole, whole_stills = None, []
    if judge:
        seed0 = whole_rollout(rolls, render=True)
        at = substage_ends(rolls)
        whole = backend.judge(JudgeRequest(None, WHOLE_SKILL, setup.i0, setup.i0, seed0, None, ctx0, twin.drawer, 0,
                                           None, task, whole_at=at))
        whole_stills = judge_stills(WHOLE_SKILL, None, seed0, at)
    return Candidate(c, np.concatenate([a.chunk.actions for a in parts]), parts, whole, whole_stills,
                     bank_outcomes(trial.family, trial.variant, rolls))


def setup_trial(trial: Trial, size: int, gap: float, backend, seeds_dir: Path) -> TrialSetup:
    """Reset the trial's world for I0, RECONSTRUCT the slot, and measure the perception gap."""
    i0, q0, true_xy = observe_trial(trial, size, gap)
    slot = reconstruct_slot(trial.family, i0, getattr(backend, "scene_parser", None))
    probe = TwinRollouts(trial.trial_id, trial.family, slot, trial.variant, 1, (size, size), seeds_dir, q0)
    try:
        names, pos, _ = probe.initial_object_poses()
        twin_xy = pos[names.index(OBJECT_KIND[trial.family])][:2].copy()
    finally:
        probe.close()
    return TrialSetup(trial, i0, q0, slot, true_xy, twin_xy)


def write_undecided(path: Path, trial: Trial, reason: str, calls: list, provenance: dict[str, str], size: int,
                    gap: float) -> None:
    """The log of a candidate (or a whole trial) the VLM gave up on: I0 and every exchange, and why."""
    world = _world(size, gap)
    try:
        obs = world.reset(make_layout(trial.family, trial.placement, trial.variant), seed=trial.seed)
    finally:
        world.close()
    meta = EpisodeMeta(episode_id=path.stem, family=trial.family, variant=trial.variant, placement=trial.placement,
                       split=trial.split, fps=topics.FPS, world_seed=trial.seed, provenance=dict(provenance))
    write_stopped(path, meta, obs, calls, reason, overwrite=True)


def run_real(setup: TrialSetup, cand: Candidate, size: int, gap: float, path: Path | None, backend_id: str,
             provenance: dict[str, str]) -> OC.Outcome | None:
    """Execute a candidate in a freshly reset proxy-real world (its ground truth); with `path`, log it: the real
    trajectory, every plan / chunk / verdict and the stills each judge saw. A candidate the VLM gave up on before
    it had a plan executes nothing: its log keeps the exchanges and says why (None)."""
    trial = setup.trial
    if not len(cand.actions):
        if path is not None:
            write_undecided(path, trial, cand.undecided, cand.calls, provenance, size, gap)
        return None
    world = _world(size, gap)
    try:
        obs = world.reset(make_layout(trial.family, trial.placement, trial.variant), seed=trial.seed)
        if path is None:
            return execute(world, obs, cand.actions, None, trial.family, trial.variant)
        decision = cand.decisions()["vptwin"][0]
        meta = EpisodeMeta(episode_id=path.stem, family=trial.family, variant=trial.variant,
                           placement=trial.placement, split=trial.split, fps=topics.FPS, world_seed=trial.seed,
                           provenance={**provenance, "candidate": str(cand.index), "reconstructed_slot": setup.slot,
                                       "undecided": cand.undecided})
        with EpisodeWriter(path, meta, overwrite=True) as writer:
            t0 = obs.time_ns
            result = PlanResult(bool(decision), cand.actions, cand.substages, setup.slot)
            for topic, msg in planning_records(path.stem, result, t0, backend_id, cand.calls):
                writer.add_message(topic, t0, msg)
            if cand.whole is not None:
                writer.add_message(topics.VERDICT, t0, verdict_message(cand.whole, path.stem, WHOLE_SKILL, 0, t0,
                                                                       backend_id))
                for label, still in cand.whole_stills:
                    writer.add_message(topics.JUDGE_STILL, t0, m.raw_image(still, t0, label))
            outcome = execute(world, obs, cand.actions, writer, trial.family, trial.variant)
            write_measured(writer.meta, outcome)
            writer.add_message(topics.TRIAL_OUTCOME, t0, m.TrialOutcome(
                timestamp=m.timestamp(t0), trial_id=path.stem, planner="critic-candidate",
                accepted=bool(decision), executed_success=outcome.success, rounds=0,
                failure_mode=outcome.failure_mode, no_decision=decision is None))
        return outcome
    finally:
        world.close()

