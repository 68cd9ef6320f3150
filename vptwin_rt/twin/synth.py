"""Counterfactual failure episodes (Appendix "Fail-dest construction") written as episode logs.

For a successful source episode: sample a perturbation plan (`failures.sample_plan`), rewrite the active arm's
actions through the rig's IK (fingertip box and joint limits), execute them in the nominal twin (seed 0) and keep
the plan only if the object trajectory fails the way the mode says (labels come from `world.outcomes`, never
from the perturbation's size) and the camera shows something move after the onset (`failures.shows_motion`).
Seed 0 becomes the log's camera / joints / poses (observation and target); seeds 1..10 replay the same perturbed
actions in randomized twins as the conditioning rollouts.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from schemas.artifacts import failure_path
from schemas.records import FAILURE_CONTEXT_SEEDS, EpisodeMeta, FailureProvenance
from vptwin_rt.errors import VPTwinError
from vptwin_rt.progress import progress_bar
from vptwin_rt.scaleout import run_jobs
from vptwin_rt.twin import author as A
from vptwin_rt.twin import bank as B
from vptwin_rt.twin import failures as Fm
from vptwin_rt.twin import perception
from vptwin_rt.twin.randomize import seed_rng
from vptwin_rt.twin.success import outcome_of
from vptwin_rt.world import rig

FAMILY_MODES = {"grasp_cup": ("grasp",), "open_close_drawer": ("never_open", "fail_close")}


def label_of(family: str, success: bool, failure_mode: str) -> str | None:
    """The fail-dest category an outcome belongs to (None: not a failure of a synthesized kind)."""
    if success:
        return None
    if family == "grasp_cup":
        return "grasp"
    return {"never_opened": "never_open", "not_closed": "fail_close"}.get(failure_mode)


@dataclass
class FailureResult:
    source: Path
    mode: str
    path: Path | None
    attempts: int
    reason: str


class _Kinematics:
    """FK/IK callables for `failures.apply_plan`: IK keeps each frame's original tool orientation."""

    def __init__(self, actions: np.ndarray):
        from vptwin_rt.world.ik import ArmKinematics  # lazy: pinocchio

        self.arms = {arm: ArmKinematics(arm) for arm in rig.ARMS}
        self.rot = {arm: [self.arms[arm].fk(q)[1] for q in actions[:, Fm.ARM_SLICES[arm]]] for arm in rig.ARMS}

    def fk(self, arm: str, q: np.ndarray) -> np.ndarray:
        return self.arms[arm].fk(q)[0]

    def ik(self, arm: str, t: int, xyz: np.ndarray, q_init: np.ndarray) -> np.ndarray:
        return self.arms[arm].ik(self.rot[arm][t], xyz, q_init, iters=60).q

    @property
    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        return self.arms["left"].lower, self.arms["left"].upper


def synthesize(logs: list[Path], out_dir: Path, setting: str = "vlm-authored", modes: tuple[str, ...] | None = None,
               attempts: int = 12, workers: int = 2, overwrite: bool = False,
               parser: perception.SceneParser | None = None, progress: bool = True) -> list[FailureResult]:
    results = []
    out_dir.mkdir(parents=True, exist_ok=True)
    twin_dir = out_dir / "twins"
    twin_dir.mkdir(exist_ok=True)
    for path in progress_bar(logs, desc="failures", unit="episode", disable=not progress):
        ep = B.read_episode(path)
        family = ep.meta.family
        wanted = [m for m in (modes or FAMILY_MODES.get(family, ())) if m in FAMILY_MODES.get(family, ())]
        if not wanted:
            continue
        if ep.meta.outcome == "failure":
            raise VPTwinError(f"{path}: failures are synthesized from successful episodes (outcome is failure)")
        plan = B.make_plan(ep, setting, parser)
        _, stage0, sha0 = A.author_seed(plan, 0, twin_dir)
        kin = _Kinematics(ep.actions)
        for mode in wanted:
            out = failure_path(out_dir, path, mode)
            if out.exists() and not overwrite:
                missing = B.derived_incomplete(out, path, list(FAILURE_CONTEXT_SEEDS))
                if not missing:
                    results.append(FailureResult(path, mode, out, 0, "exists"))
                    continue
                print(f"{out}: incomplete ({missing}), synthesizing it again", file=sys.stderr)
            results.append(_one(ep, plan, mode, stage0, sha0, kin, attempts, workers, twin_dir, out))
    return results


