"""What the predictor service and a sim worker compute, and how a client builds their requests and reads
their replies: pure functions over batches (`wire.py`), so they are tested without a network."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from schemas import messages as m
from schemas import topics
from schemas.codec import encode_joint_states, image_array, joint_vector
from schemas.records import PredictionOptions
from vptwin_rt.device import recorded_of
from vptwin_rt.errors import SchemaError, VPTwinError
from vptwin_rt.predictor.interface import PredictionRequest, Predictor
from vptwin_rt.runtime import wire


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
    anchor = request.anchor_frame
    items: list = [(topics.PREDICT_SERVICE, m.PredictRequest(name=name, fps=request.fps,
                                                             anchor_frame=anchor is not None))]
    items += [(topics.CAMERA, m.raw_image(f)) for f in ([anchor] if anchor is not None else [])]
    items += [(topics.CAMERA, m.raw_image(f)) for f in request.context_frames]
    items.append((topics.ACTION_CHUNK, m.ActionChunk(joint_names=list(topics.JOINT_NAMES),
                                                     values=np.asarray(request.actions, np.float32).ravel().tolist(),
                                                     frames=len(request.actions), fps=request.fps)))
    if request.seed_frames is not None:
        for k, clip in zip(request.seed_ids, request.seed_frames):
            items += [(topics.seed_camera(k), m.raw_image(f)) for f in clip]
    return wire.encode(items)


def serve_predict(predictor: Predictor, data: bytes, spec: str = "") -> bytes:
    items = wire.decode_batch(data)
    head = _head(items, topics.PREDICT_SERVICE)
    name = topics.check_name(head.name)
    context = [image_array(msg, t.name) for t, msg in items if t is topics.CAMERA]
    anchor = np.array(context.pop(0)) if head.anchor_frame and context else None  # a writable copy, as np.stack's
    chunks = [msg for t, msg in items if t is topics.ACTION_CHUNK]
    if not context or len(chunks) != 1:
        raise SchemaError("predict request: expected context frames and one action chunk")
    seeds: dict[int, list[np.ndarray]] = {}
    for t, msg in items:
        if (k := topics.seed_of(t.name)) is not None and t.schema is m.RawImage:
            seeds.setdefault(k, []).append(image_array(msg, t.name))
    ids = list(seeds)  # in the order the request carried them: the slot order the caller chose
    request = PredictionRequest(np.stack(context), _rows(chunks[0].values, "predict request"),
                                np.stack([np.stack(seeds[k]) for k in ids]) if ids else None, ids or None, head.fps,
                                anchor)
    request.validate(predictor.uses_seeds)
    frames = predictor.predict(request)
    shown = tuple(ids) if predictor.uses_seeds else ()  # the distinct rollouts shown, what context_k counts
    options = PredictionOptions(observed_frames=request.n_context, context_seeds=shown,
                                uses_seeds=bool(predictor.uses_seeds))
    # where the node ran it, beside the options only off the CPU (a CPU node's replies keep their bytes)
    info = m.PredictionInfo(name=name, model_id=predictor.model_id, checkpoint_hash=predictor.checkpoint_hash,
                            context_k=len(shown), predictor_spec=spec,
                            options={**options.to_options(), **recorded_of(predictor)})
    return wire.encode([(topics.prediction_info(name), info),
                        *((topics.prediction_camera(name), m.raw_image(f)) for f in frames)])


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


def rollout_state(roll, seed: int) -> m.RolloutState:
    """The seed-0 state of a `planner.twin.Rollout` (what b_sim reads) as its wire message."""
    return m.RolloutState(
        seed=seed, names=list(roll.names), positions=np.asarray(roll.pos).ravel().tolist(),
        quaternions=np.asarray(roll.quat).ravel().tolist(), left_tcp=np.asarray(roll.tcp["left"]).ravel().tolist(),
        right_tcp=np.asarray(roll.tcp["right"]).ravel().tolist(),
        opening=[] if roll.opening is None else np.asarray(roll.opening).tolist(),
        end_q=np.asarray(roll.end_q).tolist())


def state_arrays(st: m.RolloutState) -> dict:
    """A RolloutState's arrays, shaped as `planner.twin.Rollout` holds them."""
    frames, n = len(st.left_tcp) // 3, len(st.names)
    if len(st.positions) != frames * n * 3 or len(st.quaternions) != frames * n * 4 or \
            len(st.right_tcp) != frames * 3 or (len(st.opening) and len(st.opening) != frames):
        raise SchemaError(f"rollout state: array lengths do not fit {frames} frames x {n} objects")
    return {"names": list(st.names), "pos": np.asarray(st.positions).reshape(frames, n, 3),
            "quat": np.asarray(st.quaternions).reshape(frames, n, 4),
            "tcp": {"left": np.asarray(st.left_tcp).reshape(frames, 3),
                    "right": np.asarray(st.right_tcp).reshape(frames, 3)},
            "opening": np.asarray(st.opening) if len(st.opening) else None, "end_q": np.asarray(st.end_q)}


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
        from vptwin_rt.planner.twin import TwinRollouts  # lazy: mujoco, pxr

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
        items: list = [(topics.ROLLOUT_STATE, rollout_state(roll, seeds[0]))]
        for i, k in enumerate(roll.seed_ids):
            items.append((topics.seed_rollout(k), m.SeedRollout(seed=k, setting="measured-catalog",
                                                                twin_usd=self._twin.usd.get(k, ""))))
            if not req.skip_frames:
                items += [(topics.seed_camera(k), m.raw_image(f)) for f in roll.clips[i]]
        return wire.encode(items)

    def close_twin(self) -> None:
        if self._twin is not None:
            self._twin.close()
            self._twin = None

    def close(self) -> None:
        self.close_twin()
        shutil.rmtree(self._dir, ignore_errors=True)


