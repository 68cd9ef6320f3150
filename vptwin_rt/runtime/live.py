"""The live view of a planning trial through the nodes: what the planner makes goes onto the bus as it is made.

`vptwin plan --bus` hands the staged planner (`planner.loop.plan_staged`, unchanged) its backend, twin and
predictor wrapped by one `LivePlanning`. Each plan proposed or refined, each candidate's chunk and seed clips (as
the sim pool returns them), its predicted frames (as the predictor node returns them) and its verdict (as the
judge node returns it) are published at once, each stamped on the trial's clock: the robot's time at the reset
plus the wall time since, strictly increasing, so a viewer sees them in the order they were made and at the
times they were made (the orchestrator's trial log keeps its records at the trial's start, as an in-process
trial's log does). Clips go frame by frame, every seed's frame i before frame i + 1, one RawImage of the trial's
frame size each (12 KiB at the default 64 px), labelled in `frame_id` ("substage S round R frame I/N").
"""

from __future__ import annotations

import time

import numpy as np
from google.protobuf.message import Message

from schemas import messages as m
from schemas import topics
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.planner.backend import verdict_message
from vptwin_rt.planner.trial import chunk_message


class TrialClock:
    """`t0` (the robot's time at the reset) plus the monotonic wall time since, never the same twice."""

    def __init__(self, t0_ns: int) -> None:
        self.t0, self._start, self._last = int(t0_ns), time.monotonic_ns(), int(t0_ns)

    def now(self) -> int:
        self._last = max(self._last + 1, self.t0 + time.monotonic_ns() - self._start)
        return self._last


def restamped(msg: Message, t_ns: int) -> Message:
    """A copy of a record with its `timestamp` at `t_ns` (the original, already logged, is left alone)."""
    out = type(msg)()
    out.CopyFrom(msg)
    out.timestamp.CopyFrom(m.timestamp(t_ns))
    return out


class LivePlanning:
    def __init__(self, publisher: BusPublisher, trial_id: str, t0_ns: int, backend_id: str) -> None:
        self.publisher, self.trial_id, self.backend_id = publisher, trial_id, backend_id
        self.clock = TrialClock(t0_ns)
        self.candidate = (0, 0)  # (substage, round) of the plan being tried: its chunk and clips are labelled so

    def put(self, topic: topics.Topic, msg: Message, t_ns: int) -> None:
        self.publisher.put(topic.name, topic.schema_name, t_ns, msg.SerializeToString(deterministic=True))

    def _clip(self, topic_of, clips: np.ndarray) -> None:
        """Clips (K, T, H, W, 3), frame i of every stream before frame i + 1."""
        s, r = self.candidate
        for i in range(clips.shape[1]):
            for k, clip in enumerate(clips):
                t = self.clock.now()
                self.put(topic_of(k), m.raw_image(clip[i], t, f"substage {s} round {r} frame {i}/{clips.shape[1]}"), t)

    def plan(self, plan) -> None:
        self.candidate = (plan.substage, plan.round)
        self.put(topics.PLAN, plan.to_message(self.trial_id, t := self.clock.now()), t)

    def rollout(self, actions: np.ndarray, roll) -> None:
        self.put(topics.ACTION_CHUNK, chunk_message(self.trial_id, *self.candidate, actions, t := self.clock.now()), t)
        clips = np.asarray(roll.clips)
        if clips.ndim == 5:
            self._clip(lambda i: topics.candidate_seed_camera(roll.seed_ids[i]), clips)

    def predicted(self, frames: np.ndarray) -> None:
        self._clip(lambda _: topics.CANDIDATE_PREDICTION, np.asarray(frames)[None])

    def verdict(self, verdict, substage: int, round_: int) -> None:
        t = self.clock.now()
        self.put(topics.VERDICT, verdict_message(verdict, self.trial_id, substage, round_, t, self.backend_id), t)

    def records(self, items) -> None:
        """Records made known only after planning (the VLM exchanges, the judges' stills), stamped now."""
        for topic, msg in items:
            t = self.clock.now()
            self.put(topic, restamped(msg, t), t)

    # -- what the planner is handed ----------------------------------------------------------------------------
    def backend(self, backend) -> _LiveBackend:
        return _LiveBackend(backend, self)

    def twin_factory(self, factory):
        return lambda *args, **kwargs: _LiveTwin(factory(*args, **kwargs), self)

    def predictor(self, predictor) -> _LivePredictor:
        return _LivePredictor(predictor, self)


class _Wrapped:
    def __init__(self, inner, live: LivePlanning) -> None:
        self.inner, self.live = inner, live

    def __getattr__(self, name: str):  # everything not published: the wrapped object's
        return getattr(self.inner, name)


class _LiveBackend(_Wrapped):
    def propose(self, request):
        plan = self.inner.propose(request)
        self.live.plan(plan)
        return plan

    def refine(self, request):
        plan = self.inner.refine(request)
        self.live.plan(plan)
        return plan

    def judge(self, request):
        verdict = self.inner.judge(request)
        self.live.verdict(verdict, request.index, request.round)
        return verdict


class _LiveTwin(_Wrapped):
    def rollout(self, actions: np.ndarray, seeds: list[int] | None = None, render: bool = True):
        roll = self.inner.rollout(actions, seeds, render)
        if render:  # a state-only rollout (the twin's first poses) is no candidate's
            self.live.rollout(np.asarray(actions), roll)
        return roll


class _LivePredictor(_Wrapped):
    def predict(self, request):
        frames = self.inner.predict(request)
        self.live.predicted(frames)
        return frames
