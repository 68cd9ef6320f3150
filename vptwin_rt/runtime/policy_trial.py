"""Open-loop policy trials through the nodes (`vptwin plan --planner open-loop --bus`): the policy node predicts,
the robot node executes, this orchestrator closes the loop.

The same trial as in process (`policy.run.run_policy_trial`): the same controller (`PolicyController`: temporal
ensembling or chunk by chunk), the policy's horizon of steps, one log `<out>/<trial_id>.mcap` with the executed
frames / actions / joint states / object poses and one TrialOutcome with `no_decision`. Each step is one
`execute` of a one-action chunk followed by an `observe` of the state it left, so the controller sees observation
i + 1 before it chooses action i + 1; the outcome is the robot's check of the executed episode (on a robot
without object poses, `unlabelled` and the labeller's label, as in process). The log's
actions are what the robot executed: an ActionChunk's float32, so an ensembled action (a float64 average) is
rounded where in process it is not; chunk by chunk the policy's float32 actions go through unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.records import UNLABELLED, EpisodeMeta
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.session import check_endpoint, open_session
from vptwin_rt.device import recorded_of
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.trial import TrialSummary, trial_name
from vptwin_rt.policy.model import PolicyConfig
from vptwin_rt.policy.run import EXECUTIONS, PLANNER, PolicyController
from vptwin_rt.runtime.client import POLICY, RuntimeClient
from vptwin_rt.runtime.trial import _ack, _steps
from vptwin_rt.world.driver import Observation
from vptwin_rt.world.label import Labeller, label_unmeasured, write_measured


class RemotePolicy:
    """The policy node's policy, as `PolicyController` uses a model: `config` (the node's) and `predict`; its
    `device` is the node's (named in the node's reply only off the CPU)."""

    def __init__(self, client: RuntimeClient, trial_id: str, family: str, node: str = POLICY) -> None:
        self.client, self.trial_id, self.node = client, trial_id, node
        info, _ = client.policy(trial_id, node=node)
        if info.options.get("family") != family:
            raise VPTwinError(f"policy node {node!r} serves a policy trained on {info.options.get('family')!r}, "
                              f"not {family!r}")
        self.policy_id, self.config = info.model_id, PolicyConfig.from_dict(json.loads(info.options["config"]))
        self.device = info.options.get("device")

    def predict(self, frames, states, steps):
        import torch  # lazy: torch

        _, chunk = self.client.policy(self.trial_id, int(steps[0]), frames[0].numpy(), states[0].numpy(), self.node)
        return torch.from_numpy(chunk.astype(np.float32))[None]


def _observation(reply) -> Observation:
    ((t, frame, _, q, poses),) = _steps(reply)
    return Observation(np.array(frame), q, t, poses)  # a writable frame, as torch wants it


def run_bus_policy_trial(client: RuntimeClient, publisher: BusPublisher, index: int, family: str, placement: str,
                         variant: str, out: Path, execution: str, seed: int, size: int,
                         overwrite: bool = False, labeller: Labeller | None = None) -> TrialSummary:
    trial_id, trial_seed = trial_name(PLANNER, family, seed, index), seed * 1000 + index
    path = out / f"{trial_id}.mcap"
    policy = RemotePolicy(client, trial_id, family)
    steps = policy.config.horizon
    meta = EpisodeMeta(episode_id=trial_id, family=family, variant=variant, placement=placement, fps=topics.FPS,
                       world_seed=trial_seed, provenance={"planner": PLANNER, "policy": policy.policy_id,
                                                          "execution": execution, "steps": str(steps),
                                                          "accepted": "no decision", "runtime": "bus",
                                                          **recorded_of(policy, prefix="policy_")})
    meta_topic = topics.EPISODE_META
    with EpisodeWriter(path, meta, overwrite=overwrite) as writer:
        t0 = 0
        try:
            obs = _observation(client.robot(m.RobotCommand(trial_id=trial_id, op="reset", family=family,
                                                           placement=placement, variant=variant, seed=trial_seed,
                                                           width=size, height=size)))
            t0 = obs.time_ns
            publisher.put(meta_topic.name, meta_topic.schema_name, t0, meta.to_proto(t0).SerializeToString(), "start")
            act = PolicyController(policy, execution)
            frames: list = []
            for i in range(steps):
                chunk = m.ActionChunk(trial_id=trial_id, joint_names=list(topics.JOINT_NAMES), fps=topics.FPS,
                                      frames=1, values=np.asarray(act(obs, i), np.float32).tolist())
                reply = client.robot(m.RobotCommand(trial_id=trial_id, op="execute"), chunk)
                for t, frame, action, q, poses in _steps(reply):
                    writer.add_step(t, frame=frame, action=action, joint_state=q, object_poses=poses)
                    frames.append(frame)
                ack = _ack(reply)  # the outcome of the episode executed so far
                obs = _observation(client.robot(m.RobotCommand(trial_id=trial_id, op="observe")))
            success, failure, label = bool(ack.success), ack.failure_mode, None
            if failure == UNLABELLED:  # the robot measures no object poses: its operator labels it
                label = label_unmeasured(writer, trial_id, family, variant, frames, t0, labeller)
            else:
                write_measured(writer.meta, ack)
            outcome = m.TrialOutcome(timestamp=m.timestamp(t0), trial_id=trial_id, planner=PLANNER, accepted=False,
                                     executed_success=ack.success, rounds=0, failure_mode=ack.failure_mode,
                                     no_decision=True)
            writer.add_message(topics.TRIAL_OUTCOME, t0, outcome)
            publisher.put(topics.TRIAL_OUTCOME.name, topics.TRIAL_OUTCOME.schema_name, t0,
                          outcome.SerializeToString(deterministic=True))
            if label is not None:  # what the summary reports; the log keeps both and readers apply the label
                success, failure = label.success, label.failure_mode
        except VPTwinError as exc:  # a dead node, a bad reply: finish the log now (not .partial), saying why
            writer.meta.provenance["stopped"] = str(exc)
            writer.close(interrupted=f"trial stopped: {exc}")
            raise
        finally:
            publisher.put(meta_topic.name, meta_topic.schema_name, t0, writer.meta.to_proto(t0).SerializeToString(),
                          "end")
    return TrialSummary(trial_id, path, placement, "", False, True, success, 0, failure, "", no_decision=True)


def run_bus_policy_trials(endpoint: str, bus: str, family: str, trials: int, out: Path, seed: int = 0,
                          placement: str | None = None, variant: str | None = None, size: int = 64,
                          execution: str = "ensemble", overwrite: bool = False, node_timeout_s: float = 120.0,
                          labeller: Labeller | None = None) -> list[TrialSummary]:
    """`vptwin plan --planner open-loop --bus`: every trial of the schedule through the robot and policy nodes;
    `labeller` says an outcome the robot node does not measure."""
    from vptwin_rt.world.families import episode_schedule  # lazy: mujoco

    if trials < 1:
        raise VPTwinError(f"--trials must be at least 1, got {trials}")
    if execution not in EXECUTIONS:
        raise VPTwinError(f"--execution must be one of {', '.join(EXECUTIONS)}, got {execution!r}")
    schedule = episode_schedule(family, trials, placement, variant)
    out.mkdir(parents=True, exist_ok=True)
    with open_session(connect=[check_endpoint(endpoint)], mode="client") as session:
        client = RuntimeClient(session, bus)
        publisher = BusPublisher(session, bus, "planner")
        try:
            client.wait_for(["robot", POLICY], node_timeout_s)
            return [run_bus_policy_trial(client, publisher, i, family, pl, var, out, execution, seed, size, overwrite,
                                         labeller)
                    for i, (pl, var) in enumerate(schedule)]
        finally:
            publisher.close()
            client.close()