# -- the open-loop policy ------------------------------------------------------------------------------------
POLICY_STREAM = "policy"  # the PredictionInfo a policy node's reply names its policy with


def policy_request(trial_id: str, step: int | None = None, frame: np.ndarray | None = None,
                   joint_state: np.ndarray | None = None) -> bytes:
    """The chunk for the observation after `step` steps (its frame and joint state); no step: only which policy
    the node serves."""
    head = m.RobotAck(trial_id=trial_id, op="describe" if step is None else "act", steps=step or 0)
    items: list = [(topics.POLICY_SERVICE, head)]
    if step is not None:
        items += [(topics.CAMERA, m.raw_image(frame)),
                  (topics.JOINT_STATE, encode_joint_states(0, joint_state, topics.JOINT_STATE.name))]
    return wire.encode(items)


def serve_policy(model, manifest: dict, policy_id: str, data: bytes) -> bytes:
    """The policy node's answer: which policy it is (id, family, config and, off the CPU, its device), and for
    `act` the chunk the model predicts for the observation (float32, the model's own precision)."""
    import torch  # lazy: torch

    items = wire.decode_batch(data)
    head = _head(items, topics.POLICY_SERVICE)
    info = m.PredictionInfo(name=POLICY_STREAM, model_id=policy_id, options={
        "family": str(manifest.get("family")), "config": json.dumps(model.config.to_dict(), sort_keys=True),
        **recorded_of(model)})
    out: list = [(topics.prediction_info(POLICY_STREAM), info)]
    if head.op == "act":
        frames = [image_array(msg, t.name) for t, msg in items if t is topics.CAMERA]
        states = [joint_vector(msg, t.name, np.float32) for t, msg in items if t is topics.JOINT_STATE]
        if len(frames) != 1 or len(states) != 1:
            raise SchemaError("policy request: expected one camera frame and one joint state")
        chunk = model.predict(torch.from_numpy(np.array(frames[0]))[None], torch.from_numpy(states[0])[None],
                              torch.tensor([int(head.steps)]))[0].cpu().numpy()
        out.append((topics.ACTION_CHUNK, m.ActionChunk(trial_id=head.trial_id, joint_names=list(topics.JOINT_NAMES),
                                                       values=chunk.ravel().tolist(), frames=len(chunk),
                                                       fps=topics.FPS)))
    elif head.op != "describe":
        raise VPTwinError(f"policy: unknown op {head.op!r} (act, describe)")
    return wire.encode(out)


def read_policy(data: bytes) -> tuple[m.PredictionInfo, np.ndarray | None]:
    """(which policy, the chunk (K, 14) or None for `describe`) of a policy node's reply."""
    items = wire.decode_batch(data)
    infos = [msg for t, msg in items if t.name == topics.prediction_info(POLICY_STREAM).name]
    chunks = [msg for t, msg in items if t is topics.ACTION_CHUNK]
    if len(infos) != 1 or len(chunks) > 1:
        raise SchemaError("policy reply: expected the policy's info and at most one chunk")
    return infos[0], _rows(chunks[0].values, "policy reply") if chunks else None


# -- judging -------------------------------------------------------------------------------------------------
_CTX_ARRAYS = ("object_xy", "q", "object_start", "object_now", "rot")
_CURRENT, _I0 = "judge/current", "judge/i0"  # camera frame ids of the two real-domain images
STILLS = "stills"  # prediction name of the predicted stills in a judge request


