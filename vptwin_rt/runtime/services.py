"""What the predictor service and a sim worker compute, and how a client builds their requests and reads
their replies: pure functions over batches (`wire.py`), so they are tested without a network."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from replay.log import image_array
from schemas import messages as m
from schemas import topics
from vptwin_rt.errors import SchemaError, VPTwinError
from vptwin_rt.predictor.interface import PredictionRequest, Predictor
from vptwin_rt.runtime import wire


def _image(rgb: np.ndarray, t_ns: int = 0) -> m.RawImage:
    h, w = rgb.shape[:2]
    return m.RawImage(timestamp=m.timestamp(t_ns), frame_id="third_view", width=w, height=h, encoding="rgb8",
                      step=w * 3, data=np.ascontiguousarray(rgb, np.uint8).tobytes())


def _rows(values, where: str) -> np.ndarray:
    """(N, 14) float64 rows of a float32 wire field: the twin computes in float64, as it does in process."""
    arr = np.asarray(values, np.float32).astype(np.float64)
    if arr.size % topics.ACTION_DIM:
        raise SchemaError(f"{where}: {arr.size} values are not rows of {topics.ACTION_DIM}")
    return arr.reshape(-1, topics.ACTION_DIM)


def _head(items, topic: topics.Topic):
    if not items or items[0][0] is not topic:
        raise SchemaError(f"batch: expected a {topic.schema_name} first")
    return items[0][1]


# -- prediction ----------------------------------------------------------------------------------------------
def predict_request(name: str, request: PredictionRequest) -> bytes:
    topics.check_name(name)
    items: list = [(topics.PREDICT_SERVICE, m.PredictRequest(name=name, fps=request.fps))]
    items += [(topics.CAMERA, _image(f)) for f in request.context_frames]
    items.append((topics.ACTION_CHUNK, m.ActionChunk(joint_names=list(topics.JOINT_NAMES),
                                                     values=np.asarray(request.actions, np.float32).ravel().tolist(),
                                                     frames=len(request.actions), fps=request.fps)))
    if request.seed_frames is not None:
        for k, clip in zip(request.seed_ids, request.seed_frames):
            items += [(topics.seed_camera(k), _image(f)) for f in clip]
    return wire.encode(items)


def serve_predict(predictor: Predictor, data: bytes, spec: str = "") -> bytes:
    items = wire.decode_batch(data)
    head = _head(items, topics.PREDICT_SERVICE)
    name = topics.check_name(head.name)
    context = [image_array(msg, t.name) for t, msg in items if t is topics.CAMERA]
    chunks = [msg for t, msg in items if t is topics.ACTION_CHUNK]
    if not context or len(chunks) != 1:
        raise SchemaError("predict request: expected context frames and one action chunk")
    seeds: dict[int, list[np.ndarray]] = {}
    for t, msg in items:
        if (k := topics.seed_of(t.name)) is not None and t.schema is m.RawImage:
            seeds.setdefault(k, []).append(image_array(msg, t.name))
    ids = sorted(seeds)
    request = PredictionRequest(np.stack(context), _rows(chunks[0].values, "predict request"),
                                np.stack([np.stack(seeds[k]) for k in ids]) if ids else None, ids or None, head.fps)
    request.validate(predictor.uses_seeds)
    frames = predictor.predict(request)
    info = m.PredictionInfo(name=name, model_id=predictor.model_id, checkpoint_hash=predictor.checkpoint_hash,
                            context_k=request.n_context, predictor_spec=spec)
    return wire.encode([(topics.prediction_info(name), info),
                        *((topics.prediction_camera(name), _image(f)) for f in frames)])


def read_prediction(data: bytes, name: str) -> tuple[m.PredictionInfo, np.ndarray]:
    items = wire.decode_batch(data)
    infos = [msg for t, msg in items if t.name == topics.prediction_info(name).name]
    frames = [image_array(msg, t.name) for t, msg in items if t.name == topics.prediction_camera(name).name]
    if len(infos) != 1 or not frames:
        raise SchemaError(f"prediction reply: expected one info and frames of {name!r}")
    return infos[0], np.stack(frames)


# -- rollouts ------------------------------------------------------------------------------------------------
def rollout_request(trial_id: str, family: str, placement: str, variant: str, seeds: list[int],
                    size: tuple[int, int], q0: np.ndarray, prefix: np.ndarray | None, candidate: np.ndarray,
                    render: bool = True) -> bytes:
    prefix = np.zeros((0, topics.ACTION_DIM), np.float32) if prefix is None else prefix
    req = m.RolloutRequest(trial_id=trial_id, family=family, placement=placement, variant=variant,
                           seeds=[int(k) for k in seeds], height=size[0], width=size[1],
                           q0=np.asarray(q0, float).tolist(), prefix=np.asarray(prefix, np.float32).ravel().tolist(),
                           candidate=np.asarray(candidate, np.float32).ravel().tolist(), skip_frames=not render)
    return wire.encode([(topics.ROLLOUT_SERVICE, req)])


def read_rollout(data: bytes) -> tuple[list[int], np.ndarray, m.RolloutState]:
    """(seed ids, clips (K, T, H, W, 3), the first seed's state) of a sim pool reply (no clips: K = 0)."""
    items = wire.decode_batch(data)
    clips: dict[int, list[np.ndarray]] = {}
    ids: list[int] = []
    for t, msg in items:
        if (k := topics.seed_of(t.name)) is not None and t.schema is m.RawImage:
            clips.setdefault(k, []).append(image_array(msg, t.name))
        elif t.schema is m.SeedRollout:
            ids.append(msg.seed)
    states = [msg for t, msg in items if t is topics.ROLLOUT_STATE]
    if not ids or len(states) != 1:
        raise SchemaError("rollout reply: expected seed records and one rollout state")
    arr = np.stack([np.stack(clips[k]) for k in ids]) if clips else np.zeros((0,), np.uint8)
    return ids, arr, states[0]


class RolloutService:
    """One sim worker: keeps the twin of the last trial (and its committed prefix) between requests."""

    def __init__(self) -> None:
        self._dir = Path(tempfile.mkdtemp(prefix="vptwin-sim-"))
        self._key: tuple | None = None
        self._twin = None
        self._initial: list | None = None
        self._prefix = np.zeros((0, topics.ACTION_DIM))  # the rows committed in this worker's twin

    def handle(self, data: bytes) -> bytes:
        from vptwin_rt.planner.twin import TwinRollouts

        req = _head(wire.decode_batch(data), topics.ROLLOUT_SERVICE)
        seeds = list(req.seeds)
        if not seeds or min(seeds) < 0 or max(seeds) >= topics.NUM_SEEDS:
            raise VPTwinError(f"rollout request: seeds must be in 0..{topics.NUM_SEEDS - 1}, got {seeds}")
        candidate = _rows(req.candidate, "rollout request candidate")
        if not len(candidate):
            raise VPTwinError("rollout request: empty candidate chunk")
        size = (int(req.height), int(req.width))
        q0 = np.asarray(req.q0, float)
        key = (req.trial_id, req.family, req.placement, req.variant, max(seeds) + 1, size, q0.tobytes())
        if key != self._key:
            self.close_twin()
            self._twin = TwinRollouts(req.trial_id, req.family, req.placement, req.variant, max(seeds) + 1, size,
                                      self._dir / "twins", q0)
            self._initial, self._key = list(self._twin.committed), key
            self._prefix = np.zeros((0, topics.ACTION_DIM))
        prefix = _rows(req.prefix, "rollout request prefix")
        done = self._prefix
        if not (len(prefix) >= len(done) and np.array_equal(prefix[: len(done)], done)):
            self._twin.committed, done = list(self._initial), prefix[:0]  # not an extension: from the start
        if len(prefix) > len(done):
            # The planner commits one chunk at a time: roll out only the new rows from the committed state, as
            # the in-process twin does, so both continue from the same state.
            self._twin.commit(self._twin.rollout(prefix[len(done):], render=False))
        self._prefix = prefix
        roll = self._twin.rollout(candidate, seeds=seeds, render=not req.skip_frames)
        items: list = [(topics.ROLLOUT_STATE, m.RolloutState(
            seed=seeds[0], names=list(roll.names), positions=roll.pos.ravel().tolist(),
            quaternions=roll.quat.ravel().tolist(), left_tcp=roll.tcp["left"].ravel().tolist(),
            right_tcp=roll.tcp["right"].ravel().tolist(),
            opening=[] if roll.opening is None else roll.opening.tolist(), end_q=np.asarray(roll.end_q).tolist()))]
        for i, k in enumerate(roll.seed_ids):
            items.append((topics.seed_rollout(k), m.SeedRollout(seed=k, setting="measured-catalog",
                                                                twin_usd=self._twin.usd.get(k, ""))))
            if not req.skip_frames:
                items += [(topics.seed_camera(k), _image(f)) for f in roll.clips[i]]
        return wire.encode(items)

    def close_twin(self) -> None:
        if self._twin is not None:
            self._twin.close()
            self._twin = None

    def close(self) -> None:
        self.close_twin()
        shutil.rmtree(self._dir, ignore_errors=True)
