"""Planning trials on a robot (the proxy-real world by default, any driver by name: `world.drivers.Robot`), one
typed log per trial, and their critic scores.

A trial resets the robot to a layout, plans from the first observation I0, executes the trajectory when the
plan is accepted (or always, in critic mode), checks the executed episode with `world.outcomes` (or, on a
driver without object poses, writes it `unlabelled` and asks its labeller: `world.label`), and writes
`<out>/<trial_id>.mcap`: the real frames / actions / joint states / object poses of the executed trajectory
(only I0 and a hold action when nothing was executed), every SymbolicPlan, ActionChunk and JudgeVerdict, and
one TrialOutcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluator.critic import CriticScores, critic_scores
from recorder import EpisodeWriter
from replay import open_log
from schemas import messages as m
from schemas import topics
from schemas.records import UNLABELLED, EpisodeMeta
from vptwin_rt.device import recorded_of
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.backend import OfflineBackend, PlannerBackend, verdict_message
from vptwin_rt.planner.loop import PlanResult, plan_staged
from vptwin_rt.predictor.interface import Predictor
from vptwin_rt.progress import progress_bar
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.drivers import Robot
from vptwin_rt.world.families import episode_schedule, make_layout
from vptwin_rt.world.label import Labeller, label_unmeasured, write_measured
from vptwin_rt.world.outcomes import Outcome, PoseTrajectory, check_outcome

NOT_EXECUTED = "not_executed"


@dataclass
class TrialSummary:
    trial_id: str
    path: Path
    placement: str
    slot: str
    accepted: bool
    executed: bool
    executed_success: bool
    rounds: int
    failure_mode: str
    rejection: str
    no_decision: bool = False  # executed without an acceptance decision (the open-loop policy)
    undecided: str = ""  # the VLM gave no usable reply after its retries: nothing executed, the batch goes on

    @property
    def unlabelled(self) -> bool:
        """Executed where nothing measured the outcome, and not labelled yet (`vptwin label`)."""
        return self.executed and self.failure_mode == UNLABELLED


def execute(world, obs, actions: np.ndarray, writer: EpisodeWriter | None, family: str, variant: str,
            frames: list | None = None) -> Outcome | None:
    """Run the trajectory on the world, logging each step (frame i is observed before action i) unless `writer`
    is None."""
    return execute_closed_loop(world, obs, lambda _obs, i: actions[i], len(actions), writer, family, variant,
                               frames)


def execute_closed_loop(world, obs, act, steps: int, writer: EpisodeWriter | None, family: str, variant: str,
                        frames: list | None = None) -> Outcome | None:
    """Run `steps` actions on the world (a `RobotDriver`; a `world.drivers.Robot`), `act(obs, i)` choosing action
    i from observation i (an open-loop policy; `execute` for a planned trajectory), logging each step (frame i is
    observed before action i, with the command the driver got: after the safety layer where it has one) and
    collecting the frames into `frames`. The outcome from the object poses; None where the driver measures
    none (a real rig's outcome is labelled: `world.label`)."""
    samples = []
    for i in range(steps):
        action = act(obs, i)
        after = world.step(action)
        sent = getattr(world, "sent", None)
        if writer is not None:
            writer.add_step(obs.time_ns, frame=obs.frame, action=action if sent is None else sent,
                            joint_state=obs.joint_state, object_poses=obs.object_poses)
        if frames is not None:
            frames.append(obs.frame)
        samples.append(obs.object_poses)
        obs = after
    samples.append(obs.object_poses)  # the state after the last action decides the outcome too
    if any(poses is None for poses in samples):
        return None
    return check_outcome(family, variant, PoseTrajectory.from_samples(samples))


def vlm_records(backend: PlannerBackend, trial_id: str, t_ns: int) -> list[tuple[topics.Topic, object]]:
    """The VLM exchanges of the backend since the last take (a VLM backend's `take_calls()`; none offline)."""
    take = getattr(backend, "take_calls", None)
    out: list[tuple[topics.Topic, object]] = []
    for call in take() if take is not None else ():
        call.trial_id = trial_id
        call.timestamp.CopyFrom(m.timestamp(t_ns))
        out.append((topics.VLM_CALL, call))
    return out


def chunk_message(trial_id: str, substage: int, round_: int, actions: np.ndarray, t_ns: int) -> m.ActionChunk:
    """A candidate's chunk as the trial log (and the live bus) carries it."""
    return m.ActionChunk(timestamp=m.timestamp(t_ns), trial_id=trial_id, substage=substage, round=round_,
                         joint_names=list(topics.JOINT_NAMES), values=actions.astype(np.float32).ravel().tolist(),
                         frames=len(actions), fps=topics.FPS)


def planning_records(trial_id: str, result: PlanResult, t_ns: int, backend_id: str,
                     calls: list[tuple[topics.Topic, object]] = ()) -> list[tuple[topics.Topic, object]]:
    """Every VLM exchange (`calls`, from `vlm_records`), plan, chunk and verdict of a planning result, each verdict
    followed by the stills its judge saw, as (topic, message) in log order."""
    out: list[tuple[topics.Topic, object]] = list(calls)
    for a in result.attempts:
        out.append((topics.PLAN, a.plan.to_message(trial_id, t_ns)))
        out.append((topics.ACTION_CHUNK, chunk_message(trial_id, a.substage, a.round, a.chunk.actions, t_ns)))
        out.append((topics.VERDICT, verdict_message(a.verdict, trial_id, a.substage, a.round, t_ns, backend_id)))
        out += [(topics.JUDGE_STILL, m.raw_image(img, t_ns, label)) for label, img in a.stills]
    return out


def _write_planning(writer: EpisodeWriter, trial_id: str, result: PlanResult, t_ns: int, backend_id: str,
                    calls: list) -> None:
    for topic, msg in planning_records(trial_id, result, t_ns, backend_id, calls):
        writer.add_message(topic, t_ns, msg)


def write_stopped(path: Path, meta: EpisodeMeta, obs, calls: list, reason: str, overwrite: bool) -> None:
    """Planning stopped (a VLM that never gave a usable reply): a finished log of I0 and every VLM exchange, its
    metadata saying why. It has no TrialOutcome, so critic scores skip it."""
    meta.provenance["stopped"] = reason
    writer = EpisodeWriter(path, meta, overwrite=overwrite)
    try:
        writer.add_step(obs.time_ns, frame=obs.frame, action=obs.joint_state, joint_state=obs.joint_state,
                        object_poses=obs.object_poses)
        for topic, msg in calls:
            writer.add_message(topic, obs.time_ns, msg)
    except BaseException:
        writer.abort()
        raise
    writer.close(interrupted=f"planning stopped: {reason}")


def trial_name(planner: str, family: str, seed: int, index: int) -> str:
    return f"plan-{planner}-{family}-s{seed}-{index:03d}"


def run_trial(index: int, family: str, placement: str, variant: str, out: Path, backend: PlannerBackend,
              predictor: Predictor | None, planner: str, critic: bool, seed: int, seeds: int, size: int,
              kin: dict, overwrite: bool = False, note=None, strips=None, robot: Robot | None = None,
              labeller: Labeller | None = None) -> TrialSummary:
    """One trial on `robot` (default: the proxy-real world); `labeller` says an outcome it does not measure."""
    trial_id = trial_name(planner, family, seed, index)
    path = out / f"{trial_id}.mcap"
    own = robot is None
    world = robot or Robot()
    try:
        obs = world.reset(make_layout(family, placement, variant), seed=seed * 1000 + index, size=(size, size))
        try:
            result = plan_staged(backend, predictor, family, variant, obs.frame, obs.joint_state, trial_id,
                                 seed * 1000 + index, out / "twins", planner, critic, seeds, (size, size), kin,
                                 note=note, strips=strips)
        except VPTwinError as exc:
            calls = vlm_records(backend, trial_id, obs.time_ns)
            if not calls:  # not the VLM: a user error that every trial would meet
                raise
            # the VLM gave up on this trial: what it was asked and answered is kept, in a log that says planning
            # stopped; the trial is undecided and the batch goes on
            meta = EpisodeMeta(episode_id=trial_id, family=family, variant=variant, placement=placement,
                               fps=topics.FPS, world_seed=seed * 1000 + index,
                               provenance={"planner": planner, "backend": backend.backend_id})
            write_stopped(path, meta, obs, calls, str(exc), overwrite)
            return TrialSummary(trial_id, path, placement, "", False, False, False, 0, "undecided", "",
                                undecided=str(exc))
        calls = vlm_records(backend, trial_id, obs.time_ns)
        provenance = {"planner": planner, "backend": backend.backend_id, "critic_mode": str(critic).lower(),
                      "predictor": predictor.model_id if predictor is not None else "",
                      "reconstructed_slot": result.slot, "seeds": str(seeds), "accepted": str(result.accepted).lower(),
                      "rejection": result.rejection,  # a learned predictor off the CPU or in bf16 says so:
                      **recorded_of(predictor, prefix="predictor_")}
        meta = EpisodeMeta(episode_id=trial_id, family=family, variant=variant, placement=placement,
                           fps=topics.FPS, world_seed=seed * 1000 + index, provenance=provenance)
        with EpisodeWriter(path, meta, overwrite=overwrite) as writer:
            t0 = obs.time_ns
            _write_planning(writer, trial_id, result, t0, backend.backend_id, calls)
            executed = result.actions is not None
            label = None
            if executed:
                frames: list = []
                outcome = execute(world, obs, result.actions, writer, family, variant, frames)
                if outcome is None:  # nobody measured it: unlabelled in the outcome record, the label beside it
                    failure = UNLABELLED
                    label = label_unmeasured(writer, trial_id, family, variant, frames, t0, labeller)
                else:
                    failure = outcome.failure_mode
                    write_measured(writer.meta, outcome)
            else:  # I0 only: the observation the plan was made from, with the hold action
                writer.add_step(t0, frame=obs.frame, action=obs.joint_state, joint_state=obs.joint_state,
                                object_poses=obs.object_poses)
                outcome, failure = None, NOT_EXECUTED
            success = bool(outcome and outcome.success)
            writer.add_message(topics.TRIAL_OUTCOME, t0, m.TrialOutcome(
                timestamp=m.timestamp(t0), trial_id=trial_id, planner=planner, accepted=result.accepted,
                executed_success=success, rounds=result.refinement_rounds, failure_mode=failure))
            if label is not None:  # what the summary reports; the log keeps both and readers apply the label
                success, failure = label.success, label.failure_mode
    finally:
        if own:
            world.close()
    return TrialSummary(trial_id, path, placement, result.slot, result.accepted, executed, success,
                        result.refinement_rounds, failure, result.rejection)


def trial_setup(family: str, trials: int, out: Path, seeds: int, placement: str | None, variant: str | None,
                backend: PlannerBackend | None):
    """What every run of trials starts from, in process or over the bus: checked counts, the (placement,
    variant) schedule, the arms' kinematics, the backend (offline by default) and the output folder."""
    if trials < 1:
        raise VPTwinError(f"--trials must be at least 1, got {trials}")
    if not 1 <= seeds <= topics.NUM_SEEDS:
        raise VPTwinError(f"--seeds must be 1..{topics.NUM_SEEDS}, got {seeds}")
    schedule = episode_schedule(family, trials, placement, variant)
    kin = {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}
    out.mkdir(parents=True, exist_ok=True)
    return schedule, kin, backend or OfflineBackend(kin)


def run_trials(family: str, trials: int, out: Path, predictor: Predictor | None, planner: str = "vptwin",
               critic: bool = False, seed: int = 0, placement: str | None = None, variant: str | None = None,
               seeds: int = 10, size: int = 64, backend: PlannerBackend | None = None, overwrite: bool = False,
               progress: bool = True, note=None, strips=None, robot: Robot | None = None,
               labeller: Labeller | None = None) -> list[TrialSummary]:
    """`note` / `strips`: the family's cached motion note and teleop strips (`planner.derive`), for vptwin;
    `robot`: the driver the trials run on (default: the proxy-real world), closed at the end."""
    schedule, kin, backend = trial_setup(family, trials, out, seeds, placement, variant, backend)
    robot = robot or Robot()
    summaries = []
    try:
        for i, (pl, var) in enumerate(progress_bar(schedule, desc=f"plan {family} ({planner})", unit="trial",
                                                   disable=not progress)):
            summaries.append(run_trial(i, family, pl, var, out, backend, predictor, planner, critic, seed, seeds,
                                       size, kin, overwrite, note, strips, robot, labeller))
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM: a rig holds, then is disabled
        robot.halt("the run was interrupted")
        raise
    finally:
        robot.close()
    return summaries


def outcomes_from_logs(paths: list[Path]) -> list[tuple[bool | None, bool]]:
    """(accepted, executed_success) of every trial in the logs (`EpisodeLog.trial_outcomes`, labels applied);
    accepted is None for a trial without an acceptance decision (`TrialOutcome.no_decision`). An outcome nobody
    measured or labelled is left out: it is neither a success nor a failure."""
    pairs = []
    for path in paths:
        with open_log(path) as log:
            pairs += [(None if msg.no_decision else msg.accepted, msg.executed_success)
                      for _, msg in log.trial_outcomes() if msg.failure_mode != UNLABELLED]
    return pairs


def critic_from_logs(paths: list[Path]) -> CriticScores:
    return critic_scores(outcomes_from_logs(paths))