def _one(ep: B.Episode, plan: A.TwinPlan, mode: str, stage0: Path, sha0: str, kin: _Kinematics, attempts: int,
         workers: int, twin_dir: Path, out: Path) -> FailureResult:
    size = ep.frames.shape[1:3]
    last_reason = ""
    for attempt in range(attempts):
        rng = seed_rng(ep.meta.episode_id, f"failure-{mode}", 0, salt=attempt)
        try:
            fplan = Fm.sample_plan(mode, ep.actions, rng, kin.fk)
        except VPTwinError as exc:
            return FailureResult(ep.path, mode, None, attempt, str(exc))
        actions, _ = Fm.apply_plan(ep.actions, fplan, kin.fk, kin.ik, kin.limits, (0.0, rig.GRIPPER_MAX_OPENING))
        seed0 = B.run_seed(str(stage0), 0, actions, ep.q0, size)
        outcome = outcome_of(ep.meta.family, ep.meta.variant, seed0.names, seed0.pos, seed0.quat)
        label = label_of(ep.meta.family, outcome.success, outcome.failure_mode)
        last_reason = outcome.reason
        if label != mode:
            continue
        if not Fm.shows_motion(seed0.frames, fplan.onset):
            last_reason = "the perturbed arm stays out of the camera's view"
            continue
        samples = {k: A.author_seed(plan, k, twin_dir) for k in FAILURE_CONTEXT_SEEDS}
        jobs = [(str(samples[k][1]), k, actions, ep.q0, size) for k in FAILURE_CONTEXT_SEEDS]
        rolls = list(run_jobs(B.run_seed, jobs, workers=workers))
        _write(ep, plan, mode, fplan, outcome, attempt, actions, seed0, sha0, stage0, samples, rolls, out)
        return FailureResult(ep.path, mode, out, attempt + 1, outcome.reason)
    return FailureResult(ep.path, mode, None, attempts, f"no {mode} failure in {attempts} plans (last: {last_reason})")


def _write(ep, plan, mode, fplan, outcome, attempt, actions, seed0, sha0, stage0, samples, rolls, out) -> None:
    meta = EpisodeMeta(
        episode_id=out.name.removesuffix(".mcap"), family=ep.meta.family, variant=ep.meta.variant,
        placement=ep.meta.placement, split=ep.meta.split, setting=plan.setting, outcome="failure",
        failure_mode=mode, fps=ep.meta.fps, source_episode=ep.meta.episode_id,
        provenance=FailureProvenance(plan=fplan.record(), outcome_mode=outcome.failure_mode,
                                     outcome_reason=outcome.reason, attempt=attempt, usd_seed0=sha0).to_provenance(),
    )
    with EpisodeWriter(out, meta, overwrite=True, derived=True) as w:  # an interrupt leaves it .partial
        w.attach(f"twin/seed0-{sha0[:12]}.usda", "model/vnd.usda", stage0.read_bytes())
        for k, (_, path, sha) in sorted(samples.items()):
            w.attach(f"twin/seed{k}-{sha[:12]}.usda", "model/vnd.usda", path.read_bytes())
        for i, t in enumerate(ep.times):
            w.add_frame(int(t), seed0.frames[i])
            w.add_action(int(t), actions[i])
            w.add_joint_state(int(t), seed0.joint_states[i])
            w.add_object_poses(int(t), seed0.names, seed0.pos[i], seed0.quat[i])
        for roll in rolls:
            sample, _, sha = samples[roll.seed]
            params = B.seed_params(sample, sha)
            for i, t in enumerate(ep.times):
                w.add_seed_frame(roll.seed, int(t), roll.frames[i], params=params if i == 0 else None)
                w.add_object_poses(int(t), roll.names, roll.pos[i], roll.quat[i], seed=roll.seed)
