"""A planning trial through the runtime nodes (`vptwin plan --bus`): the orchestrator.

The same staged planner as `vptwin plan` (propose -> IK -> rollouts -> predict -> judge -> refine), with the
rollouts computed by the sim pool (`RemoteTwin`), the predictions by the predictor node (`RemotePredictor`),
every verdict by the judge node (`RemoteJudge`) and the trajectory executed by the robot node; PROPOSE and
REFINE (the planner backend) run here. The trial log is opened when the trial starts, so a node that dies
mid-trial leaves a finished log whose metadata says which node died and when (`provenance.stopped`). The episode
framing and the trial outcome go onto the bus, and so, as the planner makes them, do its plans, chunks, seed
clips, predicted frames and verdicts (`runtime/live.py`), so `vptwin bus record` captures a running trial and
`vptwin view --bus` shows it.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.codec import image_array, joint_vector
from schemas.records import UNLABELLED, EpisodeMeta
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.session import check_endpoint, open_session
from vptwin_rt.device import recorded_of
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.backend import PlannerBackend
from vptwin_rt.planner.loop import plan_staged
from vptwin_rt.planner.trial import NOT_EXECUTED, TrialSummary, planning_records, trial_name, trial_setup, vlm_records
from vptwin_rt.runtime.client import RemoteJudge, RemotePredictor, RuntimeClient
from vptwin_rt.runtime.live import LivePlanning
from vptwin_rt.runtime.remote_twin import RemoteTwin
from vptwin_rt.world.label import Labeller, label_unmeasured, write_measured


def _steps(items) -> list[tuple[int, np.ndarray, np.ndarray | None, np.ndarray, tuple | None]]:
    """(t, frame, action, joint state, object poses) per observation in a robot reply, in time order."""
    by_t: dict[int, dict] = {}
    for topic, msg in items:
        if topic is topics.ROBOT_ACK:
            continue
        t = msg.timestamp.ToNanoseconds() if topic is not topics.OBJECT_POSES else \
            msg.transforms[0].timestamp.ToNanoseconds()
        step = by_t.setdefault(t, {})
        if topic is topics.CAMERA:
            step["frame"] = image_array(msg, topic.name)
        elif topic is topics.ACTION:
            step["action"] = joint_vector(msg, topic.name, np.float64)
        elif topic is topics.JOINT_STATE:
            step["q"] = joint_vector(msg, topic.name, np.float64)
        elif topic is topics.OBJECT_POSES:
            tfs = msg.transforms
            step["poses"] = ([tf.child_frame_id for tf in tfs],
                             np.array([[tf.translation.x, tf.translation.y, tf.translation.z] for tf in tfs]),
                             np.array([[tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z] for tf in tfs]))
    return [(t, s["frame"], s.get("action"), s["q"], s.get("poses")) for t, s in sorted(by_t.items())]


def _ack(items) -> m.RobotAck:
    acks = [msg for topic, msg in items if topic is topics.ROBOT_ACK]
    if len(acks) != 1:
        raise VPTwinError("robot reply without its acknowledgement")
    return acks[0]


def run_bus_trial(client: RuntimeClient, publisher: BusPublisher, index: int, family: str, placement: str,
                  variant: str, out: Path, backend: PlannerBackend, planner: str, critic: bool, seed: int,
                  seeds: int, size: int, kin: dict, overwrite: bool = False, note=None, strips=None,
                  require_core: bool = False, labeller: Labeller | None = None) -> TrialSummary:
    trial_id, trial_seed = trial_name(planner, family, seed, index), seed * 1000 + index
    path = out / f"{trial_id}.mcap"
    meta = EpisodeMeta(episode_id=trial_id, family=family, variant=variant, placement=placement, fps=topics.FPS,
                       world_seed=trial_seed, provenance={"planner": planner, "backend": backend.backend_id,
                                                    "critic_mode": str(critic).lower(), "seeds": str(seeds),
                                                    "runtime": "bus"})
    meta_topic = topics.EPISODE_META
    with EpisodeWriter(path, meta, overwrite=overwrite) as writer:
        t0 = 0
        try:
            reply = client.robot(m.RobotCommand(trial_id=trial_id, op="reset", family=family, placement=placement,
                                                variant=variant, seed=trial_seed, width=size, height=size))
            ((t0, i0, _, q0, _),) = _steps(reply)
            publisher.put(meta_topic.name, meta_topic.schema_name, t0, meta.to_proto(t0).SerializeToString(), "start")
            live = LivePlanning(publisher, trial_id, t0, backend.backend_id)
            predictor = live.predictor(RemotePredictor(client, require_family=family if require_core else None)) \
                if planner == "vptwin" else None
            backend = RemoteJudge(client, backend, trial_id)
            result = plan_staged(live.backend(backend), predictor, family, variant, i0, q0, trial_id, trial_seed,
                                 out / "twins", planner, critic, seeds, (size, size), kin,
                                 twin_factory=live.twin_factory(partial(RemoteTwin, client)), note=note, strips=strips)
            writer.meta.provenance.update({"predictor": predictor.model_id if predictor else "",
                                           "reconstructed_slot": result.slot,
                                           "accepted": str(result.accepted).lower(), "rejection": result.rejection,
                                           # the node's device, as an in-process run records its own
                                           **recorded_of(predictor, prefix="predictor_")})
            calls = vlm_records(backend, trial_id, t0)
            records = planning_records(trial_id, result, t0, backend.backend_id, calls)
            for topic, msg in records:
                writer.add_message(topic, t0, msg)
            live.records((t, msg) for t, msg in records if t in (topics.VLM_CALL, topics.JUDGE_STILL))  # the rest: live
            executed = result.actions is not None
            if executed:
                chunk = m.ActionChunk(trial_id=trial_id, joint_names=list(topics.JOINT_NAMES), fps=topics.FPS,
                                      frames=len(result.actions),
                                      values=result.actions.astype(np.float32).ravel().tolist())
                reply = client.robot(m.RobotCommand(trial_id=trial_id, op="execute"), chunk)
            else:
                reply = client.robot(m.RobotCommand(trial_id=trial_id, op="hold"))
            ack = _ack(reply)
            steps = _steps(reply)
            for t, frame, action, q, poses in steps:
                writer.add_step(t, frame=frame, action=action, joint_state=q, object_poses=poses)
            success = executed and ack.success
            failure = ack.failure_mode if executed else NOT_EXECUTED
            label = None
            if executed and failure == UNLABELLED:  # the robot measures no object poses: its operator labels it
                label = label_unmeasured(writer, trial_id, family, variant, [s[1] for s in steps], t0, labeller)
            elif executed:
                write_measured(writer.meta, ack)
            outcome = m.TrialOutcome(timestamp=m.timestamp(t0), trial_id=trial_id, planner=planner,
                                     accepted=result.accepted, executed_success=success,
                                     rounds=result.refinement_rounds, failure_mode=failure)
            writer.add_message(topics.TRIAL_OUTCOME, t0, outcome)
            publisher.put(topics.TRIAL_OUTCOME.name, topics.TRIAL_OUTCOME.schema_name, t0,
                          outcome.SerializeToString(deterministic=True))
            if label is not None:
                success, failure = label.success, label.failure_mode
        except VPTwinError as exc:  # a dead node, a bad reply: finish the log now (not .partial), saying why
            for topic, msg in vlm_records(backend, trial_id, t0):  # the VLM exchanges not yet written
                writer.add_message(topic, t0, msg)
            writer.meta.provenance["stopped"] = str(exc)
            writer.close(interrupted=f"trial stopped: {exc}")
            raise
        finally:
            publisher.put(meta_topic.name, meta_topic.schema_name, t0,
                          writer.meta.to_proto(t0).SerializeToString(), "end")
    return TrialSummary(trial_id, path, placement, result.slot, result.accepted, executed, success,
                        result.refinement_rounds, failure, result.rejection)


def run_bus_trials(endpoint: str, bus: str, family: str, trials: int, out: Path, planner: str = "vptwin",
                   critic: bool = False, seed: int = 0, placement: str | None = None, variant: str | None = None,
                   seeds: int = 10, size: int = 64, backend: PlannerBackend | None = None, overwrite: bool = False,
                   node_timeout_s: float = 120.0, note=None, strips=None,
                   require_core: bool = False, labeller: Labeller | None = None) -> list[TrialSummary]:
    """`vptwin plan --bus`: every trial of the schedule through the nodes; a dead node stops the run (NodeDied)
    after its trial's log is finished with the reason. With `require_core`, a predictor node that does not
    serve a VPTwin-Core checkpoint of `family` stops the first trial the same way."""
    schedule, kin, backend = trial_setup(family, trials, out, seeds, placement, variant, backend)
    needed = ["robot", "sim", "judge"] + (["predictor"] if planner == "vptwin" else [])
    with open_session(connect=[check_endpoint(endpoint)], mode="client") as session:
        client = RuntimeClient(session, bus)
        publisher = BusPublisher(session, bus, "planner")
        try:
            client.wait_for(needed, node_timeout_s)
            return [run_bus_trial(client, publisher, i, family, pl, var, out, backend, planner, critic, seed, seeds,
                                  size, kin, overwrite, note, strips, require_core, labeller)
                    for i, (pl, var) in enumerate(schedule)]
        finally:
            publisher.close()
            client.close()
