"""Calling runtime nodes: a request waits for its reply, for the call's timeout, or for the node's liveliness
token to vanish, whichever comes first, so a dead node is reported by name at once instead of a timeout later."""

from __future__ import annotations

import queue
import threading

import numpy as np
import zenoh

from schemas import topics
from vptwin_rt.bus.session import key_for, topic_of
from vptwin_rt.device import FLOAT32
from vptwin_rt.errors import NodeDied, VPTwinError
from vptwin_rt.predictor.interface import VPTWIN_CORE, PredictionRequest
from vptwin_rt.runtime import services, wire

PREDICTOR, SIM, ROBOT, JUDGE, POLICY = "predictor", "sim", "robot", "judge", "policy"  # `vptwin up`'s node names
DEATH_GRACE_S = 1.0  # how long an unanswered call waits for the node's token to go before calling it silent


class RuntimeClient:
    def __init__(self, session: zenoh.Session, name: str = "default", timeout_s: float = 300.0) -> None:
        self.session, self.name, self.timeout_s = session, name, timeout_s
        self.alive: set[str] = set()
        self.dead: set[str] = set()
        self._lock = threading.Condition()
        self._waiting: list[queue.Queue] = []
        self._watch = session.liveliness().declare_subscriber(
            key_for(name, topics.node_tokens()), self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        node = topics.node_of_token(topic_of(self.name, str(sample.key_expr)))
        if node is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(node)
                self.dead.discard(node)
            else:
                self.alive.discard(node)
                self.dead.add(node)
                for waiting in self._waiting:
                    waiting.put(("died", node))
            self._lock.notify_all()

    def wait_for(self, nodes: list[str], timeout_s: float) -> None:
        with self._lock:
            if not self._lock.wait_for(lambda: set(nodes) <= self.alive, timeout=timeout_s):
                missing = sorted(set(nodes) - self.alive)
                raise VPTwinError(f"timed out after {timeout_s:g} s waiting for runtime node(s) {', '.join(missing)}"
                                  f" (is `vptwin up` running on this endpoint and session?)")

    def call(self, node: str, service: topics.Topic, payload: bytes) -> bytes:
        """The reply payload of `node`'s service, or NodeDied / VPTwinError naming what went wrong."""
        events: queue.Queue = queue.Queue()
        with self._lock:
            if node in self.dead:
                raise NodeDied(node, "before the call")
            if node not in self.alive:
                raise VPTwinError(f"runtime node {node!r} is not running")
            self._waiting.append(events)
        try:
            self.session.get(key_for(self.name, service.name), zenoh.handlers.Callback(
                lambda reply: events.put(("reply", reply)), lambda: events.put(("done", None))),
                payload=payload, timeout=self.timeout_s)
            result = None
            while True:
                kind, value = events.get()  # bounded: the get itself finishes ("done") at its timeout
                if kind == "died" and value == node:
                    raise NodeDied(node, f"while serving {service.name}")
                if kind == "reply" and result is None:
                    result = value
                if kind == "done":
                    break
            if result is None:  # a vanished queryable ends the get at once; its token may lag a little
                try:
                    while events.get(timeout=DEATH_GRACE_S) != ("died", node):
                        pass
                    raise NodeDied(node, f"while serving {service.name}")
                except queue.Empty:
                    pass
        finally:
            with self._lock:
                self._waiting.remove(events)
        if result is None:
            raise VPTwinError(f"runtime node {node!r} did not answer {service.name} within {self.timeout_s:g} s")
        if result.ok is None:
            raise VPTwinError(f"runtime node {node!r}: {result.err.payload.to_string()}")
        return result.ok.payload.to_bytes()

    # -- the services ------------------------------------------------------------------------------------------
    def rollout(self, trial_id: str, family: str, placement: str, variant: str, seeds: list[int],
                size: tuple[int, int], q0: np.ndarray, prefix: np.ndarray | None, candidate: np.ndarray,
                render: bool = True, node: str = SIM):
        """(seed ids, clips (K, T, H, W, 3), the first seed's RolloutState) from the sim pool."""
        data = services.rollout_request(trial_id, family, placement, variant, seeds, size, q0, prefix, candidate,
                                        render)
        return services.read_rollout(self.call(node, topics.ROLLOUT_SERVICE, data))

    def robot(self, command, chunk=None, node: str = ROBOT):
        """The robot node's reply batch to a RobotCommand (with an ActionChunk for `execute`)."""
        items = [(topics.ROBOT_SERVICE, command)] + ([(topics.ACTION_CHUNK, chunk)] if chunk is not None else [])
        return wire.decode_batch(self.call(node, topics.ROBOT_SERVICE, wire.encode(items)))

    def predict(self, request: PredictionRequest, name: str = "runtime", node: str = PREDICTOR):
        data = services.predict_request(name, request)
        return services.read_prediction(self.call(node, topics.PREDICT_SERVICE, data), name)

    def judge(self, trial_id: str, request, node: str = JUDGE):
        """(Verdict, VLMCall records) of the judge node for a `planner.backend.JudgeRequest`."""
        return services.read_verdict(self.call(node, topics.JUDGE_SERVICE, services.judge_request(trial_id, request)))

    def policy(self, trial_id: str, step: int | None = None, frame: np.ndarray | None = None,
               joint_state: np.ndarray | None = None, node: str = POLICY):
        """(the policy node's PredictionInfo, its chunk (K, 14) for the observation after `step` steps; None
        without a step)."""
        return services.read_policy(self.call(node, topics.POLICY_SERVICE,
                                              services.policy_request(trial_id, step, frame, joint_state)))

    def close(self) -> None:
        self._watch.undeclare()


class RemotePredictor:
    """A `Predictor` whose `predict` runs in the predictor node: the planner uses it unchanged. With
    `require_family`, a node that does not serve a VPTwin-Core checkpoint of that family is refused at its first
    reply (the bus form of `plan --predictor`'s checkpoint check; the node's model id says what it serves). Its
    `device` and `precision` are the node's, from its last reply (named there only off the CPU's float32)."""

    uses_seeds = True

    def __init__(self, client: RuntimeClient, node: str = PREDICTOR, name: str = "runtime",
                 require_family: str | None = None) -> None:
        self.client, self.node, self.name = client, node, name
        self.model_id, self.checkpoint_hash = f"remote:{node}", ""
        self.device, self.precision = None, FLOAT32
        self.require_family = require_family

    def predict(self, request: PredictionRequest) -> np.ndarray:
        info, frames = self.client.predict(request, self.name, self.node)
        self.model_id, self.checkpoint_hash = info.model_id, info.checkpoint_hash
        self.device, self.precision = info.options.get("device"), info.options.get("precision", FLOAT32)
        family = self.require_family
        if family is not None and not info.model_id.startswith(f"{VPTWIN_CORE}:{family}:"):
            raise VPTwinError(f"predictor node {self.node!r} serves {info.model_id!r}, not a VPTwin-Core checkpoint "
                              f"for {family}: start it with `vptwin up --predictor CKPT` (--reference-predictor "
                              "allows it for debugging)")
        return frames


class RemoteJudge:
    """A `PlannerBackend` whose JUDGE runs in the judge node; PROPOSE, REFINE and the scene parse stay with the
    wrapped backend. Each verdict keeps the judge node's backend id (`Verdict.judged_by`), which the trial log
    records with it. The judge's VLM exchanges come back with each verdict and are merged, in time order, with
    the wrapped backend's own (`take_calls`), so the trial log holds every exchange either way."""

    def __init__(self, client: RuntimeClient, backend, trial_id: str, node: str = JUDGE) -> None:
        self.client, self.backend, self.trial_id, self.node = client, backend, trial_id, node
        self._calls: list = []

    def judge(self, request):
        verdict, calls = self.client.judge(self.trial_id, request, self.node)
        self._calls += calls
        return verdict

    def take_calls(self) -> list:
        take = getattr(self.backend, "take_calls", None)
        calls, self._calls = [*(take() if take is not None else ()), *self._calls], []
        return sorted(calls, key=lambda c: c.wall_time_ns)

    def __getattr__(self, name: str):  # propose, refine, backend_id, scene_parser: the wrapped backend's
        return getattr(self.backend, name)