def _plain(value):
    """JSON-ready: arrays and tuples as lists, numpy scalars as Python numbers (floats keep every bit)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def judge_context(request) -> str:
    """The JSON `context` of a JudgeRequest: note, scene context, drawer geometry, matched demo (by index)."""
    from dataclasses import asdict, fields

    ctx = {f.name: getattr(request.ctx, f.name) for f in fields(request.ctx)}
    demo = None
    if request.demo is not None:
        demos = list(request.note.demos) if request.note is not None else []
        if request.demo not in demos:
            raise VPTwinError("judge request: the matched demo is not one of the motion note's demos")
        demo = demos.index(request.demo)
    return json.dumps(_plain({"note": None if request.note is None else asdict(request.note), "ctx": ctx,
                              "drawer": None if request.drawer is None else asdict(request.drawer),
                              "demo": demo}))


def judge_request(trial_id: str, request) -> bytes:
    """A `planner.backend.JudgeRequest` as a judge-service batch: the head with the JSON context, the current
    image and I0, the predicted stills, the seed-0 state and the seed-0 clip (what a VLM judge looks at)."""
    head = m.JudgeRequest(trial_id=trial_id, substage=request.index, round=request.round, task=request.task,
                          context=judge_context(request))
    current, i0 = m.raw_image(request.image), m.raw_image(request.i0)
    current.frame_id, i0.frame_id = _CURRENT, _I0
    items: list = [(topics.JUDGE_SERVICE, head), (topics.CAMERA, current), (topics.CAMERA, i0)]
    items += [(topics.prediction_camera(STILLS), m.raw_image(f)) for f in (request.stills or ())]
    roll = request.rollout
    items.append((topics.ROLLOUT_STATE, rollout_state(roll, roll.seed_ids[0] if roll.seed_ids else 0)))
    clips = np.asarray(roll.clips)
    if clips.ndim == 5 and clips.shape[1]:
        items += [(topics.seed_camera(roll.seed_ids[0]), m.raw_image(f)) for f in clips[0]]
    return wire.encode(items)


def read_judge_request(data: bytes):
    """(trial id, the `JudgeRequest` a judge node hands its backend; its rollout holds seed 0 only)."""
    from vptwin_rt.planner.backend import JudgeRequest  # lazy: cv2, mujoco, pinocchio
    from vptwin_rt.planner.notes import note_from_dict  # lazy: mujoco
    from vptwin_rt.planner.skills import SceneContext  # lazy: mujoco
    from vptwin_rt.planner.twin import Rollout  # lazy: mujoco, pxr
    from vptwin_rt.world import objects as O  # lazy: mujoco

    items = wire.decode_batch(data)
    head = _head(items, topics.JUDGE_SERVICE)
    try:
        doc = json.loads(head.context)
        note = None if doc["note"] is None else note_from_dict(doc["note"])
        raw = doc["ctx"]
        ctx = SceneContext(**{**raw, **{k: None if raw[k] is None else np.asarray(raw[k], float)
                                        for k in _CTX_ARRAYS},
                              "tcp": {a: np.asarray(v, float) for a, v in raw["tcp"].items()}})
        drawer = None if doc["drawer"] is None else O.Drawer(**{k: _tuples(v) for k, v in doc["drawer"].items()})
        demo = None if doc["demo"] is None else note.demos[int(doc["demo"])]
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
        raise SchemaError(f"judge request: bad context ({type(exc).__name__}: {exc})") from None
    images = {msg.frame_id: image_array(msg, t.name) for t, msg in items if t is topics.CAMERA}
    if set(images) != {_CURRENT, _I0}:
        raise SchemaError("judge request: expected the current image and I0")
    stills_topic = topics.prediction_camera(STILLS).name
    stills = [image_array(msg, t.name) for t, msg in items if t.name == stills_topic]
    states = [msg for t, msg in items if t is topics.ROLLOUT_STATE]
    if len(states) != 1:
        raise SchemaError("judge request: expected one rollout state")
    seed = states[0].seed
    clip = [image_array(msg, t.name) for t, msg in items if topics.seed_of(t.name) == seed and t.schema is m.RawImage]
    rollout = Rollout(clips=np.stack(clip)[None] if clip else np.zeros((0,), np.uint8), seed_ids=[seed],
                      end_states=[], **state_arrays(states[0]))
    return head.trial_id, JudgeRequest(note, head.substage, images[_CURRENT], images[_I0], rollout, stills or None,
                                       ctx, drawer, head.round, demo, head.task)


def serve_judge(backend, data: bytes) -> bytes:
    """The judge node's answer: the verdict (as the trial log writes it) and the VLM exchanges it took."""
    from vptwin_rt.planner.backend import verdict_message  # lazy: cv2, mujoco, pinocchio
    from vptwin_rt.planner.trial import vlm_records  # lazy: cv2, mujoco, pinocchio, pxr, scipy

    trial_id, request = read_judge_request(data)
    verdict = backend.judge(request)
    items: list = [(topics.VERDICT, verdict_message(verdict, trial_id, request.index, request.round, 0,
                                                    backend.backend_id))]
    return wire.encode(items + vlm_records(backend, trial_id, 0))


def read_verdict(data: bytes) -> tuple:
    """(Verdict, the judge's VLMCall records) of a judge node's reply."""
    from vptwin_rt.planner.backend import verdict_from_message  # lazy: cv2, mujoco, pinocchio

    items = wire.decode_batch(data)
    verdicts = [msg for t, msg in items if t is topics.VERDICT]
    if len(verdicts) != 1:
        raise SchemaError("judge reply: expected one verdict")
    return verdict_from_message(verdicts[0]), [msg for t, msg in items if t is topics.VLM_CALL]
