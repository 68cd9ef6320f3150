"""Open-loop policy trials: the chunked-action policy runs on a robot (the proxy-real world by default, any
driver by name: `world.drivers.Robot`) without any verification.

Same trial protocol as the planners (`planner.trial`): the family's placement schedule, world seed
`seed * 1000 + index`, one log `<out>/<trial_id>.mcap` with the executed frames / actions / joint states /
object poses, the outcome from `world.outcomes.check_outcome` (or, without object poses, `unlabelled` and the
labeller's label), and one TrialOutcome with `no_decision = true`
(the policy never accepts or rejects, so the critic scores it "na", like the paper's pi0.5 row).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.records import UNLABELLED, EpisodeMeta
from vptwin_rt.device import recorded_of
from vptwin_rt.errors import VPTwinError
from vptwin_rt.policy import checkpoint
from vptwin_rt.progress import progress_bar
from vptwin_rt.world.drivers import Robot
from vptwin_rt.world.label import label_unmeasured, write_measured

PLANNER = "open-loop"
EXECUTIONS = ("ensemble", "chunk")
ENSEMBLE_M = 0.01  # ACT's temporal-ensembling weight exp(-m * i), i = 0 for the oldest prediction


class TemporalEnsemble:
    """ACT's temporal ensembling: the action of step t averages what every chunk predicted at steps
    t-K+1 .. t said for step t, weighted exp(-m * i) with i = 0 for the oldest prediction."""

    def __init__(self, m: float = ENSEMBLE_M):
        self.m = m
        self.pending: dict[int, list[np.ndarray]] = {}

    def add(self, t: int, chunk: np.ndarray) -> None:
        for j, action in enumerate(chunk):
            self.pending.setdefault(t + j, []).append(action)

    def action(self, t: int) -> np.ndarray:
        preds = np.stack(self.pending.pop(t))
        w = np.exp(-self.m * np.arange(len(preds)))
        return (w[:, None] * preds).sum(0) / w.sum()


class PolicyController:
    """`act(obs, i)` for `planner.trial.execute_closed_loop`: the policy's action for step i from observation i,
    with temporal ensembling (a prediction every step) or chunk by chunk (a prediction every K steps)."""

    def __init__(self, model, execution: str = "ensemble"):
        if execution not in EXECUTIONS:
            raise VPTwinError(f"--execution must be one of {', '.join(EXECUTIONS)}, got {execution!r}")
        self.model, self.execution = model, execution
        self.k = model.config.chunk
        self.ensemble = TemporalEnsemble()
        self.chunk: np.ndarray | None = None

    def predict(self, obs, i: int) -> np.ndarray:
        import torch

        out = self.model.predict(torch.from_numpy(np.ascontiguousarray(obs.frame))[None],
                                 torch.from_numpy(np.asarray(obs.joint_state, np.float32))[None],
                                 torch.tensor([i]))
        return out[0].cpu().double().numpy()

    def __call__(self, obs, i: int) -> np.ndarray:
        if self.execution == "chunk":
            if i % self.k == 0:
                self.chunk = self.predict(obs, i)
            return self.chunk[i % self.k]
        self.ensemble.add(i, self.predict(obs, i))
        return self.ensemble.action(i)


def run_policy_trial(index: int, family: str, placement: str, variant: str, out: Path, model, policy: str,
                     execution: str, seed: int, size: int, overwrite: bool = False, robot=None, labeller=None):
    """One trial on `robot` (a `world.drivers.Robot`; default: the proxy-real world); `labeller` says an
    outcome it does not measure."""
    from vptwin_rt.planner.trial import (  # lazy: cv2, mujoco, pinocchio, pxr, scipy
        TrialSummary,
        execute_closed_loop,
        trial_name,
    )
    from vptwin_rt.world.families import make_layout  # lazy: mujoco

    trial_id = trial_name(PLANNER, family, seed, index)
    path = out / f"{trial_id}.mcap"
    steps = model.config.horizon
    own = robot is None
    world = robot or Robot()
    try:
        obs = world.reset(make_layout(family, placement, variant), seed=seed * 1000 + index, size=(size, size))
        provenance = {"planner": PLANNER, "policy": policy, "execution": execution, "steps": str(steps),
                      "accepted": "no decision", **recorded_of(model, prefix="policy_")}
        meta = EpisodeMeta(episode_id=trial_id, family=family, variant=variant, placement=placement,
                           fps=topics.FPS, world_seed=seed * 1000 + index, provenance=provenance)
        with EpisodeWriter(path, meta, overwrite=overwrite) as writer:
            t0 = obs.time_ns
            frames: list = []
            outcome = execute_closed_loop(world, obs, PolicyController(model, execution), steps, writer, family,
                                          variant, frames)
            label = None
            if outcome is None:  # nobody measured it: unlabelled in the outcome record, the label beside it
                success, failure = False, UNLABELLED
                label = label_unmeasured(writer, trial_id, family, variant, frames, t0, labeller)
            else:
                success, failure = bool(outcome.success), outcome.failure_mode
                write_measured(writer.meta, outcome)
            writer.add_message(topics.TRIAL_OUTCOME, t0, m.TrialOutcome(
                timestamp=m.timestamp(t0), trial_id=trial_id, planner=PLANNER, accepted=False,
                executed_success=success, rounds=0, failure_mode=failure, no_decision=True))
            if label is not None:
                success, failure = label.success, label.failure_mode
    finally:
        if own:
            world.close()
    return TrialSummary(trial_id, path, placement, "", False, True, success, 0, failure, "", no_decision=True)


def run_policy_trials(policy_dir: str | Path, family: str, trials: int, out: Path, seed: int = 0,
                      placement: str | None = None, variant: str | None = None, size: int = 64,
                      execution: str = "ensemble", overwrite: bool = False, progress: bool = True, robot=None,
                      labeller=None, device=None) -> list:
    """Open-loop trials of the policy in `policy_dir` (run on `device`, default the CPU) on the family's layouts
    (placements cycle unless given), on `robot` (default: the proxy-real world), closed at the end."""
    from vptwin_rt.world.families import episode_schedule  # lazy: mujoco

    robot = robot or Robot()
    try:
        if trials < 1:
            raise VPTwinError(f"--trials must be at least 1, got {trials}")
        if execution not in EXECUTIONS:
            raise VPTwinError(f"--execution must be one of {', '.join(EXECUTIONS)}, got {execution!r}")
        model, manifest = checkpoint.load(policy_dir, device)
        if manifest.get("family") != family:
            raise VPTwinError(f"{policy_dir}: the policy was trained on {manifest.get('family')!r}, not {family!r}")
        schedule = episode_schedule(family, trials, placement, variant)
        policy = checkpoint.policy_id(policy_dir)
        out.mkdir(parents=True, exist_ok=True)
        return [run_policy_trial(i, family, pl, var, out, model, policy, execution, seed, size, overwrite, robot,
                                 labeller)
                for i, (pl, var) in enumerate(progress_bar(schedule, desc=f"plan {family} ({PLANNER})", unit="trial",
                                                           disable=not progress))]
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM: a rig holds, then is disabled
        robot.halt("the run was interrupted")
        raise
    finally:
        robot.close()
